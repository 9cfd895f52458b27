"""The safety supervisor: it screens every sample and owns the safe states.

It sits between the sensors and the controller, and between the controller and the stage.

**Screening** (:func:`screen_force`, :func:`screen_position`, :func:`screen_timing`), before
the controller runs. A sample that fails is *rejected*: the controller is not stepped with it
and the previous command is held.

* force reading missing (dropout), not finite, or beyond the sensor's range;
* force *innovation*: the reading against its one-step prediction from the accepted history.
  P_fn has relative degree one, so the contact force is continuously differentiable and its
  second difference at 1 kHz is bounded by the membrane gains times the largest relative speed:
  under 2 uN, far below the sensor noise. A reading more than ``innovation_sigmas`` noise
  levels (from the self-test) off the prediction is an *outlier* (a spike) and is rejected; if
  the next reading is still off the same prediction, the force has *stepped* (a bias, a broken
  bridge), and the force is unknown. One step is physical: when the tube leaves the membrane
  faster than the viscoelastic membrane follows, the force falls to zero at once; a fall into
  the zero band while the encoder shows the stage backing away faster than
  ``separation_speed_mm_s`` is taken as that separation. The same test seen from the DOB: a
  step in F would make d_hat = Q(x - P_fn^-1 F) move faster than any head can.
* the same force reading, bit for bit, ``stuck_samples`` times in a row: a live sensor dithers
  by at least one count, so the sensor is stuck and the force is unknown (``stuck_detection``
  is off only for an ideal, noise-free sensor);
* an encoder reading that moves more in one sample than the stage can (``encoder_jump_mm``);
* a sample period beyond ``overrun_factor`` Ts (the sample is late); too many in a window, or
  one gap beyond ``max_gap_s``, and the timing is lost.

**Guarding** (:func:`guard_command`), after the controller: the command held at its limit
(saturation); a command beyond breakaway that does not move the stage (stall).

**Watching** the loop: the force, extrapolated ``force_trip_horizon_s`` ahead along its
low-passed rate, above the trip level; contact lost; the force error out of
the band the loop holds (the head moves faster than the loop can follow). The last two are
handed to the procedure, which pauses or aborts by its own rule.

**The safe states** and the one rule that chooses among them (:func:`safe_state_for`):

* the encoder is lost -> DISABLE: without a position nothing can be controlled;
* else, the true force is unknown, or the tube is on the membrane -> RETRACT: back away at a
  bounded speed, at least ``retract_distance_mm``, and on while contact remains. While the
  force is known and the tube is in contact, the retract follows the DOB's head estimate, so
  it backs away from the *membrane*, not from where the stage happened to be;
* else, the drive has failed (a stall) -> DISABLE: the command is 0 and the drive off; a USM
  holds by friction when unpowered;
* else -> HOLD: stay where the stage is.

A safe state is never left by itself: re-arming is an explicit request, accepted only when no
trip condition is present. A RETRACT that does not reach its target in ``retract_timeout_s``
falls to DISABLE, unless the force is known and the tube still on the membrane: then it goes
on trying, since an unpowered drive cannot get away from a head that moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.layout import field_names, packed

# supervisor modes, in order of severity
ARMED = 0
HOLD = 1
RETRACT = 2
DISABLE = 3
MODE_NAMES = ("ARMED", "HOLD", "RETRACT", "DISABLE")

# operator requests (the runtime's command channel)
REQUEST_NONE = 0
REQUEST_HOLD = 1
REQUEST_RETRACT = 2
REQUEST_REARM = 3
REQUEST_START = 4


class AlarmBits(NamedTuple):
    """One bit per alarm; the defaults are the bit indices, in the order of issue 7."""

    force_nonfinite: int = 0
    force_range: int = 1
    force_outlier: int = 2
    force_step: int = 3
    force_stuck: int = 4
    force_missing: int = 5
    force_lost: int = 6
    position_invalid: int = 7
    encoder_jump: int = 8
    position_lost: int = 9
    overrun: int = 10
    timing_lost: int = 11
    saturation: int = 12
    stall: int = 13
    force_trip: int = 14
    contact_lost: int = 15
    motion_excess: int = 16
    procedure_fault: int = 17
    operator: int = 18
    retract_timeout: int = 19
    force_noise: int = 20
    force_negative: int = 21
    force_disagree: int = 22
    force_suspect: int = 23
    travel_limit: int = 24


ALARM_NAMES: tuple[str, ...] = tuple(name.replace("_", "-") for name in field_names(AlarmBits))
ALARM = AlarmBits(*(1 << index for index in AlarmBits()))
"""The alarm bit values (``ALARM.force_stuck`` is ``1 << 4``)."""

FORCE_UNKNOWN = (
    ALARM.force_step
    | ALARM.force_stuck
    | ALARM.force_lost
    | ALARM.force_noise
    | ALARM.force_negative
    | ALARM.force_disagree
    | ALARM.travel_limit
)
"""Alarms after which the true force is unknown until re-arming (beyond the travel bounds the
force reading cannot be right)."""
DRIVE_FAULT = ALARM.stall
TRIPS = (
    FORCE_UNKNOWN
    | ALARM.position_lost
    | ALARM.encoder_jump
    | ALARM.timing_lost
    | ALARM.saturation
    | DRIVE_FAULT
    | ALARM.force_trip
    | ALARM.procedure_fault
    | ALARM.operator
    | ALARM.retract_timeout
    | ALARM.travel_limit
)
"""Alarms that end normal operation: the rule then chooses the safe state."""


def alarm_names(bits: int) -> list[str]:
    """The names of the alarms set in ``bits``.

    Parameters
    ----------
    bits
        Alarm bits (:data:`ALARM`).

    Returns
    -------
    list of str
        Their names, in bit order.
    """
    return [name for index, name in enumerate(ALARM_NAMES) if int(bits) >> index & 1]


class SupervisorParams(NamedTuple):
    """Parameter layout: field sizes."""

    period: int = 1  # Ts, s
    trip_force: int = 1
    sensor_range: int = 1
    innovation_sigmas: int = 1
    innovation_floor: int = 1
    stuck_samples: int = 1
    max_missing: int = 1
    encoder_jump: int = 1
    overrun_period: int = 1  # s
    max_gap: int = 1  # s
    max_overruns: int = 1
    overrun_window: int = 1  # samples
    command_limit: int = 1
    saturation_samples: int = 1
    stall_voltage: int = 1
    stall_samples: int = 1
    stall_motion: int = 1
    contact_min: int = 1
    contact_lost_samples: int = 1
    follow_band: int = 1
    follow_samples: int = 1
    retract_step: int = 1  # mm per sample
    retract_distance: int = 1
    retract_timeout: int = 1  # samples
    travel_min: int = 1
    stuck_detection: int = 1
    separation_speed: int = 1  # mm/s
    trip_horizon: int = 1  # s
    rate_filter: int = 1  # pole of the force-rate low-pass, per sample
    clip_sigmas: int = 1  # innovation (in its noise) beyond which a reading is suspect
    repair_sigmas: int = 1  # innovation beyond which the next reading may repair it
    variance_window: int = 1  # samples of the variance test
    variance_limit: int = 1  # chi-square bound of the window's normalised sum
    mean_pole: int = 1  # pole of the force mean's low-pass (negative-force test), per sample
    negative_sigmas: int = 1  # mean force below -this x its standard deviation: impossible
    mean_variance: int = 1  # variance of that mean and of the tare, in units of sigma^2
    second_enabled: int = 1  # 1 when the second, diverse force channel is fitted
    second_noise: int = 1  # its noise, N
    disagree_sigmas: int = 1  # channel difference beyond this x its standard deviation
    gain_tolerance: int = 1  # the channels' relative calibration tolerance
    approach_travel: int = 1  # largest travel of the approach from its start, mm
    contact_travel: int = 1  # largest travel toward the patient from the touch point, mm
    stop_command: int = 1  # the controlled stop's open-loop retract command, V
    stop_samples: int = 1  # how long it lasts before the drive is powered off


class SupervisorState(NamedTuple):
    """State layout: field sizes."""

    mode: int = 1  # ARMED, HOLD, RETRACT or DISABLE
    alarms: int = 1  # bits raised this sample
    latched: int = 1  # bits raised since arming
    cause: int = 1  # the alarm bits that tripped the safe state
    force: int = 1  # last accepted force reading, tared, N
    force_previous: int = 1  # the accepted reading before it
    force_rate: int = 1  # low-passed rate of the accepted readings, N/s
    history: int = 1  # accepted readings behind the prediction (0, 1 or 2)
    suspect: int = 1  # consecutive readings off the prediction
    suspect_innovation: int = 1  # the first such reading's innovation, N
    missing_force: int = 1  # consecutive rejected force readings
    raw_previous: int = 1  # last raw force reading (stuck detection)
    stuck_count: int = 1
    position: int = 1  # last accepted (or re-anchored) encoder reading, mm
    position_previous: int = 1  # the one before it, mm
    position_seen: int = 1  # whether `position` holds a reading yet
    missing_position: int = 1
    rebase: int = 1  # the encoder jumped: re-base the motion controller
    overruns: int = 1  # overruns in the current window
    window_left: int = 1  # samples left in the overrun window
    saturated: int = 1
    stall_count: int = 1
    stall_anchor: int = 1
    low_force: int = 1  # consecutive samples below contact_min
    off_band: int = 1  # consecutive samples out of the follow band
    tare: int = 1  # force zero from the self-test, N
    noise: int = 1  # force noise from the self-test, N
    hold_reference: int = 1
    retract_reference: int = 1
    retract_target: int = 1
    retract_elapsed: int = 1
    retract_started: int = 1
    retract_estimate: int = 1  # d_hat when the retract last followed it
    command: int = 1  # last command sent, V
    suspect_sign: int = 1  # sign of the last suspect innovation, 0 if none
    repair_force: int = 1  # the line before the suspect reading: its value there, N
    repair_previous: int = 1  # and the reading before, N
    variance_sum: int = 1  # sum of squared innovations in the present window, N^2
    variance_count: int = 1
    mean_force: int = 1  # low-passed tared force, N (negative-force test)
    second_force: int = 1  # in: the second channel's reading, N
    second_valid: int = 1  # in: 1 when it arrived
    difference: int = 1  # low-passed difference of the two channels, N
    travel_phase: int = 1  # 0 none, 1 approach, 2 in contact (as last watched)
    travel_anchor: int = 1  # where that phase began, mm
    stop_left: int = 1  # samples of the controlled stop's open-loop retract still to go
    tested: int = 1  # 1 once the self-test's tare is applied (the zero-based tests run)


PARAMS, N_PARAMS = packed(SupervisorParams)
STATE, N_STATE = packed(SupervisorState)


@dataclass(frozen=True)
class Supervisor:
    """The supervisor's thresholds, from ``[supervisor]`` and the stage and sensor limits."""

    config: Config

    @classmethod
    def from_config(cls, config: Config) -> Supervisor:
        """The supervisor of ``config``.

        Parameters
        ----------
        config
            The configuration.

        Returns
        -------
        Supervisor
            The supervisor.
        """
        return cls(config)

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector.

        Returns
        -------
        numpy.ndarray
            :class:`SupervisorParams`.
        """
        c = self.config
        s, ts = c.supervisor, c.simulation.control_period_s
        p = np.zeros(N_PARAMS)
        mean_pole = math.exp(-ts / s.force_mean_filter_s)
        # the controlled stop backs away as far as the drive's own watchdog retract does
        retract_speed = c.runtime.watchdog_retract_v * c.stage.gain_mm_per_v_s2 / c.stage.pole_rad_s
        stop_s = c.runtime.watchdog_retract_mm / retract_speed
        values = {
            "period": ts,
            "trip_force": s.force_trip_n,
            "sensor_range": s.sensor_range_n,
            "innovation_sigmas": s.innovation_sigmas,
            "innovation_floor": s.innovation_floor_n,
            "stuck_samples": s.stuck_samples,
            "max_missing": s.max_missing_samples,
            "encoder_jump": s.encoder_jump_mm,
            "overrun_period": s.overrun_factor * ts,
            "max_gap": s.max_gap_s,
            "max_overruns": s.max_overruns,
            "overrun_window": round(s.overrun_window_s / ts),
            "command_limit": c.stage.command_limit_v,
            "saturation_samples": s.saturation_samples,
            "stall_voltage": s.stall_voltage_v,
            "stall_samples": s.stall_samples,
            "stall_motion": s.stall_motion_mm,
            "contact_min": s.contact_min_n,
            "contact_lost_samples": s.contact_lost_samples,
            "follow_band": s.follow_band_n,
            "follow_samples": s.follow_samples,
            "retract_step": s.retract_speed_mm_s * ts,
            "retract_distance": s.retract_distance_mm,
            "retract_timeout": round(s.retract_timeout_s / ts),
            "travel_min": c.stage.travel_min_mm,
            "stuck_detection": 1.0 if s.stuck_detection else 0.0,
            "separation_speed": s.separation_speed_mm_s,
            "trip_horizon": s.force_trip_horizon_s,
            "rate_filter": math.exp(-ts / s.force_rate_filter_s),
            "clip_sigmas": s.innovation_clip_sigmas,
            "repair_sigmas": s.innovation_repair_sigmas,
            "variance_window": s.variance_window_samples,
            "variance_limit": variance_limit(
                s.variance_window_samples,
                s.variance_sigmas,
                round(c.procedure.self_test_s / ts),
            ),
            "mean_pole": mean_pole,
            "negative_sigmas": s.negative_force_sigmas,
            "mean_variance": (1.0 - mean_pole) / (1.0 + mean_pole) + ts / c.procedure.self_test_s,
            "second_enabled": 1.0 if c.safety.second_sensor else 0.0,
            "second_noise": c.safety.second_sensor_noise_n,
            "disagree_sigmas": s.disagree_sigmas,
            "gain_tolerance": c.safety.gain_tolerance,
            "approach_travel": c.procedure.initial_gap_mm
            + 2.0 * c.safety.head_envelope_mm
            + c.safety.travel_margin_mm,
            "contact_travel": 2.0 * c.safety.head_envelope_mm
            + indentation_max(c)
            + c.safety.travel_margin_mm,
            "stop_command": -c.runtime.watchdog_retract_v,
            "stop_samples": round(stop_s / ts),
        }
        for name, value in values.items():
            p[getattr(PARAMS, name)] = value
        return p

    def initial_state(self) -> NDArray[np.float64]:
        """Armed, with no history: the first readings are taken as they come.

        Returns
        -------
        numpy.ndarray
            :class:`SupervisorState`.
        """
        state = np.zeros(N_STATE)
        state[STATE.mode] = ARMED
        state[STATE.noise] = self.config.supervisor.nominal_noise_n
        state[STATE.raw_previous] = math.nan
        return state


def variance_limit(window: int, sigmas: float, test_samples: int) -> float:
    """The variance test's bound on a window's sum of squared, normalised innovations.

    For white noise of the self-test's level the sum of ``window`` squared innovations, each
    divided by its variance, is chi-square with ``window`` degrees of freedom; the self-test's
    variance is itself a chi-square estimate of ``test_samples - 1`` degrees. Their ratio is
    F-distributed; its logarithm is near-normal with the variance ``2/window + 2/(test_samples
    - 1)``. The bound is ``sigmas`` of that standard deviation above the mean, on the log
    scale. Capping each square at the repair band (:func:`_variance_and_suspect`) only lowers
    the healthy sum, so the bound stays conservative.

    Parameters
    ----------
    window
        Samples per window.
    sigmas
        How many standard deviations above the mean.
    test_samples
        Samples of the self-test's noise estimate.

    Returns
    -------
    float
        The bound.
    """
    spread = math.sqrt(2.0 / window + 2.0 / max(test_samples - 1, 1))
    return window * math.exp(sigmas * spread)


def indentation_max(config: Config) -> float:
    """The deepest indentation a healthy procedure can reach without a breach, mm.

    The force limit on the softest membrane of the envelope: ``force_limit_n`` over
    ``membrane.nominal_dc_stiffness_n_per_mm`` times ``safety.stiffness_envelope[0]``.

    Parameters
    ----------
    config
        The configuration.

    Returns
    -------
    float
        The indentation, mm.
    """
    softest = config.membrane.nominal_dc_stiffness_n_per_mm * config.safety.stiffness_envelope[0]
    return config.supervisor.force_limit_n / softest


@njit(cache=True, inline="always", error_model="numpy")
def innovation_threshold(
    p: NDArray[np.float64], s: NDArray[np.float64], steps: int, p_at: int = 0, s_at: int = 0
) -> float:
    """How far a reading may lie from a ``steps``-ahead linear prediction, N.

    The prediction ``F1 + steps (F1 - F0)`` from two noisy readings has the noise variance
    ``(1 + (1 + steps)^2 + steps^2) sigma^2`` on top of the new reading's own.

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`).
    steps
        How many steps ahead the prediction reaches.
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The threshold, N.
    """
    factor = math.sqrt(1.0 + (1.0 + steps) ** 2 + steps * steps)
    return max(
        p[p_at + PARAMS.innovation_floor],
        p[p_at + PARAMS.innovation_sigmas] * s[s_at + STATE.noise] * factor,
    )


@njit(cache=True, inline="always", error_model="numpy")
def _variance_and_suspect(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    innovation: float,
    p_at: int = 0,
    s_at: int = 0,
) -> int:
    """The variance test and the suspect band, for an accepted one-step innovation.

    The innovation of a one-step linear prediction has variance ``6 sigma^2`` for white noise
    of level sigma (:func:`innovation_threshold`), and the force's own second difference adds
    under 0.03 mN RMS in contact (docs/safety.md). Once the self-test has measured sigma, over
    each window of ``variance_window`` samples the normalised squares (each capped at the
    repair band) sum to at most a chi-square variable; above ``variance_limit``
    (:func:`variance_limit`) the noise is no longer the sensor's: ``force-noise``. An
    innovation beyond ``repair_sigmas`` of its standard deviation (but inside the outlier
    threshold) is *suspect*: the line it would bend is kept, so that the next reading can
    tell a spike from a change of slope
    (:func:`_repair_spike`). Beyond ``clip_sigmas`` (a false alarm about once in 30 minutes
    at 1 kHz) it is also reported, ``force-suspect``, which is not a trip.

    Parameters
    ----------
    p, s
        The supervisor's vectors; the window and the suspect sign are updated.
    innovation
        The accepted reading's innovation, N.
    p_at, s_at
        Where the supervisor lies inside larger vectors.

    Returns
    -------
    int
        The alarm bits raised.
    """
    alarms = 0
    sigma = s[s_at + STATE.noise]
    variance = 6.0 * sigma * sigma
    if s[s_at + STATE.tested] != 0.0:  # against the self-test's noise, not the nominal one
        # capped at the repair band: one change of slope (a touch) is not noise
        cap = p[p_at + PARAMS.repair_sigmas] ** 2
        s[s_at + STATE.variance_sum] += min(innovation * innovation / variance, cap)
        s[s_at + STATE.variance_count] += 1.0
    if s[s_at + STATE.variance_count] >= p[p_at + PARAMS.variance_window]:
        if s[s_at + STATE.variance_sum] > p[p_at + PARAMS.variance_limit]:
            alarms |= ALARM.force_noise
        s[s_at + STATE.variance_sum] = 0.0
        s[s_at + STATE.variance_count] = 0.0
    spread = math.sqrt(variance)
    if abs(innovation) > p[p_at + PARAMS.repair_sigmas] * spread:
        s[s_at + STATE.suspect_sign] = 1.0 if innovation > 0.0 else -1.0
        # the line before this reading: F_k as it predicted it, and F_k-1
        s[s_at + STATE.repair_force] = 2.0 * s[s_at + STATE.force] - s[s_at + STATE.force_previous]
        s[s_at + STATE.repair_previous] = s[s_at + STATE.force]
        if abs(innovation) > p[p_at + PARAMS.clip_sigmas] * spread:
            alarms |= ALARM.force_suspect
    else:
        s[s_at + STATE.suspect_sign] = 0.0
    return alarms


@njit(cache=True, inline="always", error_model="numpy")
def _repair_spike(s: NDArray[np.float64], tared: float, s_at: int = 0) -> None:
    """After a suspect reading: was it a spike, or did the slope change (a touch)?

    A spike leaves the next reading on the line before it; a change of slope (the force's
    derivative jumps when the tube touches: P_fn has relative degree one) leaves it on the
    line through the suspect reading. When the line before fits better, the suspect reading
    is replaced in the history by that line's value, so it bends no later prediction.

    Parameters
    ----------
    s
        The supervisor's state; the history may be repaired, the suspect is cleared.
    tared
        The present reading, tared, N.
    s_at
        Where the supervisor lies inside a larger state vector.
    """
    s[s_at + STATE.suspect_sign] = 0.0
    before = s[s_at + STATE.repair_force]
    previous = s[s_at + STATE.repair_previous]
    on_line_before = 2.0 * before - previous
    on_line_through = 2.0 * s[s_at + STATE.force] - s[s_at + STATE.force_previous]
    if abs(tared - on_line_before) < abs(tared - on_line_through):
        s[s_at + STATE.force] = before
        s[s_at + STATE.force_previous] = previous


@njit(cache=True, inline="always", error_model="numpy")
def _negative_force(
    p: NDArray[np.float64], s: NDArray[np.float64], tared: float, p_at: int = 0, s_at: int = 0
) -> int:
    """The tube can push but not pull: a mean force below zero is a sensor fault.

    The low-passed tared force of a healthy sensor is at least its true force (>= 0) less
    noise: its standard deviation is ``sigma sqrt(mean_variance)`` (the low-pass's share of
    white noise, ``(1 - a)/(1 + a)``, and the tare's, one over the self-test's samples).
    Below ``-negative_sigmas`` of it the reading is off: a bias or a drift downward.

    Parameters
    ----------
    p, s
        The supervisor's vectors; the mean is updated.
    tared
        The accepted reading, tared, N.
    p_at, s_at
        Where the supervisor lies inside larger vectors.

    Returns
    -------
    int
        ``force-negative`` or 0.
    """
    pole = p[p_at + PARAMS.mean_pole]
    mean = pole * s[s_at + STATE.mean_force] + (1.0 - pole) * tared
    s[s_at + STATE.mean_force] = mean
    spread = s[s_at + STATE.noise] * math.sqrt(p[p_at + PARAMS.mean_variance])
    if s[s_at + STATE.tested] != 0.0 and mean < -p[p_at + PARAMS.negative_sigmas] * spread:
        return ALARM.force_negative
    return 0


@njit(cache=True, inline="always", error_model="numpy")
def screen_second_force(
    p: NDArray[np.float64], s: NDArray[np.float64], p_at: int = 0, s_at: int = 0
) -> int:
    """Cross-check the second, diverse force channel against the accepted force.

    The two channels measure one force; their difference is the sum of two independent white
    noises and a calibration error of at most ``gain_tolerance`` times the force. Its
    low-pass (the negative-force test's) has the standard deviation ``sqrt(sigma_1^2 +
    sigma_2^2) sqrt((1 - a)/(1 + a))``; beyond ``disagree_sigmas`` of it, plus the
    calibration allowance, one channel is wrong and the force is unknown. A second reading
    that did not arrive or is not finite disagrees. Nothing is checked when the channel is
    not fitted.

    Parameters
    ----------
    p, s
        The supervisor's vectors; the second reading is in ``s`` (``second_force``,
        ``second_valid``), the difference's low-pass is updated.
    p_at, s_at
        Where the supervisor lies inside larger vectors.

    Returns
    -------
    int
        ``force-disagree`` or 0.
    """
    if p[p_at + PARAMS.second_enabled] == 0.0 or s[s_at + STATE.tested] == 0.0:
        return 0
    second = s[s_at + STATE.second_force]
    if s[s_at + STATE.second_valid] == 0.0 or not math.isfinite(second):
        return ALARM.force_disagree
    force = s[s_at + STATE.force]
    pole = p[p_at + PARAMS.mean_pole]
    difference = pole * s[s_at + STATE.difference] + (1.0 - pole) * (force - second)
    s[s_at + STATE.difference] = difference
    sigma_1 = s[s_at + STATE.noise]
    sigma_2 = p[p_at + PARAMS.second_noise]
    spread = math.sqrt((sigma_1 * sigma_1 + sigma_2 * sigma_2) * (1.0 - pole) / (1.0 + pole))
    allowed = p[p_at + PARAMS.disagree_sigmas] * spread + p[p_at + PARAMS.gain_tolerance] * abs(
        second
    )
    if abs(difference) > allowed:
        return ALARM.force_disagree
    return 0


@njit(cache=True, inline="always", error_model="numpy")
def watch_travel(
    p: NDArray[np.float64], s: NDArray[np.float64], phase: int, p_at: int = 0, s_at: int = 0
) -> int:
    """Absolute travel bounds: the approach, and the travel toward the patient in contact.

    ``phase`` is 1 in the approach, 2 while the tube is on the membrane, 0 otherwise; a new
    phase anchors at the present position. The approach may move at most the expected gap
    plus the head envelope's peak-to-peak and a margin; in contact the stage may advance at
    most the head envelope's peak-to-peak, plus the deepest indentation of the softest
    membrane and the margin, beyond the touch point. Further, the force reading cannot be
    right: ``travel-limit``.

    Parameters
    ----------
    p, s
        The supervisor's vectors; the anchor is updated.
    phase
        0, 1 (approach) or 2 (in contact).
    p_at, s_at
        Where the supervisor lies inside larger vectors.

    Returns
    -------
    int
        ``travel-limit`` or 0.
    """
    position = s[s_at + STATE.position]
    if phase != s[s_at + STATE.travel_phase]:
        s[s_at + STATE.travel_phase] = phase
        s[s_at + STATE.travel_anchor] = position
    if phase == 0:
        return 0
    bound = p[p_at + PARAMS.approach_travel] if phase == 1 else p[p_at + PARAMS.contact_travel]
    if position - s[s_at + STATE.travel_anchor] > bound:
        return ALARM.travel_limit
    return 0


@njit(cache=True, inline="always", error_model="numpy")
def screen_force(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    reading: float,
    valid: bool,
    p_at: int = 0,
    s_at: int = 0,
) -> int:
    """Screen one force reading; updates the history. Returns the alarm bits raised.

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`); the history is updated.
    reading
        The force reading, N (any value).
    valid
        Whether it arrived.
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    int
        The alarm bits raised (:data:`ALARM`).
    """
    alarms = 0
    accepted = False
    if not valid:
        alarms |= ALARM.force_missing
    elif not math.isfinite(reading):
        alarms |= ALARM.force_nonfinite
    elif abs(reading) > p[p_at + PARAMS.sensor_range]:
        alarms |= ALARM.force_range
    else:
        if p[p_at + PARAMS.stuck_detection] != 0.0 and reading == s[s_at + STATE.raw_previous]:
            s[s_at + STATE.stuck_count] += 1.0
        else:
            s[s_at + STATE.stuck_count] = 1.0
        s[s_at + STATE.raw_previous] = reading
        tared = reading - s[s_at + STATE.tare]
        if s[s_at + STATE.stuck_count] >= p[p_at + PARAMS.stuck_samples]:
            alarms |= ALARM.force_stuck
        elif s[s_at + STATE.history] >= 2.0:
            steps = int(s[s_at + STATE.suspect]) + 1
            if steps == 1 and s[s_at + STATE.suspect_sign] != 0.0:
                _repair_spike(s, tared, s_at)
            slope = s[s_at + STATE.force] - s[s_at + STATE.force_previous]
            innovation = tared - (s[s_at + STATE.force] + steps * slope)
            zero_band = innovation_threshold(p, s, 1, p_at, s_at)
            if steps == 1:
                off = abs(innovation) > zero_band
            else:  # still off the same prediction, the same way, by half the first jump
                first = s[s_at + STATE.suspect_innovation]
                off = innovation * first > 0.0 and abs(innovation) > 0.5 * abs(first)
            separated = False
            velocity = (s[s_at + STATE.position] - s[s_at + STATE.position_previous]) / p[
                p_at + PARAMS.period
            ]
            if off and abs(tared) <= zero_band and velocity <= -p[p_at + PARAMS.separation_speed]:
                # the tube left the membrane: a viscoelastic membrane lags a fast withdrawal,
                # so the force falls to zero at once; the slope before it means nothing now
                off = False
                separated = True
                s[s_at + STATE.history] = 0.0
            if off:
                if steps == 1:
                    s[s_at + STATE.suspect_innovation] = innovation
                    alarms |= ALARM.force_outlier
                else:
                    alarms |= ALARM.force_step
                s[s_at + STATE.suspect] = steps
            else:
                accepted = True
                if steps == 1 and not separated:
                    alarms |= _variance_and_suspect(p, s, innovation, p_at, s_at)
        else:
            accepted = True
        if accepted:
            s[s_at + STATE.suspect] = 0.0
            if s[s_at + STATE.history] >= 1.0:
                rate = (tared - s[s_at + STATE.force]) / p[p_at + PARAMS.period]
                pole = p[p_at + PARAMS.rate_filter]
                s[s_at + STATE.force_rate] = pole * s[s_at + STATE.force_rate] + (1.0 - pole) * rate
            else:
                s[s_at + STATE.force_rate] = 0.0
            s[s_at + STATE.force_previous] = s[s_at + STATE.force]
            s[s_at + STATE.force] = tared
            s[s_at + STATE.history] = min(s[s_at + STATE.history] + 1.0, 2.0)
            alarms |= _negative_force(p, s, tared, p_at, s_at)
    if accepted:
        s[s_at + STATE.missing_force] = 0.0
    else:
        s[s_at + STATE.missing_force] += 1.0
        if s[s_at + STATE.missing_force] > p[p_at + PARAMS.max_missing]:
            alarms |= ALARM.force_lost
    return alarms


@njit(cache=True, inline="always", error_model="numpy")
def screen_position(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    reading: float,
    valid: bool,
    period: float,
    p_at: int = 0,
    s_at: int = 0,
) -> int:
    """Screen one encoder reading; a jump re-anchors the history. Returns the alarm bits.

    The jump threshold is per control period: after a late sample the stage may have moved
    for several (``period`` s since the previous sample).

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`); the history is updated.
    reading
        The encoder reading, mm (any value).
    valid
        Whether it arrived.
    period
        Time since the previous sample, s.
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    int
        The alarm bits raised (:data:`ALARM`).
    """
    alarms = 0
    accepted = False
    periods = max(period / p[p_at + PARAMS.period], 1.0) if math.isfinite(period) else 1.0
    if not valid or not math.isfinite(reading):
        alarms |= ALARM.position_invalid
    elif (
        s[s_at + STATE.position_seen] != 0.0
        and abs(reading - s[s_at + STATE.position]) > p[p_at + PARAMS.encoder_jump] * periods
    ):
        # the stage cannot move that far in one sample: the reading is rejected, and the next
        # ones are judged against it, so a lasting offset is caught once, not forever
        alarms |= ALARM.encoder_jump
        s[s_at + STATE.position] = reading
        s[s_at + STATE.position_previous] = reading
        s[s_at + STATE.rebase] = 1.0
    else:
        accepted = True
        s[s_at + STATE.position_previous] = (
            s[s_at + STATE.position] if s[s_at + STATE.position_seen] else reading
        )
        s[s_at + STATE.position] = reading
        s[s_at + STATE.position_seen] = 1.0
    if accepted:
        s[s_at + STATE.missing_position] = 0.0
    else:
        s[s_at + STATE.missing_position] += 1.0
        if s[s_at + STATE.missing_position] > p[p_at + PARAMS.max_missing]:
            alarms |= ALARM.position_lost
    return alarms


@njit(cache=True, inline="always", error_model="numpy")
def screen_timing(
    p: NDArray[np.float64], s: NDArray[np.float64], period: float, p_at: int = 0, s_at: int = 0
) -> int:
    """Check the time since the previous sample. Returns the alarm bits raised.

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`); the overrun window is updated.
    period
        Time since the previous sample, s (NaN counts as late).
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    int
        The alarm bits raised (:data:`ALARM`).
    """
    alarms = 0
    if s[s_at + STATE.window_left] > 0.0:
        s[s_at + STATE.window_left] -= 1.0
    else:
        s[s_at + STATE.overruns] = 0.0
    if not period <= p[p_at + PARAMS.overrun_period]:  # NaN counts as late
        alarms |= ALARM.overrun
        if s[s_at + STATE.overruns] == 0.0:
            s[s_at + STATE.window_left] = p[p_at + PARAMS.overrun_window]
        s[s_at + STATE.overruns] += 1.0
        if (
            s[s_at + STATE.overruns] >= p[p_at + PARAMS.max_overruns]
            or not period <= p[p_at + PARAMS.max_gap]
        ):
            alarms |= ALARM.timing_lost
    return alarms


@njit(cache=True, inline="always", error_model="numpy")
def watch_loop(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    setpoint: float,
    compensating: bool,
    p_at: int = 0,
    s_at: int = 0,
) -> int:
    """Force trip, contact lost and the loop not following the head. Returns the alarm bits.

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`); the counters are updated.
    setpoint
        The force reference, N.
    compensating
        Whether the procedure compensates (contact and the follow band are watched only then).
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    int
        The alarm bits raised (:data:`ALARM`).
    """
    alarms = 0
    force = s[s_at + STATE.force]
    # trip on the force where it is heading: a startle toward the device raises the force
    # faster than a trip on its present value could leave time to back away
    heading = force + max(s[s_at + STATE.force_rate], 0.0) * p[p_at + PARAMS.trip_horizon]
    if heading > p[p_at + PARAMS.trip_force]:
        alarms |= ALARM.force_trip
    if compensating:
        s[s_at + STATE.low_force] = (
            s[s_at + STATE.low_force] + 1.0 if force < p[p_at + PARAMS.contact_min] else 0.0
        )
        if s[s_at + STATE.low_force] >= p[p_at + PARAMS.contact_lost_samples]:
            alarms |= ALARM.contact_lost
        off = abs(force - setpoint) > p[p_at + PARAMS.follow_band]
        s[s_at + STATE.off_band] = s[s_at + STATE.off_band] + 1.0 if off else 0.0
        if s[s_at + STATE.off_band] >= p[p_at + PARAMS.follow_samples]:
            alarms |= ALARM.motion_excess
    else:
        s[s_at + STATE.low_force] = 0.0
        s[s_at + STATE.off_band] = 0.0
    return alarms


@njit(cache=True, inline="always", error_model="numpy")
def guard_command(
    p: NDArray[np.float64], s: NDArray[np.float64], command: float, p_at: int = 0, s_at: int = 0
) -> int:
    """Saturation and stall, for the command about to be sent. Returns the alarm bits raised.

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`); the counters and the last command are updated.
    command
        The command, V.
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    int
        The alarm bits raised (:data:`ALARM`).
    """
    alarms = 0
    magnitude = abs(command)
    s[s_at + STATE.saturated] = (
        s[s_at + STATE.saturated] + 1.0 if magnitude >= p[p_at + PARAMS.command_limit] else 0.0
    )
    if s[s_at + STATE.saturated] >= p[p_at + PARAMS.saturation_samples]:
        alarms |= ALARM.saturation
    if magnitude > p[p_at + PARAMS.stall_voltage]:
        if (
            s[s_at + STATE.stall_count] == 0.0
            or abs(s[s_at + STATE.position] - s[s_at + STATE.stall_anchor])
            > p[p_at + PARAMS.stall_motion]
        ):
            s[s_at + STATE.stall_anchor] = s[s_at + STATE.position]
            s[s_at + STATE.stall_count] = 1.0
        else:
            s[s_at + STATE.stall_count] += 1.0
            if s[s_at + STATE.stall_count] >= p[p_at + PARAMS.stall_samples]:
                alarms |= ALARM.stall
    else:
        s[s_at + STATE.stall_count] = 0.0
    s[s_at + STATE.command] = command
    return alarms


@njit(cache=True, inline="always", error_model="numpy")
def safe_state_for(latched: int, in_contact: bool) -> int:
    """The one rule: without the encoder nothing can be controlled, DISABLE; else RETRACT if
    the true force is unknown or the tube is on the membrane; else DISABLE if the drive has
    failed; else HOLD.

    Parameters
    ----------
    latched
        The alarm bits raised since arming.
    in_contact
        Whether the tube is on the membrane.

    Returns
    -------
    int
        HOLD, RETRACT or DISABLE.
    """
    if latched & ALARM.position_lost:
        return DISABLE
    if latched & FORCE_UNKNOWN or in_contact:
        return RETRACT
    if latched & DRIVE_FAULT:
        return DISABLE
    return HOLD


@njit(cache=True, inline="always", error_model="numpy")
def force_known(s: NDArray[np.float64], s_at: int = 0) -> bool:
    """Whether the supervisor still trusts the force reading.

    Parameters
    ----------
    s
        The supervisor's state (:class:`SupervisorState`).
    s_at
        Where the supervisor lies inside a larger state vector.

    Returns
    -------
    bool
        No alarm that leaves the force unknown has been raised since arming.
    """
    return not int(s[s_at + STATE.latched]) & FORCE_UNKNOWN


@njit(cache=True, inline="always", error_model="numpy")
def enter_safe_state(s: NDArray[np.float64], mode: int, cause: int, s_at: int = 0) -> None:
    """Move to ``mode`` if it is more severe than the present one; starts a fresh retract.

    Parameters
    ----------
    s
        The supervisor's state (:class:`SupervisorState`), written.
    mode
        The safe state.
    cause
        The alarm bits that call for it.
    s_at
        Where the supervisor lies inside a larger state vector.
    """
    if mode <= s[s_at + STATE.mode]:
        return
    s[s_at + STATE.mode] = mode
    s[s_at + STATE.cause] = int(s[s_at + STATE.cause]) | cause
    s[s_at + STATE.hold_reference] = s[s_at + STATE.position]
    s[s_at + STATE.retract_started] = 0.0
    s[s_at + STATE.retract_elapsed] = 0.0
    s[s_at + STATE.stop_left] = -1.0 if mode == DISABLE else 0.0  # armed by stop_command


@njit(cache=True, inline="always", error_model="numpy")
def stop_command(
    p: NDArray[np.float64], s: NDArray[np.float64], p_at: int = 0, s_at: int = 0
) -> float:
    """The controlled stop of DISABLE: a bounded open-loop retract, then the drive off.

    On entering DISABLE (the encoder lost, a stall, a retract that timed out) the drive is
    not simply switched off on or near the membrane, where an unpowered USM holds the tube
    against a head that moves: for ``stop_samples`` it is commanded ``stop_command`` (away
    from the patient), without the encoder, as the drive's own watchdog retracts; then 0 and
    off. The screening and its alarms go on throughout.

    Parameters
    ----------
    p, s
        The supervisor's vectors; the stop's countdown is advanced.
    p_at, s_at
        Where the supervisor lies inside larger vectors.

    Returns
    -------
    float
        The command, V (0 once the stop is over: the drive is then powered off).
    """
    if s[s_at + STATE.stop_left] < 0.0:  # just entered
        s[s_at + STATE.stop_left] = p[p_at + PARAMS.stop_samples]
    if s[s_at + STATE.stop_left] > 0.0:
        s[s_at + STATE.stop_left] -= 1.0
        return p[p_at + PARAMS.stop_command]
    return 0.0


@njit(cache=True, inline="always", error_model="numpy")
def stopping(s: NDArray[np.float64], s_at: int = 0) -> bool:
    """Whether DISABLE's open-loop retract is still under way (the drive still powered).

    Parameters
    ----------
    s
        The supervisor's state.
    s_at
        Where the supervisor lies inside a larger state vector.

    Returns
    -------
    bool
        True while the controlled stop runs.
    """
    return s[s_at + STATE.mode] == DISABLE and s[s_at + STATE.stop_left] != 0.0


@njit(cache=True, inline="always", error_model="numpy")
def retract_reference(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    estimate: float,
    follow: bool,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """Advance RETRACT's position reference by one sample and return it (mm).

    It starts at the stage position and backs away at the bounded speed. While ``follow``
    (the force is known and the tube still in contact) it also moves with the DOB's head
    estimate, so it backs away from the membrane even as the head comes toward the device.
    Its target is ``retract_distance`` behind the start, pushed further back while contact
    remains, never beyond the travel.

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`); the retract's state is advanced.
    estimate
        The DOB's head estimate d_hat, mm.
    follow
        Whether the reference follows the estimate.
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The position reference, mm.
    """
    if s[s_at + STATE.retract_started] == 0.0:
        s[s_at + STATE.retract_started] = 1.0
        s[s_at + STATE.retract_reference] = s[s_at + STATE.position]
        s[s_at + STATE.retract_target] = (
            s[s_at + STATE.position] - p[p_at + PARAMS.retract_distance]
        )
        s[s_at + STATE.retract_estimate] = estimate
    reference = s[s_at + STATE.retract_reference]
    target = s[s_at + STATE.retract_target]
    if follow:
        shift = estimate - s[s_at + STATE.retract_estimate]
        reference += shift
        target += shift
        if reference - p[p_at + PARAMS.retract_step] < target + p[p_at + PARAMS.retract_step]:
            target = reference - p[p_at + PARAMS.retract_distance]  # still touching: go on back
    s[s_at + STATE.retract_estimate] = estimate
    target = max(target, p[p_at + PARAMS.travel_min])
    reference = max(reference - p[p_at + PARAMS.retract_step], target)
    s[s_at + STATE.retract_reference] = reference
    s[s_at + STATE.retract_target] = target
    s[s_at + STATE.retract_elapsed] += 1.0
    return reference


@njit(cache=True, inline="always", error_model="numpy")
def retract_timed_out(
    p: NDArray[np.float64], s: NDArray[np.float64], in_contact: bool, p_at: int = 0, s_at: int = 0
) -> bool:
    """RETRACT has run its time short of its target, or has nothing left to do, and disabling
    is the better choice.

    While the force is known and the tube is still on the membrane, RETRACT goes on trying
    (a stalled drive may recover): an unpowered USM holds, so disabling it against a head
    that moves would be worse. Unless the retract has reached the end of the travel by the
    encoder while the force still says the membrane: then the encoder is wrong, and the
    controlled stop (open loop) is the way back. With the force unknown, a retract whose
    reference has reached its target ends in the controlled stop too: holding that position
    on the encoder alone is no safer than the unpowered USM's hold, and an encoder that drifts
    toward the device would make the hold creep into a membrane no reading can see (issue 16's
    drift-plus-dropout runs: 6 to 29 N over the next 10 s).

    Parameters
    ----------
    p, s
        Vectors holding the supervisor's parameters (:class:`SupervisorParams`) and state
        (:class:`SupervisorState`).
    in_contact
        Whether the tube is on the membrane.
    p_at, s_at
        Where the supervisor lies inside larger parameter and state vectors.

    Returns
    -------
    bool
        Whether to fall to DISABLE.
    """
    unfinished = s[s_at + STATE.retract_reference] > s[s_at + STATE.retract_target]
    if force_known(s, s_at) and in_contact:
        # still on the membrane with the reading at the end of the travel: from any touch
        # point of the head envelope a healthy retract leaves the membrane long before, so
        # the encoder is wrong (a drift toward the device) and the stage, held by it, creeps
        # in; only the controlled stop, open loop, backs it away
        return not unfinished and s[s_at + STATE.retract_target] <= p[p_at + PARAMS.travel_min]
    if not unfinished:  # (before its first sample the retract has no reference yet)
        return s[s_at + STATE.retract_started] != 0.0 and not force_known(s, s_at)
    return s[s_at + STATE.retract_elapsed] >= p[p_at + PARAMS.retract_timeout]


@njit(cache=True, inline="always", error_model="numpy")
def apply_self_test(s: NDArray[np.float64], force_zero: float, noise: float, s_at: int = 0) -> None:
    """Take the self-test's force zero (tare) and noise (the innovation threshold's scale).

    The accepted history is shifted by the new tare, so the innovation stays continuous.

    Parameters
    ----------
    s
        The supervisor's state (:class:`SupervisorState`), written.
    force_zero
        The self-test's force zero, N.
    noise
        The self-test's force noise, N.
    s_at
        Where the supervisor lies inside a larger state vector.
    """
    shift = force_zero - s[s_at + STATE.tare]
    s[s_at + STATE.tare] = force_zero
    s[s_at + STATE.force] -= shift
    s[s_at + STATE.force_previous] -= shift
    s[s_at + STATE.noise] = noise
    # the zero-based tests start from the tared self-test's mean, 0 by construction (before
    # the tare their low-pass followed raw readings, offset by the zero)
    s[s_at + STATE.mean_force] = 0.0
    s[s_at + STATE.difference] = 0.0
    s[s_at + STATE.variance_sum] = 0.0
    s[s_at + STATE.variance_count] = 0.0
    s[s_at + STATE.tested] = 1.0


@njit(cache=True, inline="always", error_model="numpy")
def rearm(s: NDArray[np.float64], blocking: int, s_at: int = 0) -> bool:
    """Return to ARMED on an explicit request, unless a trip condition is present now.

    Parameters
    ----------
    s
        The supervisor's state (:class:`SupervisorState`), written.
    blocking
        The alarm bits raised this sample.
    s_at
        Where the supervisor lies inside a larger state vector.

    Returns
    -------
    bool
        Whether the supervisor is ARMED again.
    """
    if s[s_at + STATE.mode] == ARMED or blocking & TRIPS:
        return False
    s[s_at + STATE.mode] = ARMED
    s[s_at + STATE.latched] = 0.0
    s[s_at + STATE.cause] = 0.0
    s[s_at + STATE.suspect] = 0.0
    s[s_at + STATE.history] = 0.0
    s[s_at + STATE.saturated] = 0.0
    s[s_at + STATE.stall_count] = 0.0
    s[s_at + STATE.overruns] = 0.0
    return True


DETECTED_BY: dict[str, int] = {
    "nan": ALARM.force_nonfinite,
    "inf": ALARM.force_nonfinite,
    # a reading that steps down below zero shows as a pull, which no membrane gives
    "spike": ALARM.force_outlier | ALARM.force_step | ALARM.force_range | ALARM.force_negative,
    "stuck": ALARM.force_stuck,
    "dropout": ALARM.force_missing,
    "encoder-jump": ALARM.encoder_jump,
    "overrun": ALARM.overrun,
    "stall": ALARM.stall,
    "force-bias": ALARM.force_outlier | ALARM.force_step | ALARM.force_range | ALARM.force_negative,
    # a startle away from the device separates the tube at once: the force steps to zero
    "startle": ALARM.motion_excess
    | ALARM.force_trip
    | ALARM.contact_lost
    | ALARM.force_outlier
    | ALARM.force_step,
    # the force-sensor faults a single channel cannot see in contact: the second channel,
    # the physics (no pull, no travel beyond the envelope), the noise's statistics
    "gain": ALARM.force_disagree
    | ALARM.force_negative
    | ALARM.travel_limit
    | ALARM.force_trip
    | ALARM.force_outlier
    | ALARM.force_step,
    "drift": ALARM.force_disagree | ALARM.force_negative | ALARM.travel_limit | ALARM.force_trip,
    "stuck-noisy": ALARM.force_disagree | ALARM.travel_limit | ALARM.force_stuck,
    "noise": ALARM.force_noise | ALARM.force_suspect | ALARM.force_outlier | ALARM.force_step,
    "encoder-dropout": ALARM.position_invalid,
    "encoder-scale": ALARM.travel_limit | ALARM.force_trip | ALARM.motion_excess,
    "encoder-drift": ALARM.travel_limit | ALARM.force_trip | ALARM.motion_excess,
}
"""The alarms that count as detecting each fault kind of :mod:`headmotion.plant.faults`."""
