"""Device-side fault injection: what goes wrong in the sensors, the drive, the timing and the head.

A fault is ``KIND@TIME_S[:MAGNITUDE]`` (:func:`parse_fault`). The kinds and what MAGNITUDE is:

=============  ==========================================================  ===============
kind           effect from TIME_S on                                      magnitude
=============  ==========================================================  ===============
nan            the force reading is NaN                                    samples
inf            the force reading is +inf (-inf for a negative magnitude)   samples
spike          one force reading is off by MAGNITUDE                       N (signed)
stuck          the force reading freezes at its value                      s
dropout        force samples do not arrive                                 samples
encoder-jump   the encoder reading jumps by MAGNITUDE, and stays off       mm (signed)
overrun        one controller sample is late: the drive holds the command  ms
stall          the stage does not respond to the command                   s
force-bias     the force reading steps by MAGNITUDE, and stays off         N (signed)
startle        the head moves by MAGNITUDE in a smooth step of             mm (signed;
               ``faults.startle_rise_s`` (a hazard, not a device fault)    < 0: toward
                                                                           the device)
gain           the force sensor's gain is MAGNITUDE times its own          factor (> 0)
drift          the force reading's bias ramps at MAGNITUDE                 N/s (signed)
stuck-noisy    the force reading freezes at its value, its noise goes on   s
noise          the force sensor's noise is MAGNITUDE times its own         factor (> 0)
encoder-       encoder samples do not arrive                               samples
dropout
encoder-scale  the encoder's motion from TIME_S on is MAGNITUDE times      factor (> 0)
               the stage's
encoder-drift  the encoder reading drifts at MAGNITUDE                     mm/s (signed)
=============  ==========================================================  ===============

More than one fault combines them: each acts on the reading as the faults before it in the
list left it (a gain on top of a drift, a stuck-noisy freeze of a drifting reading).

Without a magnitude a fault takes the middle of its campaign range in ``[faults]``.

The functions here run on the device side of the simulated loop, per sample, from a packed
fault list, so the simulator, the fault campaign and the runtime's simulated device inject the
same faults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.config import FAULT_KINDS, Config
from headmotion.errors import UserError
from headmotion.layout import packed

MAX_FAULTS = 8
(
    NAN,
    INF,
    SPIKE,
    STUCK,
    DROPOUT,
    ENCODER_JUMP,
    OVERRUN,
    STALL,
    FORCE_BIAS,
    STARTLE,
    GAIN,
    DRIFT,
    STUCK_NOISY,
    NOISE,
    ENCODER_DROPOUT,
    ENCODER_SCALE,
    ENCODER_DRIFT,
) = range(17)
KIND_CODES = {kind: code for code, kind in enumerate(FAULT_KINDS)}
FOREVER = 2.0**62
"""End step of a lasting fault."""
COUNT_KINDS = ("nan", "inf", "dropout", "encoder-dropout")
"""Kinds whose magnitude is a number of samples."""
DURATION_KINDS = ("stuck", "stall", "stuck-noisy")
"""Kinds whose magnitude is a duration, s."""
SIGNED_KINDS = ("spike", "encoder-jump", "force-bias", "startle", "inf", "drift", "encoder-drift")
RATE_KINDS = ("drift", "encoder-drift")
"""Kinds whose magnitude is a rate per second: the slot holds it per control step too."""
FACTOR_KINDS = ("gain", "noise", "encoder-scale")
"""Kinds whose magnitude is a factor on the healthy sensor's (1 is no fault)."""


class FaultSlot(NamedTuple):
    """Layout of one fault in the packed list: field sizes."""

    kind: int = 1
    start: int = 1  # first control step
    end: int = 1  # first step after the fault (FOREVER for lasting faults)
    magnitude: int = 1
    rise: int = 1  # startle: seconds of the smooth step
    start_time: int = 1  # s
    per_step: int = 1  # a rate kind's magnitude per control step (N or mm)


SLOT, SLOT_SIZE = packed(FaultSlot)


class FaultParams(NamedTuple):
    """Layout of the packed fault list: field sizes."""

    in_use: int = 1  # slots in use
    slots: int = MAX_FAULTS * SLOT_SIZE  # one FaultSlot each


class FaultState(NamedTuple):
    """State layout: field sizes."""

    anchor: int = MAX_FAULTS  # per slot, the value a fault froze at its start


PARAMS, N_PARAMS = packed(FaultParams)
STATE, N_STATE = packed(FaultState)


