"""Head-motion sources: the membrane position d(t) in mm, positive toward the device.

Every source compiles to a *program* the simulation kernel evaluates at each plant sub-step:

* ``SINES``: ``d(t) = offset + sum_i A_i sin(w_i t + phi_i)``, exact at any time;
* ``SAMPLES``: a record resampled to the control rate, linearly interpolated between samples
  and held at its last value past the end.

A program is a fixed-length parameter vector (:class:`HeadParams`) plus a sample array
(a single zero for sines), so scenarios with different head motions can share one compiled
kernel and one batch. The kernels step sines by rotating phasors (:class:`HeadState`) by the
per-sub-step rotations the plant stores in the program (:func:`head_rotation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.errors import UserError
from headmotion.io import read_time_series_csv
from headmotion.layout import packed

SINES = 0
SAMPLES = 1

MAX_SINES = 32
PHASORS = 2 * MAX_SINES
"""Entries of the phasors (state) and of their rotations (parameters): ``(sin, cos)`` per
sine."""


class HeadParams(NamedTuple):
    """Parameter layout of a head-motion program: field sizes (see :mod:`headmotion.layout`)."""

    kind: int = 1  # SINES or SAMPLES
    length: int = 1  # number of sines, or number of samples
    offset: int = 1  # sines: the constant offset, mm
    sample_period: int = 1  # samples: s
    terms: int = 3 * MAX_SINES  # sines: (amplitude, angular frequency, phase) triples
    rotation: int = PHASORS  # sines: (sin, cos)(w_i h) for the plant sub-step h


class HeadState(NamedTuple):
    """State layout: field sizes."""

    phasor: int = PHASORS  # sines: (sin, cos) of every term at the last time stepped to


PARAMS, N_PARAMS = packed(HeadParams)
STATE, N_STATE = packed(HeadState)

CSV_HEADER = ("time_s", "displacement_mm")


class HeadMotion:
    """Base of the head-motion sources."""

    label: str = "head motion"

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """d(t) in mm at the times ``t`` (s).

        Parameters
        ----------
        t
            Times, s.

        Returns
        -------
        numpy.ndarray
            The membrane positions, mm.
        """
        raise NotImplementedError

    def program(self, control_period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The kernel program: parameter vector and sample array.

        Parameters
        ----------
        control_period_s
            The control period, s (recorded motion is resampled to it).

        Returns
        -------
        params, samples
            :class:`HeadParams` and the samples (a single zero for sines).
        """
        raise NotImplementedError

    @property
    def natural_duration_s(self) -> float | None:
        """The record length for recorded motion, ``None`` for endless sources."""
        return None


