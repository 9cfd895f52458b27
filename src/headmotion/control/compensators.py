"""The compensators beyond the paper: estimators of the head motion and the feed-forward of
their estimate (docs/compensators.md).

Every compensation mode with a feed-forward has the same structure as the paper's DOB::

    d_hat = E_x(s) x - E_F(s) F          (a linear estimator of the head motion)
    x_ref = C_f (F_ref - F) + H(s) d_hat  (+ the adaptive canceller's output, if any)

so one compiled per-sample path runs them all: two filters for the estimator (the DOB's
:func:`~headmotion.control.dob.dob_step`) and one for the feed-forward. What differs is the
filters:

``force+dob``
    the paper: ``E_x = Q``, ``E_F = Q / P_fn`` with the second-order Q of eq. (10), ``H = 1``.
``force+dob3``
    the third-order binomial ``Q3 = (3 tau s + 1)/(tau s + 1)^3``: ``1 - Q3`` has a double zero
    at s = 0 where the paper's ``1 - Q`` has a single one, so the estimate's lag falls from
    first to second order in frequency, for the same roll-off of the noise.
``force+dob3+lead``
    Q3, and ``H = G_m^-1 / (T_h s + 1)``: the feed-forward leads by the motion loop's lag,
    so the stage lands on the estimate instead of following it late.
``force+kf``
    a Kalman estimator of the head motion (white jerk, the membrane P_fn, the force
    measurement), in its steady state, and the same ``H``; its estimation error has a triple
    zero at s = 0.
``force+dob3+lead+afc``
    ``force+dob3+lead``, and an adaptive canceller (:mod:`headmotion.control.learning`) that
    learns the quasi-periodic force error left at the estimated head-motion frequency and its
    harmonics, and cancels it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.lti import DigitalFilter, Method, SectionFilter, StateSpace

Polynomial = tuple[float, ...]
Rational = tuple[Polynomial, Polynomial]
IDENTITY: Rational = ((1.0,), (1.0,))


def binomial_q(frequency_hz: float) -> Rational:
    """``Q3(s) = (3 tau s + 1)/(tau s + 1)^3`` with ``tau = 1/(2 pi f)``: numerator, denominator.

    ``1 - Q3 = tau^2 s^2 (tau s + 3)/(tau s + 1)^3``: a double zero at s = 0.

    Parameters
    ----------
    frequency_hz
        f, Hz.

    Returns
    -------
    Rational
        Q3(s) as (numerator, denominator), highest power first.
    """
    tau = 1.0 / (2.0 * math.pi * frequency_hz)
    numerator = (3.0 * tau, 1.0)
    denominator = tuple(np.polymul(np.polymul([tau, 1.0], [tau, 1.0]), [tau, 1.0]).tolist())
    return numerator, denominator


def _state_space(rational: Rational) -> StateSpace:
    return StateSpace.from_tf(list(rational[0]), list(rational[1]))


def _tf(rational: Rational) -> ct.TransferFunction:
    return ct.tf(list(rational[0]), list(rational[1]))


@dataclass(frozen=True)
class LinearEstimator:
    """``d_hat = E_x x - E_F F``: two continuous filters, each discretised once.

    Parameters
    ----------
    position_filter, force_filter
        E_x (1/1) and E_F (mm/N) as (numerator, denominator), highest power first; both proper.
    ts, method
        Sample time (s) and discretisation.
    """

    position_filter: Rational
    force_filter: Rational
    ts: float
    method: Method = "tustin"

    def discrete(self) -> tuple[StateSpace, StateSpace]:
        """E_x and E_F at the control rate.

        Returns
        -------
        position, force
            The discrete state-space models of E_x and E_F.
        """
        return (
            _state_space(self.position_filter).discretize(self.ts, self.method),
            _state_space(self.force_filter).discretize(self.ts, self.method),
        )

    def filters(
        self,
    ) -> tuple[DigitalFilter | SectionFilter, DigitalFilter | SectionFilter]:
        """The difference equations of E_x and E_F.

        With Tustin they are second-order sections (:class:`~headmotion.lti.SectionFilter`):
        these estimators put poles well below the Q-filter's 4 Hz, at 1 kHz within 1e-3 of
        z = 1, where one polynomial of order 4-5 is ill-conditioned (the Kalman estimator's
        response at 0.1 Hz moved by a third of its estimation error with one rounding of one
        coefficient, and so differed between CPUs whose LAPACK rounds differently). With ZOH
        they stay in direct form.

        Returns
        -------
        position, force
            The digital filters of E_x and E_F.
        """
        if self.method == "tustin":
            return (
                SectionFilter.tustin(*self.position_filter, self.ts),
                SectionFilter.tustin(*self.force_filter, self.ts),
            )
        position, force = self.discrete()
        return DigitalFilter.from_state_space(position), DigitalFilter.from_state_space(force)

    def params(self) -> NDArray[np.float64]:
        """The packed vector read by :func:`~headmotion.control.dob.dob_step`.

        Returns
        -------
        numpy.ndarray
            :class:`~headmotion.control.dob.DobParams`: E_x, then E_F.
        """
        position, force = self.filters()
        return np.concatenate([position.packed(), force.packed()])

    def initial_state(self, position: float, force: float) -> NDArray[np.float64]:
        """Both filters settled at a constant position (mm) and force (N).

        Parameters
        ----------
        position, force
            The constant inputs, mm and N.

        Returns
        -------
        numpy.ndarray
            :class:`~headmotion.control.dob.DobState`.
        """
        position_filter, force_filter = self.filters()
        return np.concatenate(
            [position_filter.steady_state(position), force_filter.steady_state(force)]
        )

    def steady_estimate(self, position: float, force: float) -> float:
        """The estimate for constant inputs: ``E_x(0) x - E_F(0) F``.

        Parameters
        ----------
        position, force
            The constant inputs, mm and N.

        Returns
        -------
        float
            The estimate, mm.
        """
        (bx, ax), (bf, af) = self.position_filter, self.force_filter
        return position * bx[-1] / ax[-1] - force * bf[-1] / af[-1]

    def transfer_functions(self) -> tuple[ct.TransferFunction, ct.TransferFunction]:
        """E_x and E_F as python-control transfer functions (for the loop analysis).

        Returns
        -------
        position, force
            E_x(s) and E_F(s).
        """
        return _tf(self.position_filter), _tf(self.force_filter)


def q_estimator(config: Config, q: Rational) -> LinearEstimator:
    """The DOB structure with the low-pass ``q``: ``E_x = Q``, ``E_F = Q P_fn^-1``.

    Parameters
    ----------
    config
        The configuration (the nominal membrane, the control period, the discretisation).
    q
        Q(s) as (numerator, denominator).

    Returns
    -------
    LinearEstimator
        The estimator.
    """
    membrane = config.membrane
    force = (
        tuple(np.polymul(q[0], membrane.nominal_denominator).tolist()),
        tuple(np.polymul(q[1], membrane.nominal_numerator).tolist()),
    )
    return LinearEstimator(q, force, config.simulation.control_period_s, config.dob.discretization)


@dataclass(frozen=True)
class KalmanDesign:
    """The steady-state Kalman estimator of the head motion.

    Model, with the stage position x known and the force F measured::

        m' = A_m m + B_m (x - d),  F = C_m m + v        (the membrane P_fn, realised)
        d''' = w                                        (white jerk)

    in the state ``z = [m, d, d', d'']``. With intensities ``W`` (jerk) and ``V`` (force), the
    ratio ``W / V = w_b^6 / k^2`` (``k = P_fn(0)``) puts the estimator's bandwidth at ``w_b``.

    Attributes
    ----------
    A, B, G, C
        The model: ``z' = A z + B x + G w``, ``F = C z + v``.
    gain
        The Kalman gain L (the estimator is ``z_hat' = A z_hat + B x + L (F - C z_hat)``).
    covariance
        The steady-state error covariance P (per unit V).
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    G: NDArray[np.float64]
    C: NDArray[np.float64]
    process_intensity: float
    gain: NDArray[np.float64]
    covariance: NDArray[np.float64]

    @classmethod
    def from_config(cls, config: Config) -> KalmanDesign:
        """The estimator of ``config`` (``[compensators] kalman_bandwidth_hz``).

        Parameters
        ----------
        config
            The configuration.

        Returns
        -------
        KalmanDesign
            The model and the steady-state gain.
        """
        membrane = StateSpace.from_tf(
            config.membrane.nominal_numerator, config.membrane.nominal_denominator
        )
        n_m = membrane.order
        n = n_m + 3
        A = np.zeros((n, n))
        A[:n_m, :n_m] = membrane.A
        A[:n_m, n_m] = -membrane.B  # the membrane is driven by x - d
        A[n_m, n_m + 1] = 1.0
        A[n_m + 1, n_m + 2] = 1.0
        B = np.zeros(n)
        B[:n_m] = membrane.B
        G = np.zeros(n)
        G[n_m + 2] = 1.0
        C = np.zeros(n)
        C[:n_m] = membrane.C
        stiffness = config.membrane.nominal_numerator[-1] / config.membrane.nominal_denominator[-1]
        omega = 2.0 * math.pi * config.compensators.kalman_bandwidth_hz
        intensity = omega**6 / stiffness**2
        # the filter Riccati equation is the control one of the dual system (A^T, C^T)
        P = scipy.linalg.solve_continuous_are(
            A.T, C.reshape(-1, 1), intensity * np.outer(G, G), np.array([[1.0]])
        )
        gain = P @ C
        return cls(A, B, G, C, intensity, gain, P)

    @property
    def head_index(self) -> int:
        """Where d sits in the state."""
        return self.A.shape[0] - 3

    def estimator_system(self) -> ct.StateSpace:
        """The estimator as a system from ``[x, F]`` to ``d_hat``.

        Returns
        -------
        control.StateSpace
            Inputs ``[x, F]``, output ``d_hat``.
        """
        A = self.A - np.outer(self.gain, self.C)
        B = np.column_stack([self.B, self.gain])
        C = np.zeros((1, A.shape[0]))
        C[0, self.head_index] = 1.0
        return ct.ss(A, B, C, np.zeros((1, 2)))

    def estimator(self, config: Config) -> LinearEstimator:
        """The estimator as ``d_hat = E_x x - E_F F``.

        Parameters
        ----------
        config
            The configuration (the control period and the discretisation).

        Returns
        -------
        LinearEstimator
            The estimator.
        """
        system = self.estimator_system()
        position = ct.ss2tf(system[0, 0])
        force = ct.ss2tf(-system[0, 1])
        return LinearEstimator(
            _coefficients(position),
            _coefficients(force),
            config.simulation.control_period_s,
            config.dob.discretization,
        )


def _coefficients(tf: ct.TransferFunction) -> Rational:
    num = np.atleast_1d(np.squeeze(tf.num[0][0])).astype(float)
    den = np.atleast_1d(np.squeeze(tf.den[0][0])).astype(float)
    # drop leading numerator terms that are zero to round-off (a strictly proper filter)
    scale = np.max(np.abs(num)) if num.size else 1.0
    while num.size > 1 and abs(num[0]) <= 1e-12 * scale:
        num = num[1:]
    return tuple(num.tolist()), tuple(den.tolist())


def motion_inverse(motion_loop: ct.TransferFunction, rolloff_hz: float) -> Rational:
    """``H(s) = G_m(s)^-1 / (T_h s + 1)``: the inverse of the linear motion loop within the
    roll-off ``1/(2 pi T_h)`` (``[compensators] lead_rolloff_hz``), scaled to ``H(0) = 1``.

    G_m is minimum phase (its zeros are those of the motion PID), so its inverse is stable; G_m
    has relative degree 1, so H is biproper.

    Parameters
    ----------
    motion_loop
        G_m(s).
    rolloff_hz
        The roll-off, Hz.

    Returns
    -------
    Rational
        H(s) as (numerator, denominator).
    """
    num = np.atleast_1d(np.squeeze(motion_loop.num[0][0])).astype(float)
    den = np.atleast_1d(np.squeeze(motion_loop.den[0][0])).astype(float)
    if np.any(np.roots(num).real >= 0.0):
        raise ValueError("the motion loop has a zero in the right half-plane: no stable inverse")
    rolloff = 1.0 / (2.0 * math.pi * rolloff_hz)
    numerator = den * (num[-1] / den[-1])
    denominator = np.polymul(num, [rolloff, 1.0])
    return tuple(numerator.tolist()), tuple(denominator.tolist())
