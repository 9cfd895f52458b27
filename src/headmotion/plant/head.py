"""Head-motion sources: the membrane position d(t) in mm, positive toward the device.

Every source compiles to a *program* the simulation kernel evaluates at each plant sub-step:

* ``SINES``: ``d(t) = offset + sum_i A_i sin(w_i t + phi_i)``, exact at any time;
* ``SAMPLES``: a record resampled to the control rate, linearly interpolated between samples
  and held at its last value past the end.

A program is a fixed-length parameter vector plus a sample array (empty for sines), so
scenarios with different head motions can share one compiled kernel and one batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.errors import UserError
from headmotion.io import read_time_series_csv

SINES = 0
SAMPLES = 1

MAX_SINES = 32
# parameter layout
KIND = 0
COUNT = 1  # number of sines, or number of samples
OFFSET = 2  # sines: constant offset; samples: sample period
TERMS = 3  # sines: (amplitude, angular frequency, phase) triples
N_PARAMS = TERMS + 3 * MAX_SINES

CSV_HEADER = ("time_s", "displacement_mm")


class HeadMotion:
    """Base of the head-motion sources."""

    label: str = "head motion"

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """d(t) in mm at the times ``t`` (s)."""
        raise NotImplementedError

    def program(self, control_period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The kernel program: parameter vector and sample array."""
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
        t = np.asarray(t, dtype=float)
        d = np.full_like(t, self.offset_mm)
        for a, f, phase in zip(
            self.amplitudes_mm, self.frequencies_hz, self.phases_rad, strict=True
        ):
            d += a * np.sin(2.0 * np.pi * f * t + phase)
        return d

    def program(self, control_period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        p = np.zeros(N_PARAMS)
        p[KIND] = SINES
        p[COUNT] = len(self.amplitudes_mm)
        p[OFFSET] = self.offset_mm
        for i, (a, f, phase) in enumerate(
            zip(self.amplitudes_mm, self.frequencies_hz, self.phases_rad, strict=True)
        ):
            p[TERMS + 3 * i : TERMS + 3 * i + 3] = (a, 2.0 * math.pi * f, phase)
        return p, np.zeros(1)


def sine(frequency_hz: float, amplitude_mm: float, phase_rad: float = 0.0) -> Multisine:
    """A single sine ``A sin(2 pi f t + phase)``, starting at d = 0 by default."""
    return Multisine((amplitude_mm,), (frequency_hz,), (phase_rad,))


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
        return np.interp(
            np.asarray(t, dtype=float) + self.times_s[0], self.times_s, self.displacement_mm
        )

    def program(self, control_period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = math.floor(self.natural_duration_s / control_period_s + 1e-9) + 1
        samples = self.position(np.arange(n, dtype=np.float64) * control_period_s)
        p = np.zeros(N_PARAMS)
        p[KIND] = SAMPLES
        p[COUNT] = n
        p[OFFSET] = control_period_s
        return p, samples


def read_head_motion_csv(path: str | Path) -> RecordedMotion:
    """Read a head-motion record with the header ``time_s,displacement_mm``.

    Raises
    ------
    UserError
        Naming the line and value when the file is missing, the header is wrong, a value is not
        a finite number, or time is not strictly increasing.
    """
    times, values = read_time_series_csv(path, CSV_HEADER, "head motion file")
    return RecordedMotion(times, values, str(path))


def parse_head_motion(spec: str) -> HeadMotion:
    """Parse ``sine:FREQ_HZ:AMP_MM`` or the path of a CSV record.

    Raises
    ------
    UserError
        When the spec is neither a valid sine nor a readable, valid CSV file.
    """
    if spec.startswith("sine:"):
        parts = spec.split(":")
        if len(parts) != 3:
            raise UserError(f"--head-motion {spec!r}: expected sine:FREQ_HZ:AMP_MM")
        values: list[float] = []
        for name, text in zip(("FREQ_HZ", "AMP_MM"), parts[1:], strict=True):
            try:
                value = float(text)
            except ValueError:
                raise UserError(
                    f"--head-motion {spec!r}: {name} = {text!r} is not a number"
                ) from None
            if not math.isfinite(value) or value <= 0.0:
                raise UserError(f"--head-motion {spec!r}: {name} = {text} must be positive")
            values.append(value)
        return sine(values[0], values[1])
    return read_head_motion_csv(spec)


@njit(cache=True, inline="always", error_model="numpy")
def head_position(p: NDArray[np.float64], samples: NDArray[np.float64], t: float) -> float:
    """Evaluate a head-motion program at time ``t`` (s)."""
    if p[KIND] == SINES:
        d = p[OFFSET]
        for i in range(int(p[COUNT])):
            base = TERMS + 3 * i
            d += p[base] * math.sin(p[base + 1] * t + p[base + 2])
        return d
    position = t / p[OFFSET]
    last = int(p[COUNT]) - 1
    if position >= last:
        return samples[last]
    if position <= 0.0:
        return samples[0]
    k = int(position)
    frac = position - k
    return samples[k] + frac * (samples[k + 1] - samples[k])


PHASORS = 2 * MAX_SINES
"""Length of the phasor and rotation arrays of :func:`head_start` and :func:`head_advance`."""


@njit(cache=True, inline="always", error_model="numpy")
def head_rotation(p: NDArray[np.float64], step: float, rotation: NDArray[np.float64]) -> None:
    """The per-``step`` rotations ``(sin, cos)(w_i step)`` of a sine program's phasors."""
    if p[KIND] == SINES:
        for i in range(int(p[COUNT])):
            omega = p[TERMS + 3 * i + 1]
            rotation[2 * i] = math.sin(omega * step)
            rotation[2 * i + 1] = math.cos(omega * step)


@njit(cache=True, inline="always", error_model="numpy")
def head_start(
    p: NDArray[np.float64], samples: NDArray[np.float64], t: float, phasor: NDArray[np.float64]
) -> float:
    """d(t), and the phasors from which :func:`head_advance` steps on.

    For sines the phasors ``(sin, cos)`` of every term are computed exactly at ``t`` and each
    later step is a rotation (four multiplications instead of a sine); re-starting now and then
    bounds the rounding drift of the rotations.
    """
    if p[KIND] == SINES:
        for i in range(int(p[COUNT])):
            base = TERMS + 3 * i
            angle = p[base + 1] * t + p[base + 2]
            phasor[2 * i] = math.sin(angle)
            phasor[2 * i + 1] = math.cos(angle)
    return head_position(p, samples, t)


@njit(cache=True, inline="always", error_model="numpy")
def head_advance(
    p: NDArray[np.float64],
    samples: NDArray[np.float64],
    t: float,
    phasor: NDArray[np.float64],
    rotation: NDArray[np.float64],
) -> float:
    """d at ``t``, one rotation step after the previous call (or :func:`head_start`)."""
    if p[KIND] != SINES:
        return head_position(p, samples, t)
    d = p[OFFSET]
    for i in range(int(p[COUNT])):
        s, c = phasor[2 * i], phasor[2 * i + 1]
        rs, rc = rotation[2 * i], rotation[2 * i + 1]
        s, c = s * rc + c * rs, c * rc - s * rs
        phasor[2 * i] = s
        phasor[2 * i + 1] = c
        d += p[TERMS + 3 * i] * s
    return d