@dataclass(frozen=True)
class Multisine(HeadMotion):
    """A sum of sines plus an offset.

    Parameters
    ----------
    amplitudes_mm, frequencies_hz, phases_rad
        One entry per sine.
    offset_mm
        Constant membrane position.
    """

    amplitudes_mm: tuple[float, ...]
    frequencies_hz: tuple[float, ...]
    phases_rad: tuple[float, ...]
    offset_mm: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.amplitudes_mm)
        if not (n == len(self.frequencies_hz) == len(self.phases_rad)):
            raise ValueError("amplitudes, frequencies and phases must have the same length")
        if n > MAX_SINES:
            raise UserError(f"head motion: {n} sines exceed the limit of {MAX_SINES}")

    @property
    def label(self) -> str:  # type: ignore[override]
        if len(self.amplitudes_mm) == 1:
            return f"sine {self.frequencies_hz[0]:g} Hz, ±{self.amplitudes_mm[0]:g} mm"
        return f"multisine of {len(self.amplitudes_mm)} tones"

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """d(t) in mm at the times ``t``.

        Parameters
        ----------
        t
            Times, s.

        Returns
        -------
        numpy.ndarray
            The membrane positions, mm.
        """
        t = np.asarray(t, dtype=float)
        d = np.full_like(t, self.offset_mm)
        for a, f, phase in zip(
            self.amplitudes_mm, self.frequencies_hz, self.phases_rad, strict=True
        ):
            d += a * np.sin(2.0 * np.pi * f * t + phase)
        return d

    def program(self, control_period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The kernel program: parameter vector and sample array.

        Parameters
        ----------
        control_period_s
            The control period, s (recorded motion is resampled to it).

        Returns
        -------
        params, samples
            :class:`HeadParams` and the samples (a single zero for sines).
        """
        p = np.zeros(N_PARAMS)
        p[PARAMS.kind] = SINES
        p[PARAMS.length] = len(self.amplitudes_mm)
        p[PARAMS.offset] = self.offset_mm
        for i, (a, f, phase) in enumerate(
            zip(self.amplitudes_mm, self.frequencies_hz, self.phases_rad, strict=True)
        ):
            term = PARAMS.terms + 3 * i
            p[term : term + 3] = (a, 2.0 * math.pi * f, phase)
        return p, np.zeros(1)


def sine(frequency_hz: float, amplitude_mm: float, phase_rad: float = 0.0) -> Multisine:
    """A single sine ``A sin(2 pi f t + phase)``, starting at d = 0 by default.

    Parameters
    ----------
    frequency_hz, amplitude_mm, phase_rad
        The sine's frequency (Hz), amplitude (mm) and phase (rad).

    Returns
    -------
    Multisine
        The motion.
    """
    return Multisine((amplitude_mm,), (frequency_hz,), (phase_rad,))


def with_phase(motion: HeadMotion, phase_rad: float) -> HeadMotion:
    """A sum of sines shifted by ``phase_rad`` (every tone); other motions as they are.

    Parameters
    ----------
    motion
        A head motion.
    phase_rad
        The phase added to every tone, rad.

    Returns
    -------
    HeadMotion
        The shifted motion (``motion`` itself when it is not a sum of sines).
    """
    if isinstance(motion, Multisine):
        return Multisine(
            motion.amplitudes_mm,
            motion.frequencies_hz,
            tuple(p + phase_rad for p in motion.phases_rad),
            motion.offset_mm,
        )
    return motion


@dataclass(frozen=True)
class RecordedMotion(HeadMotion):
    """A recorded displacement, resampled to the control rate.

    The first sample is at simulation time 0 (the record's own time origin is dropped).
    """

    times_s: NDArray[np.float64]
    displacement_mm: NDArray[np.float64]
    source: str = "record"

    @property
    def label(self) -> str:  # type: ignore[override]
        return f"recorded motion from {self.source}"

    @property
    def natural_duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """d(t) in mm at the times ``t``.

        Parameters
        ----------
        t
            Times, s.

        Returns
        -------
        numpy.ndarray
            The membrane positions, mm.
        """
        return np.interp(
            np.asarray(t, dtype=float) + self.times_s[0], self.times_s, self.displacement_mm
        )

    def program(self, control_period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The kernel program: parameter vector and sample array.

        Parameters
        ----------
        control_period_s
            The control period, s (recorded motion is resampled to it).

        Returns
        -------
        params, samples
            :class:`HeadParams` and the samples (a single zero for sines).
        """
        n = math.floor(self.natural_duration_s / control_period_s + 1e-9) + 1
        samples = self.position(np.arange(n, dtype=np.float64) * control_period_s)
        p = np.zeros(N_PARAMS)
        p[PARAMS.kind] = SAMPLES
        p[PARAMS.length] = n
        p[PARAMS.sample_period] = control_period_s
        return p, samples


def read_head_motion_csv(path: str | Path) -> RecordedMotion:
    """Read a head-motion record with the header ``time_s,displacement_mm``.

    Parameters
    ----------
    path
        The CSV file.

    Returns
    -------
    RecordedMotion
        The record.

    Raises
    ------
    UserError
        Naming the line and value when the file is missing, the header is wrong, a value is not
        a finite number, or time is not strictly increasing.
    """
    times, values = read_time_series_csv(path, CSV_HEADER, "head motion file")
    return RecordedMotion(times, values, str(path))


def schroeder_multisine(
    frequencies_hz: tuple[float, ...], amplitudes_mm: tuple[float, ...]
) -> Multisine:
    """A multisine with Schroeder phases ``phi_k = -pi k (k - 1) / n``: a low crest factor,
    so the tones add up to no more travel than needed.

    Parameters
    ----------
    frequencies_hz, amplitudes_mm
        One entry per tone, Hz and mm.

    Returns
    -------
    Multisine
        The motion.
    """
    n = len(frequencies_hz)
    phases = tuple(-math.pi * k * (k - 1) / n for k in range(1, n + 1))
    return Multisine(tuple(amplitudes_mm), tuple(frequencies_hz), phases)


GENERATED_RATE_HZ = 200.0
"""Rate at which the generated sources are drawn (well above their content), then interpolated
to the control rate like a record."""


def _band_limited(
    rng: np.random.Generator, n: int, rate_hz: float, corner_hz: float, rms: float
) -> NDArray[np.float64]:
    """Gaussian noise low-passed at ``corner_hz`` (4th-order Butterworth, forward-backward, so
    zero-phase), scaled to ``rms``; zero mean."""
    import scipy.signal

    if rms == 0.0 or n < 2:
        return np.zeros(n)
    white = rng.standard_normal(n + 2000)
    sos = scipy.signal.butter(4, corner_hz, fs=rate_hz, output="sos")
    shaped = scipy.signal.sosfiltfilt(sos, white)[1000 : 1000 + n]
    shaped -= shaped.mean()
    return np.asarray(shaped * (rms / max(float(np.std(shaped)), 1e-300)), dtype=float)


@dataclass(frozen=True)
class BandLimitedNoise(RecordedMotion):
    """Gaussian head motion, band-limited (A22): white noise through a 4th-order Butterworth
    low-pass at ``bandwidth_hz``, scaled to ``rms_mm``, drawn from ``seed``."""

    @classmethod
    def generate(
        cls, bandwidth_hz: float, rms_mm: float, seed: int, duration_s: float = 600.0
    ) -> BandLimitedNoise:
        """Draw the motion.

        Parameters
        ----------
        bandwidth_hz
            The low-pass corner, Hz.
        rms_mm
            The RMS displacement, mm.
        seed
            The random seed.
        duration_s
            The record's length, s.

        Returns
        -------
        BandLimitedNoise
            The motion.
        """
        rng = np.random.default_rng(seed)
        n = round(duration_s * GENERATED_RATE_HZ) + 1
        times = np.arange(n) / GENERATED_RATE_HZ
        values = _band_limited(rng, n, GENERATED_RATE_HZ, bandwidth_hz, rms_mm)
        return cls(times, values, f"noise {bandwidth_hz:g} Hz, {rms_mm:g} mm RMS, seed {seed}")

    @property
    def label(self) -> str:  # type: ignore[override]
        return f"band-limited {self.source}"


PHYSIOLOGICAL_PRESETS: dict[str, dict[str, float]] = {
    # quiet breathing, seated: 15 breaths/min
    "calm": {"breath_hz": 0.25, "breath_mm": 0.5},
    # deep breathing, 12 breaths/min, a larger excursion and more variability
    "deep": {"breath_hz": 0.2, "breath_mm": 1.0, "variability": 0.15, "drift_mm": 0.3},
    # calm breathing with a startle of 2 mm in 150 ms at 25 s
    "startle": {"breath_hz": 0.25, "breath_mm": 0.5, "event_mm": 2.0, "event_at_s": 25.0},
    # calm breathing with a swallow: 1 mm over 300 ms at 25 s, back within 1.5 s
    "swallow": {
        "breath_hz": 0.25,
        "breath_mm": 0.5,
        "event_mm": 1.0,
        "event_at_s": 25.0,
        "event_rise_s": 0.3,
        "event_return_s": 1.5,
    },
}
PHYSIOLOGICAL_DEFAULTS: dict[str, float] = {
    "breath_hz": 0.25,  # respiration, 12-18 per minute (A22)
    "breath_mm": 0.5,  # amplitude of the breathing motion at the ear (A22)
    "variability": 0.08,  # relative wander of the breathing rate and depth
    "harmonic": 0.2,  # second harmonic, relative: inhalation and exhalation differ in shape
    "drift_mm": 0.15,  # slow postural drift, RMS, below 0.02 Hz
    "cardiac_hz": 1.2,
    "cardiac_mm": 0.02,
    "event_mm": 0.0,  # a sudden event (startle, swallow): peak displacement, signed
    "event_at_s": 25.0,
    "event_rise_s": 0.15,  # 100-300 ms (A22)
    "event_return_s": 1.0,
    "seed": 1.0,
    "duration_s": 600.0,
}


@dataclass(frozen=True)
class PhysiologicalMotion(RecordedMotion):
    """Head motion of an awake, seated patient (assumption A22, docs/head-motion.md):

    * breathing: a quasi-periodic motion at ``breath_hz`` whose rate and depth wander by
      ``variability`` (band-limited below 0.05 Hz), with a second harmonic;
    * slow postural drift, band-limited below 0.02 Hz;
    * a small cardiac component at ``cardiac_hz``;
    * optionally one sudden event (startle or swallow) of ``event_mm`` at ``event_at_s``: a
      raised-cosine rise over ``event_rise_s``, then an exponential return over
      ``event_return_s``.
    """

    parameters: tuple[tuple[str, float], ...] = ()

    @classmethod
    def generate(cls, name: str = "custom", **parameters: float) -> PhysiologicalMotion:
        """Draw the motion; unknown parameter names are a :class:`UserError`.

        Parameters
        ----------
        name
            The motion's name, for its label.
        **parameters
            Values overriding :data:`PHYSIOLOGICAL_DEFAULTS`.

        Returns
        -------
        PhysiologicalMotion
            The motion.
        """
        unknown = sorted(set(parameters) - set(PHYSIOLOGICAL_DEFAULTS))
        if unknown:
            raise UserError(
                f"--head-motion physio: unknown parameter {unknown[0]!r} (allowed: "
                f"{', '.join(PHYSIOLOGICAL_DEFAULTS)})"
            )
        v = {**PHYSIOLOGICAL_DEFAULTS, **parameters}
        rng = np.random.default_rng(int(v["seed"]))
        rate = GENERATED_RATE_HZ
        n = round(v["duration_s"] * rate) + 1
        t = np.arange(n) / rate
        wander = _band_limited(rng, n, rate, 0.05, v["variability"])
        depth = _band_limited(rng, n, rate, 0.05, v["variability"])
        phase = 2.0 * math.pi * v["breath_hz"] * np.cumsum(1.0 + wander) / rate
        breathing = (
            v["breath_mm"]
            * (1.0 + depth)
            * (np.sin(phase) + v["harmonic"] * np.sin(2.0 * phase + 0.5))
            / (1.0 + v["harmonic"])
        )
        drift = _band_limited(rng, n, rate, 0.02, v["drift_mm"])
        cardiac = v["cardiac_mm"] * np.sin(
            2.0 * math.pi * v["cardiac_hz"] * t + rng.uniform(0, 2 * math.pi)
        )
        event = np.zeros(n)
        if v["event_mm"] != 0.0:
            since = t - v["event_at_s"]
            rise = np.clip(since / v["event_rise_s"], 0.0, 1.0)
            event = v["event_mm"] * 0.5 * (1.0 - np.cos(math.pi * rise))
            back = since > v["event_rise_s"]
            event[back] *= np.exp(-(since[back] - v["event_rise_s"]) / v["event_return_s"])
        d = breathing + drift + cardiac + event
        d -= d[0]  # start from the membrane at rest at the touch point
        return cls(t, d, f"physio:{name}", tuple(sorted(v.items())))

    @property
    def label(self) -> str:  # type: ignore[override]
        return f"physiological motion ({self.source})"


def _number(spec: str, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"--head-motion {spec!r}: {name} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"--head-motion {spec!r}: {name} = {text} must be finite")
    return value


def _positive(spec: str, name: str, text: str) -> float:
    value = _number(spec, name, text)
    if value <= 0.0:
        raise UserError(f"--head-motion {spec!r}: {name} = {text} must be positive")
    return value


HEAD_MOTION_HELP = (
    "sine:FREQ_HZ:AMP_MM, multisine:F1:A1,F2:A2,..., noise:BANDWIDTH_HZ:RMS_MM[:SEED], "
    "physio:PRESET[,KEY=VALUE...] (presets: " + ", ".join(PHYSIOLOGICAL_PRESETS) + "), "
    "or a CSV file (time_s,displacement_mm)"
)


def parse_head_motion(spec: str) -> HeadMotion:
    """Parse a head-motion spec (:data:`HEAD_MOTION_HELP`).

    Parameters
    ----------
    spec
        The spec, as ``--head-motion`` takes it.

    Returns
    -------
    HeadMotion
        The motion.

    Raises
    ------
    UserError
        Naming the spec and the part that is wrong, or for an unreadable or invalid CSV file.
    """
    if spec.startswith("sine:"):
        parts = spec.split(":")
        if len(parts) != 3:
            raise UserError(f"--head-motion {spec!r}: expected sine:FREQ_HZ:AMP_MM")
        return sine(_positive(spec, "FREQ_HZ", parts[1]), _positive(spec, "AMP_MM", parts[2]))
    if spec.startswith("multisine:"):
        tones = spec[len("multisine:") :].split(",")
        frequencies, amplitudes = [], []
        for tone in tones:
            pair = tone.split(":")
            if len(pair) != 2:
                raise UserError(
                    f"--head-motion {spec!r}: expected multisine:F1:A1,F2:A2,... (got {tone!r})"
                )
            frequencies.append(_positive(spec, "FREQ_HZ", pair[0]))
            amplitudes.append(_positive(spec, "AMP_MM", pair[1]))
        if len(tones) > MAX_SINES:
            raise UserError(f"--head-motion {spec!r}: at most {MAX_SINES} tones")
        return schroeder_multisine(tuple(frequencies), tuple(amplitudes))
    if spec.startswith("noise:"):
        parts = spec.split(":")
        if len(parts) not in (3, 4):
            raise UserError(f"--head-motion {spec!r}: expected noise:BANDWIDTH_HZ:RMS_MM[:SEED]")
        seed = parts[3] if len(parts) == 4 else "1"
        if not seed.isdigit():
            raise UserError(f"--head-motion {spec!r}: SEED = {seed!r} must be a whole number")
        return BandLimitedNoise.generate(
            _positive(spec, "BANDWIDTH_HZ", parts[1]),
            _positive(spec, "RMS_MM", parts[2]),
            int(seed),
        )
    if spec.startswith("physio:"):
        items = spec[len("physio:") :].split(",")
        name = items[0]
        if name not in PHYSIOLOGICAL_PRESETS:
            raise UserError(
                f"--head-motion {spec!r}: unknown preset {name!r} (allowed: "
                f"{', '.join(PHYSIOLOGICAL_PRESETS)})"
            )
        parameters = dict(PHYSIOLOGICAL_PRESETS[name])
        for item in items[1:]:
            key, _, text = item.partition("=")
            if not text:
                raise UserError(f"--head-motion {spec!r}: expected KEY=VALUE, got {item!r}")
            parameters[key] = _number(spec, key, text)
        for key in ("breath_hz", "duration_s", "event_rise_s", "event_return_s", "cardiac_hz"):
            if key in parameters and parameters[key] <= 0.0:
                raise UserError(f"--head-motion {spec!r}: {key} must be positive")
        return PhysiologicalMotion.generate(spec[len("physio:") :], **parameters)
    return read_head_motion_csv(spec)


@njit(cache=True, inline="always", error_model="numpy")
def head_position(
    p: NDArray[np.float64], samples: NDArray[np.float64], t: float, p_at: int = 0
) -> float:
    """Evaluate a head-motion program at a time.

    Parameters
    ----------
    p
        A vector holding the program (:class:`HeadParams`).
    samples
        The program's samples (a single zero for sines).
    t
        Time, s.
    p_at
        Where the program lies in ``p``.

    Returns
    -------
    float
        d(t), mm.
    """
    P = PARAMS
    if p[p_at + P.kind] == SINES:
        d = p[p_at + P.offset]
        for i in range(int(p[p_at + P.length])):
            base = p_at + P.terms + 3 * i
            d += p[base] * math.sin(p[base + 1] * t + p[base + 2])
        return d
    position = t / p[p_at + P.sample_period]
    last = int(p[p_at + P.length]) - 1
    if position >= last:
        return samples[last]
    if position <= 0.0:
        return samples[0]
    k = int(position)
    frac = position - k
    return samples[k] + frac * (samples[k + 1] - samples[k])


@njit(cache=True, inline="always", error_model="numpy")
def head_rotation(p: NDArray[np.float64], step: float, p_at: int = 0) -> None:
    """Store the per-``step`` rotations ``(sin, cos)(w_i step)`` of a sine program's phasors.

    Parameters
    ----------
    p
        A vector holding the program (:class:`HeadParams`); its ``rotation`` is written.
    step
        The time step the phasors advance by, s (the plant sub-step).
    p_at
        Where the program lies in ``p``.
    """
    P = PARAMS
    if p[p_at + P.kind] == SINES:
        for i in range(int(p[p_at + P.length])):
            omega = p[p_at + P.terms + 3 * i + 1]
            p[p_at + P.rotation + 2 * i] = math.sin(omega * step)
            p[p_at + P.rotation + 2 * i + 1] = math.cos(omega * step)


@njit(cache=True, inline="always", error_model="numpy")
def head_start(
    p: NDArray[np.float64],
    samples: NDArray[np.float64],
    t: float,
    s: NDArray[np.float64],
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """d(t), and the phasors from which :func:`head_advance` steps on.

    For sines the phasors ``(sin, cos)`` of every term are computed exactly at ``t`` and each
    later step is a rotation (four multiplications instead of a sine); re-starting now and then
    bounds the rounding drift of the rotations.

    Parameters
    ----------
    p, samples
        The program (:class:`HeadParams`) and its samples.
    t
        Time, s.
    s
        A vector holding the phasors (:class:`HeadState`), written here.
    p_at, s_at
        Where the program and the phasors lie in ``p`` and ``s``.

    Returns
    -------
    float
        d(t), mm.
    """
    P = PARAMS
    if p[p_at + P.kind] == SINES:
        phasor = s_at + STATE.phasor
        for i in range(int(p[p_at + P.length])):
            base = p_at + P.terms + 3 * i
            angle = p[base + 1] * t + p[base + 2]
            s[phasor + 2 * i] = math.sin(angle)
            s[phasor + 2 * i + 1] = math.cos(angle)
    return head_position(p, samples, t, p_at)


@njit(cache=True, inline="always", error_model="numpy")
def head_advance(
    p: NDArray[np.float64],
    samples: NDArray[np.float64],
    t: float,
    s: NDArray[np.float64],
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """d at ``t``, one rotation step after the previous call (or :func:`head_start`).

    Parameters
    ----------
    p, samples
        The program (:class:`HeadParams`, its rotations stored by :func:`head_rotation`) and
        its samples.
    t
        Time, s (one rotation step after the previous call).
    s
        A vector holding the phasors (:class:`HeadState`), advanced here.
    p_at, s_at
        Where the program and the phasors lie in ``p`` and ``s``.

    Returns
    -------
    float
        d(t), mm.
    """
    P = PARAMS
    if p[p_at + P.kind] != SINES:
        return head_position(p, samples, t, p_at)
    d = p[p_at + P.offset]
    phasor = s_at + STATE.phasor
    rotation = p_at + P.rotation
    for i in range(int(p[p_at + P.length])):
        s_i, c_i = s[phasor + 2 * i], s[phasor + 2 * i + 1]
        rs, rc = p[rotation + 2 * i], p[rotation + 2 * i + 1]
        s_i, c_i = s_i * rc + c_i * rs, c_i * rc - s_i * rs
        s[phasor + 2 * i] = s_i
        s[phasor + 2 * i + 1] = c_i
        d += p[p_at + P.terms + 3 * i] * s_i
    return d