@dataclass(frozen=True)
class Fault:
    """One injected fault.

    Parameters
    ----------
    kind
        One of :data:`~headmotion.config.FAULT_KINDS`.
    time_s
        When it starts, s from the start of the run.
    magnitude
        Its size, in the kind's unit (see the module table).
    rise_s
        For a startle, the duration of its smooth step.
    """

    kind: str
    time_s: float
    magnitude: float
    rise_s: float = 0.0

    @property
    def label(self) -> str:
        """The fault as it is written on the command line."""
        label = f"{self.kind}@{self.time_s:g}:{self.magnitude:g}"
        return f"{label}:{self.rise_s:g}" if self.kind == "startle" else label

    def slot(self, control_period_s: float) -> NDArray[np.float64]:
        """The packed slot of this fault.

        Parameters
        ----------
        control_period_s
            The control period, s (the slot counts in control steps).

        Returns
        -------
        numpy.ndarray
            :class:`FaultSlot`.
        """
        start = round(self.time_s / control_period_s)
        end: float
        if self.kind in COUNT_KINDS:
            end = start + max(round(abs(self.magnitude)), 1)
        elif self.kind in DURATION_KINDS:
            end = start + max(round(self.magnitude / control_period_s), 1)
        elif self.kind in ("spike", "overrun"):
            end = start + 1
        else:
            end = FOREVER
        slot = np.zeros(SLOT_SIZE)
        slot[SLOT.kind] = KIND_CODES[self.kind]
        slot[SLOT.start] = start
        slot[SLOT.end] = end
        slot[SLOT.magnitude] = self.magnitude
        slot[SLOT.rise] = self.rise_s
        slot[SLOT.start_time] = self.time_s
        slot[SLOT.per_step] = self.magnitude * control_period_s if self.kind in RATE_KINDS else 0.0
        return slot


def pack_faults(faults: list[Fault], control_period_s: float) -> NDArray[np.float64]:
    """The packed fault list read by the per-sample functions.

    Parameters
    ----------
    faults
        At most :data:`MAX_FAULTS` faults.
    control_period_s
        The control period, s.

    Returns
    -------
    numpy.ndarray
        :class:`FaultParams`.

    Raises
    ------
    UserError
        When there are more than :data:`MAX_FAULTS` faults.
    """
    if len(faults) > MAX_FAULTS:
        raise UserError(f"--fault: {len(faults)} faults exceed the limit of {MAX_FAULTS}")
    p = np.zeros(N_PARAMS)
    p[PARAMS.in_use] = len(faults)
    for i, fault in enumerate(faults):
        at = PARAMS.slots + i * SLOT_SIZE
        p[at : at + SLOT_SIZE] = fault.slot(control_period_s)
    return p


def default_magnitude(config: Config, kind: str) -> float:
    """The middle of the kind's campaign range; a startle moves toward the device.

    Parameters
    ----------
    config
        The configuration (``[faults]``).
    kind
        One of :data:`~headmotion.config.FAULT_KINDS`.

    Returns
    -------
    float
        The magnitude in the kind's unit.
    """
    low, high = config.faults.magnitude_range(kind)
    middle = 0.5 * (low + high)
    if kind in COUNT_KINDS:
        middle = float(round(middle))
    return -middle if kind == "startle" else middle


def parse_fault(spec: str, config: Config, end_s: float | None = None) -> Fault:
    """Parse ``KIND@TIME_S[:MAGNITUDE]``, or ``startle@TIME_S[:MAGNITUDE[:RISE_S]]``.

    Parameters
    ----------
    spec
        The text, as ``--fault`` takes it.
    config
        The configuration (the default magnitudes and startle rise).
    end_s
        The end of the run, s, when known: a fault must start before it.

    Returns
    -------
    Fault
        The fault.

    Raises
    ------
    UserError
        Naming the part of the spec that is wrong and what is allowed: an unknown kind, a time
        that is not a number, negative or past ``end_s``, or a magnitude that is not a number
        or outside what the kind allows.
    """
    kind, at, rest = spec.partition("@")
    if not at:
        raise UserError(f"--fault {spec!r}: expected KIND@TIME_S[:MAGNITUDE]")
    if kind not in KIND_CODES:
        raise UserError(
            f"--fault {spec!r}: unknown kind {kind!r} (allowed: {', '.join(FAULT_KINDS)})"
        )
    time_text, colon, magnitude_text = rest.partition(":")
    magnitude_text, rise_colon, rise_text = magnitude_text.partition(":")
    if rise_colon and kind != "startle":
        raise UserError(f"--fault {spec!r}: only a startle takes a fourth field (RISE_S)")
    time_s = _number(spec, "TIME_S", time_text)
    if time_s < 0.0:
        raise UserError(f"--fault {spec!r}: TIME_S = {time_text} must be >= 0")
    if end_s is not None and time_s >= end_s:
        raise UserError(
            f"--fault {spec!r}: TIME_S = {time_text} is past the end of the run ({end_s:g} s)"
        )
    if colon:
        magnitude = _number(spec, "MAGNITUDE", magnitude_text)
        if magnitude == 0.0 or (kind not in SIGNED_KINDS and magnitude < 0.0):
            allowed = "non-zero" if kind in SIGNED_KINDS else "positive"
            raise UserError(f"--fault {spec!r}: MAGNITUDE = {magnitude_text} must be {allowed}")
    else:
        magnitude = default_magnitude(config, kind)
    rise = sum(config.faults.startle_rise_s) / 2.0 if kind == "startle" else 0.0
    if rise_colon:
        rise = _number(spec, "RISE_S", rise_text)
        if rise <= 0.0:
            raise UserError(f"--fault {spec!r}: RISE_S = {rise_text} must be positive")
    return Fault(kind, time_s, magnitude, rise)


