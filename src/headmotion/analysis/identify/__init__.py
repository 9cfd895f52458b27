"""System identification of the membrane P_f(s) and the stage P_m(s) from logged data.

Two continuous-time models are fitted to records in the ``headmotion simulate --out`` format:

``membrane``
    ``F = P_f(s) (x - d)`` with ``P_f(s) = (b_m s^m + ... + b_0) / (s^n + a_{n-1} s^{n-1} + ...
    + a_0)`` N/mm (default m = 1, n = 2, like P_fn), from the columns ``t_s, x_mm, d_mm,
    force_measured_n`` (and ``contact`` when present: only samples in contact are usable).
``stage``
    ``x = P_m(s) u`` with ``P_m(s) = b / (s D(s))`` mm/V, ``D`` monic of order p (default p = 1:
    ``b / (s (s + a))``), from the columns ``t_s, u_v, x_mm``.

Method: output error, fitted by nonlinear least squares in the time domain
-------------------------------------------------------------------------------
The continuous model is sampled at the record's step (first-order hold for the membrane, whose
input x - d moves continuously; zero-order hold for the stage, whose command is held by the
DAC), simulated over the whole record with :func:`scipy.signal.lfilter`, and its continuous
coefficients are adjusted by :func:`scipy.optimize.least_squares` to minimise the squared
difference between the *simulated* and the measured output. Unlike an equation-error (ARX or
Levy) fit, whose regressors contain the noisy output and which is therefore biased, the output
error is the maximum-likelihood estimate for white measurement noise on the output (the force
sensor's 1 mN, the encoder's quantisation), so it is consistent. The initial state of the model
and a constant output offset (an unknown contact point or sensor bias; the stage's integrator
already carries a position offset) are nuisance parameters that enter linearly; they are
eliminated at every step by linear least squares (variable projection), so a record need not
start at rest and absolute positions need not be calibrated.

The search (Levenberg-Marquardt) starts from the frequency domain: the H1 estimate
``S_uy / S_uu`` (Welch, Hann windows, 50 % overlap), which is unbiased by output noise, fitted by
Sanathanan-Koerner iterations weighted by the coherence. An order above the default also starts
from the next lower order's fit with one more pole (and zero) at a few frequencies across the
band, and the best start wins. ``--detrend`` adds a quadratic output drift to the nuisance terms
(a drifting force sensor; a stage creeping under asymmetric friction).

Uncertainty: the standard errors are the square roots of the diagonal of ``s^2 (J^T J)^-1``,
with J the Jacobian of the projected residual at the optimum (central differences) and
``s^2 = RSS / (N - parameters)``, the covariance of the least-squares estimate for white noise.

Fit quality: the normalised RMS fit ``100 (1 - |y - y_model| / |y - mean(y)|)`` % of the
simulated output (on the estimation record and, when given, on a validation record), the
residual RMS (compare it with the sensor noise), the largest autocorrelation of the residual
(white noise keeps it small; above its limit the standard errors are optimistic), and the
coherence-weighted relative error between the measured and the model frequency responses.

Examples
--------
>>> from headmotion.analysis.identify import identify_file  # doctest: +SKIP
>>> result = identify_file("log.csv", "membrane")  # doctest: +SKIP
>>> result.numerator, result.numerator_stderr  # doctest: +SKIP
"""

from headmotion.analysis.identify.fit import (
    check_contact,
    fit,
    identify_file,
    load_record,
    sampled,
    simulate_output,
)
from headmotion.analysis.identify.result import (
    FitQuality,
    FrequencyResponse,
    Identification,
    config_fragment,
    write_config_fragment,
)
from headmotion.analysis.identify.structure import (
    MAX_STATES,
    MEMBRANE_COLUMNS,
    MODELS,
    STAGE_COLUMNS,
    Structure,
    parse_order,
)

__all__ = [
    "MAX_STATES",
    "MEMBRANE_COLUMNS",
    "MODELS",
    "STAGE_COLUMNS",
    "FitQuality",
    "FrequencyResponse",
    "Identification",
    "Structure",
    "check_contact",
    "config_fragment",
    "fit",
    "identify_file",
    "load_record",
    "parse_order",
    "sampled",
    "simulate_output",
    "write_config_fragment",
]
