"""Excitation signals for system identification, and the open-loop stage run.

Two signals, each with an amplitude (its peak), a frequency band, a duration and a sample rate:

* a **chirp** ``A sin(phi(t))`` sweeping ``f_min`` to ``f_max`` linearly or logarithmically
  (equal time per octave); its crest factor is sqrt(2), the smallest of any broadband signal;
* a **multisine** ``sum_k cos(2 pi k df t + phi_k)`` on the grid ``df`` (the resolution) between
  ``f_min`` and ``f_max``, with Schroeder's phases ``phi_k = -pi k (k - 1) / K``, which keep the
  crest factor low (about 1.5-1.8), scaled to the peak ``A``. It is periodic with period 1/df,
  so the duration must be a whole number of periods.

Both may be faded in and out with raised-cosine ramps so a rig starts and ends at rest.

For the **membrane** the signal is a head motion d(t) (``time_s,displacement_mm``, the format
``headmotion simulate --head-motion FILE`` reads). Contact is one-sided: the stage holds its
touch position with a preload indentation of only F_ref / P_f(0) (about 21 um at 0.04 N), and
a motion that lifts the membrane off the tube, or one whose dynamic force ``P_f(j w) A``
exceeds the preload, loses contact. :func:`contact_margin` predicts the force with the linear
membrane models of the config and :func:`check_membrane_excitation` refuses a signal that would
lose contact.

For the **stage** the signal is a command u(t) (``time_s,command_v``) to play open loop on a rig.
The closed-loop simulator has no open-loop command input, so :func:`stage_open_loop_log` drives
the stage model itself (:func:`headmotion.plant.stage.stage_substep`, friction off, travel and
command limits on) with the config's encoder, and returns a log in the ``simulate --out``
format.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.signal
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.errors import UserError
from headmotion.io import read_time_series_csv, write_text
from headmotion.plant import sensors, stage
from headmotion.plant.head import CSV_HEADER as HEAD_MOTION_HEADER
from headmotion.plant.noise import keyed_normal_pair, stream_key
from headmotion.plant.sensors import SensorModel
from headmotion.plant.stage import StageModel
from headmotion.sim import kernel

Array = NDArray[np.float64]
Sweep = Literal["log", "linear"]
Target = Literal["membrane", "stage"]

KINDS: tuple[str, ...] = ("chirp", "multisine")
SWEEPS: tuple[str, ...] = ("log", "linear")
TARGETS: tuple[str, ...] = ("membrane", "stage")
COMMAND_HEADER = ("time_s", "command_v")
MAX_LINES = 20000
"""Most lines of a multisine."""
FRICTION_FACTOR = 10.0
"""A stage command below this multiple of the breakaway friction draws a warning."""


@dataclass(frozen=True)
class Band:
    """Defaults of an excitation for one target: band (Hz) and duration (s)."""

    f_min_hz: float
    f_max_hz: float
    duration_s: float


DEFAULTS = {
    # the membrane's dynamics: zero at 0.24 Hz, poles at 0.69 Hz (zeta 0.88), far above
    "membrane": Band(0.05, 10.0, 60.0),
    # the stage: its pole at 80 Hz; below 1 Hz the open-loop drift grows as 1/f
    "stage": Band(1.0, 200.0, 20.0),
}


@dataclass(frozen=True)
class Excitation:
    """A sampled excitation signal.

    Parameters
    ----------
    kind
        ``"chirp"`` or ``"multisine"``.
    times_s, values
        The samples, from t = 0 at the sample rate.
    f_min_hz, f_max_hz
        The band.
    lines_hz
        The multisine's frequencies (empty for a chirp).
    description
        One line describing the signal.
    """

    kind: str
    times_s: Array
    values: Array
    f_min_hz: float
    f_max_hz: float
    lines_hz: Array
    description: str

    @property
    def sample_rate_hz(self) -> float:
        """Samples per second."""
        return 1.0 / float(self.times_s[1] - self.times_s[0])

    @property
    def duration_s(self) -> float:
        """Time of the last sample."""
        return float(self.times_s[-1])

    @property
    def peak(self) -> float:
        """max |value|."""
        return float(np.max(np.abs(self.values)))

    @property
    def rms(self) -> float:
        """Root mean square of the values."""
        return float(np.sqrt(np.mean(self.values**2)))

    @property
    def crest_factor(self) -> float:
        """peak / RMS."""
        return self.peak / self.rms if self.rms > 0.0 else math.inf


def _positive(name: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0.0:
        raise UserError(f"{name} {value:g}: must be a positive finite number")
    return value


def _times(duration_s: float, sample_rate_hz: float) -> Array:
    n = round(duration_s * sample_rate_hz)
    if n < 2:
        raise UserError(
            f"--duration {duration_s:g}: fewer than 2 samples at --sample-rate {sample_rate_hz:g}"
        )
    return np.arange(n + 1, dtype=float) / sample_rate_hz


def _check_band(f_min_hz: float, f_max_hz: float, sample_rate_hz: float) -> None:
    _positive("--f-min", f_min_hz)
    _positive("--f-max", f_max_hz)
    _positive("--sample-rate", sample_rate_hz)
    if f_max_hz <= f_min_hz:
        raise UserError(f"--f-max {f_max_hz:g}: must be above --f-min {f_min_hz:g}")
    if f_max_hz >= 0.5 * sample_rate_hz:
        raise UserError(
            f"--f-max {f_max_hz:g}: must be below the Nyquist frequency "
            f"{0.5 * sample_rate_hz:g} Hz of --sample-rate {sample_rate_hz:g}"
        )


def fade(times_s: Array, fade_s: float) -> Array:
    """Raised-cosine ramps from 0 to 1 over ``fade_s`` at the start and back at the end."""
    if fade_s < 0.0 or not math.isfinite(fade_s):
        raise UserError(f"--fade {fade_s:g}: must be zero or a positive number of seconds")
    envelope = np.ones_like(times_s)
    if fade_s == 0.0:
        return envelope
    duration = float(times_s[-1])
    if 2.0 * fade_s >= duration:
        raise UserError(
            f"--fade {fade_s:g}: the two ramps must fit in the duration {duration:g} s "
            f"(at most {0.5 * duration:g} s each)"
        )
    rise = times_s < fade_s
    envelope[rise] = 0.5 * (1.0 - np.cos(np.pi * times_s[rise] / fade_s))
    fall = times_s > duration - fade_s
    envelope[fall] = 0.5 * (1.0 - np.cos(np.pi * (duration - times_s[fall]) / fade_s))
    return envelope


def chirp(
    amplitude: float,
    f_min_hz: float,
    f_max_hz: float,
    duration_s: float,
    sample_rate_hz: float,
    sweep: str = "log",
    fade_s: float = 0.0,
) -> Excitation:
    """A swept sine ``A sin(phi(t))`` from ``f_min_hz`` at t = 0 to ``f_max_hz`` at the end.

    Logarithmic: ``phi = 2 pi f_min T / ln(r) (r^(t/T) - 1)`` with ``r = f_max/f_min``; linear:
    ``phi = 2 pi (f_min t + (f_max - f_min) t^2 / (2 T))``. It starts at 0 with a zero phase.

    Raises
    ------
    UserError
        For a non-positive amplitude or duration, a band that is empty or above the Nyquist
        frequency, a duration shorter than one period of ``f_min_hz``, or ramps that do not fit.
    """
    _positive("--amplitude", amplitude)
    _positive("--duration", duration_s)
    _check_band(f_min_hz, f_max_hz, sample_rate_hz)
    if sweep not in SWEEPS:
        raise UserError(f"--sweep {sweep!r}: unknown sweep (allowed: {', '.join(SWEEPS)})")
    if duration_s * f_min_hz < 1.0:
        raise UserError(
            f"--duration {duration_s:g}: a sweep from --f-min {f_min_hz:g} Hz needs at least one "
            f"period of it, {1.0 / f_min_hz:g} s"
        )
    t = _times(duration_s, sample_rate_hz)
    total = float(t[-1])
    if sweep == "log":
        ratio = f_max_hz / f_min_hz
        phase = 2.0 * np.pi * f_min_hz * total / math.log(ratio) * (ratio ** (t / total) - 1.0)
    else:
        phase = 2.0 * np.pi * (f_min_hz * t + (f_max_hz - f_min_hz) * t**2 / (2.0 * total))
    values = amplitude * np.sin(phase) * fade(t, fade_s)
    return Excitation(
        "chirp",
        t,
        values,
        f_min_hz,
        f_max_hz,
        np.zeros(0),
        f"{sweep} chirp {f_min_hz:g}-{f_max_hz:g} Hz over {total:g} s, peak {amplitude:g}",
    )


def multisine(
    amplitude: float,
    f_min_hz: float,
    f_max_hz: float,
    resolution_hz: float,
    duration_s: float,
    sample_rate_hz: float,
    fade_s: float = 0.0,
) -> Excitation:
    """A Schroeder-phased multisine on the grid ``k resolution_hz`` in ``[f_min, f_max]``.

    ``sum_k cos(2 pi f_k t + phi_k)``, ``phi_k = -pi k (k - 1) / K`` (k = 1..K), equal
    amplitudes, scaled so its peak is ``amplitude``.

    Raises
    ------
    UserError
        As :func:`chirp`, and when the duration is not a whole number of periods
        ``1/resolution_hz`` or the band holds no line of the grid (or more than
        :data:`MAX_LINES`).
    """
    _positive("--amplitude", amplitude)
    _positive("--duration", duration_s)
    _positive("--resolution", resolution_hz)
    _check_band(f_min_hz, f_max_hz, sample_rate_hz)
    period = 1.0 / resolution_hz
    periods = duration_s / period
    if periods < 1.0 - 1e-9 or abs(periods - round(periods)) > 1e-6 * max(periods, 1.0):
        raise UserError(
            f"--duration {duration_s:g}: a multisine of --resolution {resolution_hz:g} Hz is "
            f"periodic in {period:g} s; the duration must be a whole number of periods "
            f"(e.g. {period * max(1, round(periods)):g} s)"
        )
    first = math.ceil(f_min_hz / resolution_hz - 1e-9)
    last = math.floor(f_max_hz / resolution_hz + 1e-9)
    count = last - first + 1
    if count < 1:
        raise UserError(
            f"--resolution {resolution_hz:g}: no multiple of it lies in the band "
            f"{f_min_hz:g}-{f_max_hz:g} Hz"
        )
    if count > MAX_LINES:
        raise UserError(
            f"--resolution {resolution_hz:g}: {count} lines in {f_min_hz:g}-{f_max_hz:g} Hz, "
            f"more than the limit of {MAX_LINES}"
        )
    lines = resolution_hz * np.arange(first, last + 1, dtype=float)
    k = np.arange(1, count + 1, dtype=float)
    phases = -np.pi * k * (k - 1.0) / count
    t = _times(duration_s, sample_rate_hz)
    signal = np.zeros_like(t)
    for frequency, phase in zip(lines, phases, strict=True):
        signal += np.cos(2.0 * np.pi * frequency * t + phase)
    values = amplitude * signal / np.max(np.abs(signal)) * fade(t, fade_s)
    return Excitation(
        "multisine",
        t,
        values,
        f_min_hz,
        f_max_hz,
        lines,
        f"Schroeder multisine of {count} lines {lines[0]:g}-{lines[-1]:g} Hz every "
        f"{resolution_hz:g} Hz, {round(periods)} period(s) of {period:g} s, peak {amplitude:g}",
    )


# --------------------------------------------------------------------------------------------
# membrane: one-sided contact


@dataclass(frozen=True)
class ContactMargin:
    """The linear prediction of the contact under a head-motion excitation.

    Parameters
    ----------
    preload_n
        The true force at rest (the desired force minus the sensor bias).
    indentation_mm
        The rest indentation ``preload / P_f(0)`` of the stiffest membrane checked.
    min_force_n, min_indentation_mm
        The smallest predicted force and indentation (worst over the membranes checked).
    max_amplitude_mm
        The largest peak of this signal's shape that keeps contact.
    required_preload_n
        The smallest preload that keeps contact at this amplitude.
    """

    preload_n: float
    indentation_mm: float
    min_force_n: float
    min_indentation_mm: float
    max_amplitude_mm: float
    required_preload_n: float

    @property
    def keeps_contact(self) -> bool:
        """Whether force and indentation stay positive."""
        return self.min_force_n > 0.0 and self.min_indentation_mm > 0.0


def contact_margin(excitation: Excitation, config: Config) -> ContactMargin:
    """Predict the contact force under a head motion with the config's linear membranes.

    The stage holds its touch position (mode ``none``) and the run starts in equilibrium at
    the desired force, as in the simulator. The force ``F0 + P_f(s) (-(d - d(0)))`` and the
    indentation ``F0/P_f(0) - (d - d(0))`` are computed with :func:`scipy.signal.lsim` for the
    nominal P_fn and for the twin's true membrane (``stiffness_ratio``, ``damping_scale``), and
    the worse of the two is kept, because a rig's membrane is only known roughly.
    """
    preload = config.force_controller.desired_force_n - config.force_sensor.bias_n
    motion = excitation.values - excitation.values[0]
    peak = float(np.max(np.abs(excitation.values)))
    models = [
        (list(config.membrane.nominal_numerator), list(config.membrane.nominal_denominator)),
        config.membrane.true_coefficients(),
    ]
    min_force = math.inf
    min_indentation = math.inf
    worst_scale = math.inf
    required = 0.0
    indentation0 = math.inf
    for num, den in models:
        dc = num[-1] / den[-1]
        _, response, _ = scipy.signal.lsim((num, den), -motion, excitation.times_s)
        rest = preload / dc
        indentation0 = min(indentation0, rest)
        force = preload + response
        indentation = rest - motion
        min_force = min(min_force, float(np.min(force)))
        min_indentation = min(min_indentation, float(np.min(indentation)))
        drop = max(float(np.max(-response)), 0.0)
        lift = max(float(np.max(motion)), 0.0)
        scale = min(preload / drop if drop > 0 else math.inf, rest / lift if lift > 0 else math.inf)
        worst_scale = min(worst_scale, scale)
        required = max(required, drop, dc * lift)
    return ContactMargin(
        preload_n=preload,
        indentation_mm=indentation0,
        min_force_n=min_force,
        min_indentation_mm=min_indentation,
        max_amplitude_mm=peak * worst_scale,
        required_preload_n=required,
    )


def check_membrane_excitation(
    excitation: Excitation, config: Config, margin: float = 0.25
) -> tuple[ContactMargin, list[str]]:
    """Refuse a head motion that would lose contact; warn when the margin is small.

    Parameters
    ----------
    excitation
        The head motion (mm).
    config
        Supplies the preload (``force_controller.desired_force_n``) and the membranes.
    margin
        Warn when the smallest predicted force is below this fraction of the preload.

    Returns
    -------
    margin, warnings
        The prediction and zero or more one-line warnings.

    Raises
    ------
    UserError
        When the predicted force or indentation reaches zero.
    """
    if not 0.0 <= margin < 1.0:
        raise UserError(f"--margin {margin:g}: must be in [0, 1)")
    prediction = contact_margin(excitation, config)
    preload = prediction.preload_n
    if preload <= 0.0:
        raise UserError(
            f"force_controller.desired_force_n = {config.force_controller.desired_force_n:g}: "
            "there is no preload, so the membrane is not in contact"
        )
    amplitude = excitation.peak
    safe_amplitude = prediction.max_amplitude_mm * (1.0 - margin)
    safe_preload = prediction.required_preload_n / (1.0 - margin)
    if not prediction.keeps_contact:
        raise UserError(
            f"--amplitude {amplitude:g} mm: contact would be lost (predicted force down to "
            f"{prediction.min_force_n:.3g} N, indentation down to "
            f"{1000 * prediction.min_indentation_mm:.3g} um) with a preload of {preload:g} N "
            f"({1000 * prediction.indentation_mm:.3g} um indentation); the tube can only push, "
            f"so use --amplitude <= {safe_amplitude:.3g} mm, or a preload "
            f"force_controller.desired_force_n >= {safe_preload:.3g} N"
        )
    warnings = []
    if prediction.min_force_n < margin * preload:
        warnings.append(
            f"--amplitude {amplitude:g} mm: the predicted force falls to "
            f"{prediction.min_force_n:.3g} N, below {100 * margin:g} % of the {preload:g} N "
            "preload; a stiffer membrane than the config's would lose contact"
        )
    return prediction, warnings


# --------------------------------------------------------------------------------------------
# stage: open-loop command


@dataclass(frozen=True)
class StageExcursion:
    """The linear open-loop response of the config's stage to a command.

    Parameters
    ----------
    peak_mm
        Largest ``|x(t) - x(0)|`` predicted by ``b/(s(s+a))``.
    half_travel_mm
        Half the stage travel.
    """

    peak_mm: float
    half_travel_mm: float


def check_stage_excitation(
    excitation: Excitation, config: Config
) -> tuple[StageExcursion, list[str]]:
    """Refuse a command that saturates; warn about friction and travel.

    Raises
    ------
    UserError
        When the peak command exceeds ``stage.command_limit_v``.
    """
    limit = config.stage.command_limit_v
    amplitude = excitation.peak
    if amplitude > limit:
        raise UserError(
            f"--amplitude {amplitude:g} V: above stage.command_limit_v = {limit:g} V; a "
            "saturated command makes the data nonlinear"
        )
    s = config.stage
    pole = s.pole_rad_s + s.gain_mm_per_v_s2 * s.viscous_v_s_per_mm
    _, x, _ = scipy.signal.lsim(
        ([s.gain_mm_per_v_s2], [1.0, pole, 0.0]), excitation.values, excitation.times_s
    )
    peak = float(np.max(np.abs(x - x[0])))
    half_travel = 0.5 * (s.travel_max_mm - s.travel_min_mm)
    warnings = []
    breakaway = max(s.static_forward_v, s.static_backward_v)
    if s.has_friction and amplitude < FRICTION_FACTOR * breakaway:
        warnings.append(
            f"--amplitude {amplitude:g} V: on a rig, friction (breakaway up to {breakaway:g} V in "
            "the config) biases the linear fit, the gain low and the pole high, unless the "
            f"command is much larger (>= {FRICTION_FACTOR * breakaway:g} V): use a large "
            "amplitude and identify with --detrend (docs/identify.md)"
        )
    if peak > half_travel:
        warnings.append(
            f"open loop the stage would move up to {peak:.3g} mm, more than half its travel "
            f"({half_travel:g} mm): raise --f-min or lower --amplitude"
        )
    return StageExcursion(peak, half_travel), warnings


def read_command_csv(path: str | Path) -> tuple[Array, Array]:
    """Read a stage command with the header ``time_s,command_v``.

    Raises
    ------
    UserError
        Naming the line and value for a missing file, a wrong header, a value that is not a
        finite number, or time that is not strictly increasing.
    """
    return read_time_series_csv(path, COMMAND_HEADER, "command file")


@njit(cache=True)
def _run_stage(
    stage_p: Array,
    encoder_p: Array,
    state: Array,
    commands: Array,
    substeps: int,
    seed: int,
    true_x: Array,
    measured_x: Array,
) -> None:
    x = state[stage.STATE.position]
    v = state[stage.STATE.velocity]
    key = stream_key(seed)
    for k in range(commands.size):
        true_x[k] = x
        _, noise = keyed_normal_pair(key, k)  # the encoder's draw, as in the kernel
        measured_x[k] = sensors.sensor_reading(encoder_p, x, noise)
        for _ in range(substeps):
            x, v = stage.stage_substep(stage_p, x, v, commands[k])


def stage_open_loop_log(
    config: Config,
    times_s: Array,
    command_v: Array,
    seed: int | None = None,
    source: str = "command",
    friction: bool = False,
) -> Array:
    """Drive the config's stage open loop, friction off, and log it in the simulate format.

    The command is sampled at the control rate (linear interpolation of the record, then held
    over each control period, as the controller's DAC does) and integrated with
    :func:`~headmotion.plant.stage.stage_substep` at the plant sub-step, starting at rest in
    the middle of the travel (x = 0 for an unlimited stage). ``x_mm`` is the *encoder reading*
    (the config's encoder noise and quantisation), ``u_v`` the command; the membrane columns
    are 0 (there is no contact). With ``friction=True`` the config's friction is kept, as on a
    rig, to see how it biases a linear fit.

    Returns
    -------
    numpy.ndarray
        One row per control period with the columns of
        :data:`headmotion.sim.kernel.RECORD_COLUMNS`.

    Raises
    ------
    UserError
        When the command exceeds ``stage.command_limit_v`` or the stage reaches its travel.
    """
    times_s = np.asarray(times_s, dtype=float)
    command_v = np.asarray(command_v, dtype=float)
    ts = config.simulation.control_period_s
    limit = config.stage.command_limit_v
    worst = int(np.argmax(np.abs(command_v)))
    if abs(command_v[worst]) > limit:
        raise UserError(
            f"{source}: command_v = {command_v[worst]:g} at time_s = {times_s[worst]:g} exceeds "
            f"stage.command_limit_v = {limit:g} V; a saturated command makes the data nonlinear"
        )
    n = math.floor((times_s[-1] - times_s[0]) / ts + 1e-9) + 1
    t = np.arange(n, dtype=float) * ts
    commands = np.interp(t + times_s[0], times_s, command_v)
    model = StageModel.from_config(config)
    if not friction:
        model = dataclasses.replace(
            model,
            coulomb_forward=0.0,
            coulomb_backward=0.0,
            static_forward=0.0,
            static_backward=0.0,
        )
    low, high = config.stage.travel_min_mm, config.stage.travel_max_mm
    start = 0.5 * (low + high) if math.isfinite(low) and math.isfinite(high) else 0.0
    if not low < start < high:
        start = 0.0
    state = model.initial_state(start)
    true_x = np.zeros(n)
    measured_x = np.zeros(n)
    _run_stage(
        model.params(),
        SensorModel.encoder(config).params(),
        state,
        commands,
        config.simulation.plant_substeps,
        config.simulation.seed if seed is None else seed,
        true_x,
        measured_x,
    )
    hit = np.flatnonzero((true_x >= high) | (true_x <= low))
    if hit.size:
        i = int(hit[0])
        raise UserError(
            f"{source}: the stage reaches its travel limit (x = {true_x[i]:g} mm at t = "
            f"{t[i]:g} s, travel {low:g} to {high:g} mm), which makes the data nonlinear; "
            "lower the amplitude or raise the lowest frequency"
        )
    record = np.zeros((n, kernel.N_RECORD))
    record[:, kernel.RECORD.t_s] = t
    record[:, kernel.RECORD.x_mm] = measured_x
    record[:, kernel.RECORD.u_v] = commands
    record[:, kernel.RECORD.x_ref_mm] = measured_x
    return record


# --------------------------------------------------------------------------------------------
# files


def _csv_text(header: tuple[str, str], excitation: Excitation) -> str:
    rows = np.column_stack([excitation.times_s, excitation.values])
    body = "\n".join(f"{t:.9g},{v:.9g}" for t, v in rows)
    return ",".join(header) + "\n" + body + "\n"


def write_head_motion_csv(path: str | Path, excitation: Excitation) -> None:
    """Write the excitation as a head-motion record ``time_s,displacement_mm``, atomically."""
    write_text(path, _csv_text(HEAD_MOTION_HEADER, excitation))


def write_command_csv(path: str | Path, excitation: Excitation) -> None:
    """Write the excitation as a stage command ``time_s,command_v``, atomically."""
    write_text(path, _csv_text(COMMAND_HEADER, excitation))