def _number(spec: str, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"--fault {spec!r}: {name} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"--fault {spec!r}: {name} = {text} is not finite")
    return value


@njit(cache=True, inline="always", error_model="numpy")
def slot_at(i: int, p_at: int = 0) -> int:
    """Where fault slot ``i`` starts.

    Parameters
    ----------
    i
        The slot, ``0 <= i < MAX_FAULTS``.
    p_at
        Where the fault list lies in its parameter vector.

    Returns
    -------
    int
        The offset of the slot's :class:`FaultSlot`.
    """
    return p_at + PARAMS.slots + i * SLOT_SIZE


@njit(cache=True, inline="always", error_model="numpy")
def fault_count(p: NDArray[np.float64], p_at: int = 0) -> int:
    """How many faults the packed list holds.

    Parameters
    ----------
    p
        A vector holding the fault list (:class:`FaultParams`).
    p_at
        Where it lies in ``p``.

    Returns
    -------
    int
        The number of slots in use.
    """
    return int(p[p_at + PARAMS.in_use])


@njit(cache=True, inline="always", error_model="numpy")
def active(p: NDArray[np.float64], i: int, k: int, p_at: int = 0) -> bool:
    """Whether fault ``i`` is active at control step ``k``.

    Parameters
    ----------
    p
        A vector holding the fault list (:class:`FaultParams`).
    i
        The slot.
    k
        The control step.
    p_at
        Where the fault list lies in ``p``.

    Returns
    -------
    bool
        ``start <= k < end``.
    """
    at = slot_at(i, p_at)
    return p[at + SLOT.start] <= k < p[at + SLOT.end]


@njit(cache=True, inline="always", error_model="numpy")
def force_fault(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    k: int,
    reading: float,
    clean: float,
    p_at: int = 0,
    s_at: int = 0,
) -> tuple[float, bool]:
    """The force reading as the faulty sensor reports it at step ``k``, and whether it arrived.

    Parameters
    ----------
    p, s
        Vectors holding the fault list (:class:`FaultParams`) and its state
        (:class:`FaultState`, which a stuck fault writes).
    k
        The control step.
    reading
        The healthy sensor's reading, N.
    clean
        What the healthy sensor would read without its noise (the true force plus its bias),
        N: ``reading - clean`` is the noise a gain, a noise factor or a stuck-noisy fault
        acts on.
    p_at, s_at
        Where the fault list and its state lie in ``p`` and ``s``.

    Returns
    -------
    reading, valid
        The reading as reported, and whether it arrived (False in a dropout).
    """
    valid = True
    noise = reading - clean
    for i in range(fault_count(p, p_at)):
        at = slot_at(i, p_at)
        kind = int(p[at + SLOT.kind])
        lasting = k >= p[at + SLOT.start]
        if kind == FORCE_BIAS and lasting:
            reading += p[at + SLOT.magnitude]
        elif kind == DRIFT and lasting:
            reading += (k - p[at + SLOT.start]) * p[at + SLOT.per_step]
        elif kind == GAIN and lasting:
            reading += (p[at + SLOT.magnitude] - 1.0) * (reading - noise)
        elif kind == NOISE and lasting:
            reading += (p[at + SLOT.magnitude] - 1.0) * noise
        if not active(p, i, k, p_at):
            continue
        if kind == NAN:
            reading = math.nan
        elif kind == INF:
            reading = math.inf if p[at + SLOT.magnitude] > 0.0 else -math.inf
        elif kind == SPIKE:
            reading += p[at + SLOT.magnitude]
        elif kind == STUCK:
            if k == p[at + SLOT.start]:
                s[s_at + STATE.anchor + i] = reading
            reading = s[s_at + STATE.anchor + i]
        elif kind == STUCK_NOISY:  # the bridge is frozen, the amplifier's noise is not
            if k == p[at + SLOT.start]:
                s[s_at + STATE.anchor + i] = reading - noise
            reading = s[s_at + STATE.anchor + i] + noise
        elif kind == DROPOUT:
            valid = False
    return reading, valid


@njit(cache=True, inline="always", error_model="numpy")
def position_fault(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    k: int,
    reading: float,
    p_at: int = 0,
    s_at: int = 0,
) -> tuple[float, bool]:
    """The encoder reading at step ``k`` with any encoder fault applied, and whether it
    arrived.

    Parameters
    ----------
    p, s
        Vectors holding the fault list (:class:`FaultParams`) and its state
        (:class:`FaultState`, where a scale error anchors its origin).
    k
        The control step.
    reading
        The healthy encoder's reading, mm.
    p_at, s_at
        Where the fault list and its state lie in ``p`` and ``s``.

    Returns
    -------
    reading, valid
        The reading as reported (mm), and whether it arrived (False in a dropout).
    """
    valid = True
    for i in range(fault_count(p, p_at)):
        at = slot_at(i, p_at)
        kind = int(p[at + SLOT.kind])
        if k < p[at + SLOT.start]:
            continue
        if kind == ENCODER_JUMP:
            reading += p[at + SLOT.magnitude]
        elif kind == ENCODER_DRIFT:
            reading += (k - p[at + SLOT.start]) * p[at + SLOT.per_step]
        elif kind == ENCODER_SCALE:  # the scale is wrong for the motion from the fault on
            if k == p[at + SLOT.start]:
                s[s_at + STATE.anchor + i] = reading
            anchor = s[s_at + STATE.anchor + i]
            reading = anchor + p[at + SLOT.magnitude] * (reading - anchor)
        elif kind == ENCODER_DROPOUT and active(p, i, k, p_at):
            valid = False
    return reading, valid


@njit(cache=True, inline="always", error_model="numpy")
def stage_stalled(p: NDArray[np.float64], k: int, p_at: int = 0) -> bool:
    """Whether the stage ignores its command at step ``k``.

    Parameters
    ----------
    p
        A vector holding the fault list (:class:`FaultParams`).
    k
        The control step.
    p_at
        Where the fault list lies in ``p``.

    Returns
    -------
    bool
        True while a stall is active.
    """
    for i in range(fault_count(p, p_at)):
        if int(p[slot_at(i, p_at) + SLOT.kind]) == STALL and active(p, i, k, p_at):
            return True
    return False


@njit(cache=True, inline="always", error_model="numpy")
def force_sensor_kind(kind: int) -> bool:
    """Whether fault ``kind`` corrupts only the force sensor's readings.

    Parameters
    ----------
    kind
        A fault kind's code.

    Returns
    -------
    bool
        True for the kinds of the force-sensor rows of docs/hazards.md.
    """
    return (
        kind == NAN
        or kind == INF
        or kind == SPIKE
        or kind == STUCK
        or kind == DROPOUT
        or kind == FORCE_BIAS
        or kind == GAIN
        or kind == DRIFT
        or kind == STUCK_NOISY
        or kind == NOISE
    )


@njit(cache=True, inline="always", error_model="numpy")
def late_steps(p: NDArray[np.float64], k: int, period: float, p_at: int = 0) -> int:
    """How many control periods the controller's sample at step ``k`` is late.

    Parameters
    ----------
    p
        A vector holding the fault list (:class:`FaultParams`).
    k
        The control step.
    period
        The control period, s.
    p_at
        Where the fault list lies in ``p``.

    Returns
    -------
    int
        0 when on time.
    """
    late = 0
    for i in range(fault_count(p, p_at)):
        at = slot_at(i, p_at)
        if int(p[at + SLOT.kind]) == OVERRUN and k == p[at + SLOT.start]:
            late = max(late, int(p[at + SLOT.magnitude] * 0.001 / period + 0.5))
    return late


@njit(cache=True, inline="always", error_model="numpy")
def head_offset(p: NDArray[np.float64], t: float, p_at: int = 0) -> float:
    """Displacement of the head by startles at time ``t``: a raised-cosine step.

    Parameters
    ----------
    p
        A vector holding the fault list (:class:`FaultParams`).
    t
        Time, s.
    p_at
        Where the fault list lies in ``p``.

    Returns
    -------
    float
        The offset, mm.
    """
    offset = 0.0
    for i in range(fault_count(p, p_at)):
        at = slot_at(i, p_at)
        if int(p[at + SLOT.kind]) == STARTLE:
            fraction = (t - p[at + SLOT.start_time]) / p[at + SLOT.rise]
            if fraction >= 1.0:
                offset += p[at + SLOT.magnitude]
            elif fraction > 0.0:
                offset += p[at + SLOT.magnitude] * 0.5 * (1.0 - math.cos(math.pi * fraction))
    return offset
