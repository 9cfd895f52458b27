"""Adaptive feed-forward cancellation of quasi-periodic head motion (``force+dob3+lead+afc``).

Breathing moves the head at 0.2-0.3 Hz, nearly periodically. The canceller estimates that
frequency from the DOB's estimate, and learns, harmonic by harmonic, the amplitudes of a
feed-forward that drives the force error at those frequencies to zero::

    u = sum_h a_h cos(h theta) + b_h sin(h theta),   theta' = w_hat
    a_h' = g e cos(h theta) - lambda a_h,   b_h' = g e sin(h theta) - lambda b_h

with ``e = F_ref - F``. The frequency ``w_hat`` comes from the period between upward crossings
of the estimate through its slowly moving mean (with a hysteresis band against noise).

With ``w_hat`` frozen and no leakage, the canceller is a linear filter from ``e`` to ``u``:
``g s / (s^2 + (h w)^2)`` per harmonic (Bodson, Sacks & Khosla 1994): an internal model of a
sine at ``h w``, so the loop's force error at ``h w`` goes to zero. In discrete time, with the
amplitudes updated before they are used, each harmonic is exactly the filter
``g Ts (1 - cos(h w Ts) z^-1) / (1 - 2 cos(h w Ts) z^-1 + z^-2)``
(:meth:`AdaptiveCanceller.equivalent_sections`), which the tests check against
``scipy.signal.lfilter``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import control as ct
import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.compiled import bounded
from headmotion.config import Config
from headmotion.layout import packed

MAX_HARMONICS = 4


class LearningParams(NamedTuple):
    """Parameter layout: field sizes."""

    enabled: int = 1
    ts: int = 1
    gain: int = 1  # g, mm/(N s)
    harmonics: int = 1
    min_period: int = 1  # s
    max_period: int = 1  # s
    hysteresis: int = 1  # mm
    limit: int = 1  # mm per harmonic
    leakage: int = 1  # per sample
    mean_weight: int = 1  # per sample, of the estimate's moving mean
    smoothing: int = 1  # weight of a new period in the frequency estimate
    frozen_omega: int = 1  # rad/s; > 0 freezes the frequency (analysis, tests)


class LearningState(NamedTuple):
    """State layout: field sizes."""

    omega: int = 1  # rad/s, 0 until the first period is measured
    phase: int = 1  # rad
    mean: int = 1  # mm, the estimate's slow mean
    armed: int = 1  # 1 once the estimate has gone below the hysteresis band
    since_crossing: int = 1  # s
    crossings: int = 1
    output: int = 1  # mm, the latest feed-forward
    cosine: int = MAX_HARMONICS  # a_h, mm
    sine: int = MAX_HARMONICS  # b_h, mm


PARAMS, N_PARAMS = packed(LearningParams)
STATE, N_STATE = packed(LearningState)


@dataclass(frozen=True)
class AdaptiveCanceller:
    """The canceller of ``[compensators]`` (see the module notes).

    Parameters
    ----------
    gain
        g in mm/(N s).
    harmonics
        How many harmonics of the estimated frequency.
    min_hz, max_hz
        The frequencies it follows; periods outside are ignored.
    hysteresis_mm, limit_mm, leakage_per_s
        Noise band of the crossing detector, amplitude limit per harmonic, leakage rate.
    ts
        Sample time, s.
    frozen_hz
        A fixed frequency instead of the estimated one (None: estimate it).
    """

    gain: float
    harmonics: int
    min_hz: float
    max_hz: float
    hysteresis_mm: float
    limit_mm: float
    leakage_per_s: float
    ts: float
    frozen_hz: float | None = None
    mean_corner_hz: float = 0.02
    smoothing: float = 0.5

    @classmethod
    def from_config(cls, config: Config, frozen_hz: float | None = None) -> AdaptiveCanceller:
        """The canceller of ``config``.

        Parameters
        ----------
        config
            The configuration (``[compensators]`` afc settings, the control period).
        frozen_hz
            Freeze the frequency estimate at this frequency (the analysis, the tests), or None.

        Returns
        -------
        AdaptiveCanceller
            The canceller.
        """
        c = config.compensators
        return cls(
            gain=c.afc_gain_mm_per_n_s,
            harmonics=c.afc_harmonics,
            min_hz=c.afc_min_hz,
            max_hz=c.afc_max_hz,
            hysteresis_mm=c.afc_hysteresis_mm,
            limit_mm=c.afc_limit_mm,
            leakage_per_s=c.afc_leakage_per_s,
            ts=config.simulation.control_period_s,
            frozen_hz=frozen_hz,
        )

    def params(self) -> NDArray[np.float64]:
        """The packed parameter vector read by :func:`afc_step`.

        Returns
        -------
        numpy.ndarray
            :class:`LearningParams`.
        """
        p = np.zeros(N_PARAMS)
        p[PARAMS.enabled] = 1.0
        p[PARAMS.ts] = self.ts
        p[PARAMS.gain] = self.gain
        p[PARAMS.harmonics] = min(self.harmonics, MAX_HARMONICS)
        p[PARAMS.min_period] = 1.0 / self.max_hz
        p[PARAMS.max_period] = 1.0 / self.min_hz
        p[PARAMS.hysteresis] = self.hysteresis_mm
        p[PARAMS.limit] = self.limit_mm
        p[PARAMS.leakage] = self.leakage_per_s * self.ts
        p[PARAMS.mean_weight] = 1.0 - math.exp(-2.0 * math.pi * self.mean_corner_hz * self.ts)
        p[PARAMS.smoothing] = self.smoothing
        p[PARAMS.frozen_omega] = 2.0 * math.pi * self.frozen_hz if self.frozen_hz else 0.0
        return p

    def initial_state(self, estimate: float) -> NDArray[np.float64]:
        """Nothing learned yet, the mean at ``estimate`` (mm).

        Parameters
        ----------
        estimate
            The head-motion estimate now, mm.

        Returns
        -------
        numpy.ndarray
            :class:`LearningState`.
        """
        s = np.zeros(N_STATE)
        s[STATE.mean] = estimate
        return s

    def equivalent_sections(
        self, frequency_hz: float
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """The discrete filter e -> u with the frequency frozen, no leakage and no limit, as
        one ``scipy.signal.lfilter`` section (b, a) per harmonic, to be summed:
        ``g Ts (1 - c z^-1)/(1 - 2 c z^-1 + z^-2)`` with ``c = cos(h w Ts)``.

        Sections, not one product: their poles all sit on the unit circle close to z = 1, and
        the product's direct form is too ill-conditioned to evaluate.

        Parameters
        ----------
        frequency_hz
            The frozen frequency, Hz.

        Returns
        -------
        list of (b, a)
            One section per harmonic, in powers of z^-1.
        """
        sections = []
        for h in range(1, self.harmonics + 1):
            c = math.cos(h * 2.0 * math.pi * frequency_hz * self.ts)
            sections.append(
                (self.gain * self.ts * np.array([1.0, -c]), np.array([1.0, -2.0 * c, 1.0]))
            )
        return sections

    def transfer_function(self, frequency_hz: float) -> ct.TransferFunction:
        """The continuous equivalent ``sum_h g s / (s^2 + (h w)^2)`` (for the loop analysis).

        Parameters
        ----------
        frequency_hz
            The frozen frequency, Hz.

        Returns
        -------
        control.TransferFunction
            The canceller from the force error to its feed-forward, mm/N.
        """
        s = ct.tf("s")
        omega = 2.0 * math.pi * frequency_hz
        total = 0 * s
        for h in range(1, self.harmonics + 1):
            total = total + self.gain * s / (s**2 + (h * omega) ** 2)
        return total


@njit(cache=True, inline="always", error_model="numpy")
def afc_step(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    estimate: float,
    force_error: float,
    p_at: int = 0,
    s_at: int = 0,
) -> float:
    """One sample: the feed-forward in mm, from the head-motion estimate (mm) and the force
    error ``F_ref - F`` (N). Returns 0 while the frequency is unknown.

    Parameters
    ----------
    p, s
        Vectors holding the canceller's parameters (:class:`LearningParams`) and state
        (:class:`LearningState`); ``s`` is advanced in place.
    estimate
        The head-motion estimate, mm.
    force_error
        ``F_ref - F``, N (NaN: do not learn from this sample).
    p_at, s_at
        Where the canceller lies inside larger parameter and state vectors.

    Returns
    -------
    float
        The feed-forward, mm.
    """
    if p[p_at + PARAMS.enabled] == 0.0:
        return 0.0
    ts = p[p_at + PARAMS.ts]
    frozen = p[p_at + PARAMS.frozen_omega]
    if frozen > 0.0:
        s[s_at + STATE.omega] = frozen
    else:
        # the period between upward crossings of the estimate through its slow mean
        mean = s[s_at + STATE.mean] + p[p_at + PARAMS.mean_weight] * (
            estimate - s[s_at + STATE.mean]
        )
        s[s_at + STATE.mean] = mean
        deviation = estimate - mean
        band = p[p_at + PARAMS.hysteresis]
        s[s_at + STATE.since_crossing] += ts
        if deviation < -band:
            s[s_at + STATE.armed] = 1.0
        elif deviation > band and s[s_at + STATE.armed] != 0.0:
            s[s_at + STATE.armed] = 0.0
            period = s[s_at + STATE.since_crossing]
            s[s_at + STATE.since_crossing] = 0.0
            s[s_at + STATE.crossings] += 1.0
            if (
                s[s_at + STATE.crossings] > 1.0
                and p[p_at + PARAMS.min_period] <= period <= p[p_at + PARAMS.max_period]
            ):
                omega = 2.0 * math.pi / period
                if s[s_at + STATE.omega] == 0.0:
                    s[s_at + STATE.omega] = omega
                else:
                    s[s_at + STATE.omega] += p[p_at + PARAMS.smoothing] * (
                        omega - s[s_at + STATE.omega]
                    )
    omega = s[s_at + STATE.omega]
    if omega == 0.0 or not math.isfinite(force_error):
        return s[s_at + STATE.output]
    phase = s[s_at + STATE.phase] + omega * ts
    if phase > 2.0 * math.pi:
        phase -= 2.0 * math.pi
    s[s_at + STATE.phase] = phase
    step = p[p_at + PARAMS.gain] * ts * force_error
    keep = 1.0 - p[p_at + PARAMS.leakage]
    limit = p[p_at + PARAMS.limit]
    output = 0.0
    for h in range(bounded(int(p[p_at + PARAMS.harmonics]), MAX_HARMONICS)):
        angle = (h + 1) * phase
        c = math.cos(angle)
        n = math.sin(angle)
        a = keep * s[s_at + STATE.cosine + h] + step * c
        b = keep * s[s_at + STATE.sine + h] + step * n
        amplitude = math.sqrt(a * a + b * b)
        if amplitude > limit:
            a *= limit / amplitude
            b *= limit / amplitude
        s[s_at + STATE.cosine + h] = a
        s[s_at + STATE.sine + h] = b
        output += a * c + b * n
    s[s_at + STATE.output] = output
    return output
