"""The output-error fit: sampled models, the frequency-domain start, the search, and a record
read from a log and checked for the model."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal
from numpy.typing import NDArray
from scipy.optimize import least_squares

from headmotion.analysis.identify.result import (
    FitQuality,
    FrequencyResponse,
    Identification,
    nrms_fit,
)
from headmotion.analysis.identify.structure import (
    CONTACT_COLUMN,
    MEMBRANE_COLUMNS,
    STAGE_COLUMNS,
    Array,
    Complex,
    Structure,
    parse_order,
)
from headmotion.errors import UserError
from headmotion.io import (
    TIME_STEP_TOLERANCE,
    LogData,
    check_finite,
    read_log,
    sample_period,
    window,
)

SAMPLES_PER_PARAMETER = 50
"""Samples needed per estimated parameter (coefficients and nuisance terms)."""
SEGMENTS = 4
"""Welch segments of the frequency-response estimate (50 % overlap: seven averages)."""
MIN_SEGMENT_SAMPLES = 64
"""Shortest Welch segment."""
EXCITED_LEVEL = 0.01
"""An input bin counts as excited within 20 dB of the input spectrum's peak."""
TONE_BINS = 3
"""Bins a single tone occupies in the Hann-windowed periodogram (beyond its first)."""
MIN_COHERENCE = 0.5
"""Bins of the frequency response used for the starting point and the error measure."""
MAX_RELATIVE_STDERR = 0.5
"""A coefficient known to worse than 50 % means the data cannot support the order."""
SK_ITERATIONS = 30
DIVERGED = 1e150
"""The residual returned for a trial model whose simulation overflows."""
DETREND_DEGREE = 2
"""Degree of the output drift estimated by ``--detrend``."""
HOMOTOPY_STARTS = 3
"""Corner frequencies tried when a higher order starts from the next lower one."""
SCREEN_EVALUATIONS = 10
"""Evaluations per parameter for screening a starting point."""
MAX_EVALUATIONS = 2000
"""Evaluation budget of the final output-error search."""
CANCELLATION = 0.25
"""A pole and a zero closer than this fraction of the pole's magnitude draw a warning."""


def _stretches(flags: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Half-open index ranges where ``flags`` is true."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def check_contact(data: LogData) -> None:
    """Refuse a membrane record in which contact is lost.

    Uses the ``contact`` column when the log has one, and ``force_measured_n > 0`` otherwise.
    """
    if CONTACT_COLUMN in data.columns:
        in_contact = data.columns[CONTACT_COLUMN] > 0.5
        criterion = "contact = 0"
    else:
        in_contact = data.columns["force_measured_n"] > 0.0
        criterion = "force_measured_n <= 0"
    if np.all(in_contact):
        return
    t = data.columns["t_s"]
    lost = np.flatnonzero(~in_contact)
    stretches = _stretches(in_contact)
    if stretches:
        a, b = max(stretches, key=lambda ab: ab[1] - ab[0])
        longest = (
            f"the longest stretch in contact is {t[a]:g}-{t[b - 1]:g} s ({b - a} samples): "
            "pass --start/--end to fit it alone,"
        )
    else:
        longest = "no sample is in contact:"
    raise UserError(
        f"data {data.source}: contact is lost in {lost.size} of {t.size} samples ({criterion}, "
        f"first at {data.where(int(lost[0]))}, t_s = {t[lost[0]]:g}); the membrane model holds "
        f"only in contact; {longest} or repeat the experiment with a smaller excitation "
        "amplitude or a larger preload (force_controller.desired_force_n)"
    )


# --------------------------------------------------------------------------------------------
# sampled models


def sampled(num: Array, den: Array, ts: float, hold: str) -> tuple[Array, Array]:
    """The discrete transfer function (b, a) of num/den sampled with a ZOH or a FOH."""
    bd, ad, _ = scipy.signal.cont2discrete((num, den), ts, method=hold)
    return np.atleast_1d(np.squeeze(np.asarray(bd, dtype=float))), np.asarray(ad, dtype=float)


def _free_responses(b: Array, a: Array, n: int) -> Array:
    """A basis of the model's free (initial-state) responses, one column per state."""
    order = max(a.size, b.size) - 1
    zeros = np.zeros(n)
    columns = []
    for i in range(order):
        zi = np.zeros(order)
        zi[i] = 1.0
        columns.append(scipy.signal.lfilter(b, a, zeros, zi=zi)[0])
    return np.column_stack(columns) if columns else np.zeros((n, 0))


def simulate_output(
    structure: Structure, num: Array, den: Array, ts: float, u: Array, y: Array
) -> Array:
    """The model's output for input ``u``, with the initial state and offset fitted to ``y``."""
    b, a = sampled(num, den, ts, structure.hold)
    forced = scipy.signal.lfilter(b, a, u)
    basis = _free_responses(b, a, u.size)
    if not (np.all(np.isfinite(forced)) and np.all(np.isfinite(basis))):
        return np.full(u.size, np.nan)
    if structure.offset:
        basis = np.column_stack([basis, np.ones(u.size)])
    if structure.drift:
        t = np.linspace(-1.0, 1.0, u.size)
        basis = np.column_stack([basis] + [t**k for k in range(1, structure.drift + 1)])
    coefficients, *_ = np.linalg.lstsq(basis, y - forced, rcond=None)
    return np.asarray(forced + basis @ coefficients, dtype=float)


def _residual(structure: Structure, ts: float, u: Array, y: Array) -> Callable[[Array], Array]:
    def residual(theta: Array) -> Array:
        num, den = structure.coefficients(theta)
        try:
            with np.errstate(all="ignore"):
                r = y - simulate_output(structure, num, den, ts, u, y)
        except (np.linalg.LinAlgError, ValueError):  # an unstable trial model overflowed
            return np.full(y.size, DIVERGED)
        if not np.all(np.isfinite(r)):
            return np.full(y.size, DIVERGED)
        return r

    return residual


def _central_jacobian(function: Callable[[Array], Array], theta: Array) -> Array:
    columns = []
    for i in range(theta.size):
        step = 1e-6 * max(abs(theta[i]), 1e-3)
        up, down = theta.copy(), theta.copy()
        up[i] += step
        down[i] -= step
        columns.append((function(up) - function(down)) / (2.0 * step))
    return np.column_stack(columns)


# --------------------------------------------------------------------------------------------
# frequency domain


def _h1(structure: Structure, ts: float, u: Array, y: Array) -> tuple[Array, Complex, Array, Array]:
    """Frequencies, H1 estimate, coherence and input spectrum (bins above 0 Hz)."""
    fs = 1.0 / ts
    nperseg = max(MIN_SEGMENT_SAMPLES, u.size // SEGMENTS)
    output = y
    if structure.integrator:
        output = np.diff(y, prepend=y[0])  # the increments: no drift for the integrator
    kwargs: dict[str, Any] = {"fs": fs, "nperseg": nperseg, "detrend": "constant"}
    f, puu = scipy.signal.welch(u, **kwargs)
    _, puy = scipy.signal.csd(u, output, **kwargs)
    _, coherence = scipy.signal.coherence(u, output, **kwargs)
    keep = f > 0.0
    f, puu, puy, coherence = f[keep], puu[keep], puy[keep], coherence[keep]
    with np.errstate(all="ignore"):
        h = puy / puu
        if structure.integrator:
            h = h / (1.0 - np.exp(-2j * np.pi * f * ts))
    return f, np.asarray(h), np.asarray(coherence), np.asarray(puu)


def excited_frequencies(u: Array) -> int:
    """About how many distinct frequencies the input ``u`` excites.

    Counts the bins of the Hann-windowed periodogram of the whole record (resolution 1/T)
    within 20 dB of its peak; a pure tone covers up to ``1 + TONE_BINS`` of them.
    """
    if u.size < 2:
        return 0
    _, spectrum = scipy.signal.periodogram(u, window="hann", detrend="constant")
    spectrum = spectrum[1:]
    if spectrum.size == 0 or not np.max(spectrum) > 0.0:
        return 0
    bins = int(np.sum(spectrum >= EXCITED_LEVEL * np.max(spectrum)))
    return max(1, math.ceil((bins - 1) / TONE_BINS)) if bins else 0


def sk_fit(
    s: NDArray[Any], response: NDArray[Any], weight: Array, m: int, n: int
) -> tuple[Array, Array]:
    """Sanathanan-Koerner fit of ``N(s)/D(s)`` (D monic of order n) to a frequency response.

    Each iteration solves the linear problem ``min sum w |N(s) - H D(s)|^2 / |D_prev(s)|^2``;
    the frequency axis is normalised by the geometric mean of ``|s|`` for conditioning.
    """
    scale = float(np.exp(np.mean(np.log(np.abs(s)))))
    z = s / scale
    num_powers = np.column_stack([z**i for i in range(m + 1)])
    den_powers = np.column_stack([z**i for i in range(n)])
    previous = np.ones(s.size, dtype=complex)
    solution = np.zeros(m + 1 + n)
    for _ in range(SK_ITERATIONS):
        w = np.sqrt(weight) / np.abs(previous)
        matrix = np.column_stack([num_powers, -response[:, None] * den_powers]) * w[:, None]
        rhs = response * z**n * w
        stacked = np.vstack([matrix.real, matrix.imag])
        target = np.concatenate([rhs.real, rhs.imag])
        solution, *_ = np.linalg.lstsq(stacked, target, rcond=None)
        den_low = solution[m + 1 :]
        previous = z**n + den_powers @ den_low
    num_low = solution[: m + 1]  # coefficients of z^0 .. z^m
    den_low = solution[m + 1 :]
    num = np.array([num_low[i] * scale ** (n - i) for i in range(m, -1, -1)])
    den = np.array([1.0] + [den_low[i] * scale ** (n - i) for i in range(n - 1, -1, -1)])
    return num, den


def _reflect(coefficients: Array) -> Array:
    """The polynomial with its right-half-plane roots mirrored into the left half plane."""
    if coefficients.size < 2:
        return coefficients
    roots = np.roots(coefficients)
    roots = np.where(roots.real > 0.0, -roots.conj(), roots)
    roots = np.where(np.abs(roots.real) < 1e-9, roots - 1e-6, roots)
    return np.asarray(coefficients[0] * np.real(np.poly(roots)), dtype=float)


# --------------------------------------------------------------------------------------------
# fitting


@dataclass
class _Starts:
    """Starting points for the output-error search, and the search itself.

    The default orders start from a Sanathanan-Koerner fit of the H1 estimate. A higher order
    also starts from the next lower order's output-error fit with one more pole (and, for the
    membrane, zero) placed at a few frequencies across the band, because the frequency-domain
    fit of an over-rich model on a short record often lands in the wrong basin. Each start
    gets a short Levenberg-Marquardt run; the best is then polished.
    """

    ts: float
    u: Array
    y: Array
    s: NDArray[Any]
    h: NDArray[Any]
    g2: Array

    def sk_start(self, structure: Structure) -> Array:
        if structure.integrator:
            # remove the integrator and, to first order, the half-sample delay of the ZOH
            target = self.h * self.s * np.exp(self.s * self.ts / 2.0)
        else:
            target = self.h
        # inverse relative variance of the H1 estimate: g2 / ((1 - g2) |H|^2)
        weight = self.g2 / np.maximum(1.0 - self.g2, 1e-3) / np.abs(target) ** 2
        num, den = sk_fit(
            self.s, target, weight, structure.numerator_order, structure.denominator_order
        )
        if not structure.integrator:
            num = _reflect(num)
        return structure.theta(num, _reflect(den))

    def lower(self, structure: Structure) -> Structure | None:
        m, n = structure.numerator_order, structure.denominator_order
        if structure.integrator:
            return replace(structure, denominator_order=n - 1) if n > 1 else None
        if n > 2 and m >= 1:
            return replace(structure, numerator_order=m - 1, denominator_order=n - 1)
        return None

    def candidates(self, structure: Structure) -> list[Array]:
        starts = [self.sk_start(structure)]
        lower = self.lower(structure)
        if lower is None:
            return starts
        base = self.estimate(lower)
        if base is None:
            return starts
        num, den = lower.coefficients(base)
        if structure.integrator:
            den = den[:-1]
        band = np.abs(self.s)
        for corner in np.geomspace(float(band.min()), float(band.max()), HOMOTOPY_STARTS):
            if structure.integrator:
                starts.append(structure.theta(num * corner, np.polymul(den, [1.0, corner])))
            else:
                starts.append(
                    structure.theta(
                        np.polymul(num, [1.0, corner]), np.polymul(den, [1.0, 1.1 * corner])
                    )
                )
        return starts

    def estimate(self, structure: Structure) -> Array | None:
        residual = _residual(structure, self.ts, self.u, self.y)
        candidates = self.candidates(structure)
        screen = SCREEN_EVALUATIONS * (structure.n_free + 1) if len(candidates) > 1 else None
        best: Any = None
        for start in candidates:
            if not np.all(np.isfinite(start)) or residual(start)[0] == DIVERGED:
                continue
            solution = _search(residual, start, screen)
            if best is None or solution.cost < best.cost:
                best = solution
        if best is None:
            return None
        if screen is not None:
            best = _search(residual, best.x, None)
        return np.asarray(best.x, dtype=float)


def _search(residual: Callable[[Array], Array], start: Array, evaluations: int | None) -> Any:
    return least_squares(
        residual,
        start,
        method="lm",
        x_scale="jac",
        ftol=1e-10,
        xtol=1e-10,
        gtol=1e-10,
        max_nfev=evaluations if evaluations is not None else MAX_EVALUATIONS,
    )


def _check_length(structure: Structure, n: int, ts: float, source: str) -> None:
    parameters = structure.n_free + structure.n_nuisance
    terms = "initial-state/offset" + ("/drift" if structure.drift else "")
    needed = max(SEGMENTS * MIN_SEGMENT_SAMPLES, SAMPLES_PER_PARAMETER * parameters)
    if n < needed:
        raise UserError(
            f"data {source}: {n} usable samples ({n * ts:g} s); a {structure.model} fit of order "
            f"{structure.label} needs at least {needed} samples ({needed * ts:g} s at "
            f"{1.0 / ts:g} Hz): {SAMPLES_PER_PARAMETER} per estimated parameter "
            f"({structure.n_free} coefficients + {structure.n_nuisance} {terms} terms) and "
            f"{SEGMENTS} frequency-response segments of {MIN_SEGMENT_SAMPLES} samples"
        )


def fit(
    structure: Structure,
    ts: float,
    u: Array,
    y: Array,
    source: str = "data",
    start_s: float = 0.0,
) -> Identification:
    """Fit a model structure to a uniformly sampled input/output record.

    Parameters
    ----------
    structure
        The model (see :class:`Structure`).
    ts
        Sample period in s.
    u, y
        Input and output samples (mm and N for the membrane, V and mm for the stage).
    source
        The record's name, for messages.
    start_s
        Time of the first sample (for the figure and summary).

    Raises
    ------
    UserError
        When the record is too short, the input excites too few frequencies, the output is not
        coherent with the input, the fit does not converge, the data cannot support the order,
        or the fitted model is unusable (unstable, non-minimum phase, wrong sign).
    """
    structure.check()
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    n = u.size
    _check_length(structure, n, ts, source)
    if not np.ptp(u) > 0.0:
        raise UserError(
            f"data {source}: the input is constant; identification needs an excitation "
            "(see headmotion excite)"
        )

    f, measured, coherence, puu = _h1(structure, ts, u, y)
    distinct = excited_frequencies(u)
    needed = math.ceil(structure.n_free / 2)
    if distinct < needed:
        raise UserError(
            f"data {source}: the input excites about {distinct} distinct frequenc"
            f"{'y' if distinct == 1 else 'ies'}; a {structure.model} of order {structure.label} "
            f"has {structure.n_free} coefficients and needs at least {needed} (each gives a gain "
            "and a phase): use a broadband excitation (headmotion excite) or a lower --order"
        )
    excited = puu >= 1e-6 * np.max(puu)
    nyquist_ok = f <= 0.4 / ts
    used = excited & nyquist_ok & (coherence >= MIN_COHERENCE) & np.isfinite(measured)
    if np.count_nonzero(used) < structure.n_free:
        raise UserError(
            f"data {source}: the output is coherent with the input (coherence >= "
            f"{MIN_COHERENCE}) at only {np.count_nonzero(used)} of {f.size} frequencies; the "
            "excitation is too small for the sensor noise, or the columns do not belong together"
        )

    s = 2j * np.pi * f[used]
    h = measured[used]
    g2 = coherence[used]
    starts = _Starts(ts, u, y, s, h, g2)
    theta = starts.estimate(structure)
    if theta is None:
        raise UserError(
            f"data {source}: the output-error fit found no usable model from the frequency "
            "response; check the excitation and the columns"
        )
    residual = _residual(structure, ts, u, y)
    r = residual(theta)
    if not np.all(np.isfinite(theta)) or r[0] == DIVERGED:
        raise UserError(f"data {source}: the output-error fit diverged; check the data")
    num, den = structure.coefficients(theta)
    _check_model(structure, num, den, source)
    _check_bandwidth(structure, num, den, ts, source)

    dof = n - structure.n_free - structure.n_nuisance
    s2 = float(np.sum(r**2) / max(dof, 1))
    jacobian = _central_jacobian(residual, theta)
    information = jacobian.T @ jacobian
    try:
        covariance = s2 * np.linalg.inv(information)
    except np.linalg.LinAlgError:
        covariance = np.full((theta.size, theta.size), np.inf)
    stderr = np.sqrt(np.abs(np.diag(covariance)))
    names = structure.parameter_names()
    relative = stderr / np.maximum(np.abs(theta), 1e-300)
    worst = int(np.argmax(relative)) if relative.size else 0
    if not np.all(np.isfinite(stderr)) or relative[worst] > MAX_RELATIVE_STDERR:
        raise UserError(
            f"data {source}: the data cannot support a {structure.model} of order "
            f"{structure.label}: {names[worst]} = {theta[worst]:.4g} ± {stderr[worst]:.2g} "
            f"(relative standard error above {100 * MAX_RELATIVE_STDERR:g} %); lower --order "
            "or use a longer, broader excitation"
        )

    model_output = y - r
    correlation, lag, limit = residual_correlation(r)
    b, a = sampled(num, den, ts, structure.hold)
    _, model_response = scipy.signal.freqz(b, a, worN=f, fs=1.0 / ts)
    # relative error per bin, weighted by the inverse relative variance of H1, g2 / (1 - g2)
    relative_error = np.abs(measured[used] / model_response[used] - 1.0) ** 2
    bin_weight = g2 / np.maximum(1.0 - g2, 1e-3)
    frf_error = 100.0 * math.sqrt(float(np.sum(bin_weight * relative_error) / np.sum(bin_weight)))
    m = structure.numerator_order
    num_se = stderr[: m + 1]
    den_se = np.concatenate([[0.0], stderr[m + 1 :]])
    if structure.integrator:
        den_se = np.concatenate([den_se, [0.0]])
    return Identification(
        structure=structure,
        numerator=tuple(float(c) for c in num),
        denominator=tuple(float(c) for c in den),
        numerator_stderr=tuple(float(e) for e in num_se),
        denominator_stderr=tuple(float(e) for e in den_se),
        covariance=np.asarray(covariance, dtype=float),
        sample_period_s=ts,
        n_samples=n,
        start_s=start_s,
        end_s=start_s + (n - 1) * ts,
        source=source,
        quality=FitQuality(
            nrms_fit_pct=nrms_fit(y, model_output),
            residual_rms=float(np.sqrt(np.mean(r**2))),
            frf_error_pct=frf_error,
            residual_correlation=correlation,
            residual_correlation_lag_s=round(lag * ts, 9),
            residual_correlation_limit=limit,
        ),
        frequency=FrequencyResponse(f, measured, coherence, np.asarray(model_response), used),
        time_s=np.asarray(start_s + ts * np.arange(n), dtype=float),
        measured_output=y,
        model_output=model_output,
        input_unit="V" if structure.integrator else "mm",
        output_unit="mm" if structure.integrator else "N",
        warnings=tuple(_warnings(structure, num, den, correlation, lag * ts, limit)),
    )


def _warnings(
    structure: Structure,
    num: Array,
    den: Array,
    correlation: float,
    lag_s: float,
    limit: float,
) -> list[str]:
    messages = []
    if correlation > limit:
        messages.append(
            f"the residual is correlated (autocorrelation {correlation:.3g} at lag {lag_s:g} s; "
            f"white noise stays below {limit:.3g}), so the standard errors are optimistic: the "
            "model may be too simple (try a higher --order), the system nonlinear (friction, "
            "contact), the noise correlated, or a periodic excitation may repeat a deterministic "
            "quantisation error"
        )
    poles = np.roots(den[:-1] if structure.integrator else den)
    zeros = np.roots(num) if num.size > 1 else np.zeros(0, dtype=complex)
    for pole in poles:
        if zeros.size == 0:
            break
        zero = zeros[int(np.argmin(np.abs(zeros - pole)))]
        if abs(zero - pole) < CANCELLATION * abs(pole):
            messages.append(
                f"the pole at {_roots_text(np.array([pole]))} rad/s and the zero at "
                f"{_roots_text(np.array([zero]))} rad/s nearly cancel: the data may need a "
                f"lower order than {structure.label}"
            )
            break
    return messages


def _roots_text(roots: NDArray[Any]) -> str:
    return ", ".join(f"{r.real:.4g}{r.imag:+.4g}j" if r.imag else f"{r.real:.4g}" for r in roots)


def _check_model(structure: Structure, num: Array, den: Array, source: str) -> None:
    """Refuse a fitted model the simulator and the DOB cannot use."""
    core = den[:-1] if structure.integrator else den
    poles = np.roots(core) if core.size > 1 else np.zeros(0, dtype=complex)
    if np.any(poles.real >= 0.0):
        what = "poles besides the integrator" if structure.integrator else "poles"
        raise UserError(
            f"data {source}: the fitted {structure.model} is unstable ({what} at "
            f"{_roots_text(poles)} rad/s); the simulator needs a stable model: check the data "
            "(contact, excitation, columns) or change --order"
        )
    if structure.integrator:
        if num[0] <= 0.0:
            raise UserError(
                f"data {source}: the fitted stage gain b = {num[0]:.4g} is not positive; check "
                "the signs of u_v and x_mm"
            )
        return
    zeros = np.roots(num) if num.size > 1 else np.zeros(0, dtype=complex)
    if np.any(zeros.real >= 0.0):
        raise UserError(
            f"data {source}: the fitted membrane is non-minimum phase (zeros at "
            f"{_roots_text(zeros)} rad/s); the DOB inverts P_fn, so it must be minimum phase: "
            "check the data or change --order"
        )
    if num[-1] / den[-1] <= 0.0:
        raise UserError(
            f"data {source}: the fitted membrane has a DC stiffness of "
            f"{num[-1] / den[-1]:.4g} N/mm; it must be positive (check the signs of x_mm, d_mm "
            "and force_measured_n)"
        )


def _check_bandwidth(structure: Structure, num: Array, den: Array, ts: float, source: str) -> None:
    """Refuse poles or zeros beyond the Nyquist frequency: the data cannot place them."""
    nyquist = math.pi / ts
    for kind, coefficients in (("pole", den), ("zero", num)):
        roots = np.roots(coefficients) if coefficients.size > 1 else np.zeros(0, dtype=complex)
        beyond = roots[np.abs(roots) > nyquist]
        if beyond.size:
            raise UserError(
                f"data {source}: the data cannot support a {structure.model} of order "
                f"{structure.label}: a {kind} at {_roots_text(beyond[:1])} rad/s lies beyond the "
                f"Nyquist frequency {nyquist:.4g} rad/s of the data; lower --order"
            )


def residual_correlation(residual: Array) -> tuple[float, int, float]:
    """Largest residual autocorrelation and its lag, and the level white noise stays below.

    Returns ``(max |rho(l)|, l, threshold)`` over the lags ``1 <= l <= N/4``; for white noise
    ``sqrt(N) max |rho|`` stays below ``sqrt(2 ln L) + 2`` with high probability.
    """
    r = residual - np.mean(residual)
    n = r.size
    lags = max(n // 4, 1)
    spectrum = np.fft.rfft(r, 2 * n)
    autocorrelation = np.fft.irfft(np.abs(spectrum) ** 2)[: lags + 1]
    if autocorrelation[0] <= 0.0:
        return 0.0, 1, math.inf
    rho = np.abs(autocorrelation[1:] / autocorrelation[0])
    worst = int(np.argmax(rho))
    threshold = (math.sqrt(2.0 * math.log(max(lags, 2))) + 2.0) / math.sqrt(n)
    return float(rho[worst]), worst + 1, threshold


def validation_fit(result: Identification, ts: float, u: Array, y: Array) -> float:
    """The normalised RMS fit of an identified model on another record (initial state fitted)."""
    if abs(ts - result.sample_period_s) > TIME_STEP_TOLERANCE * result.sample_period_s:
        raise UserError(
            f"validation data: sample period {ts:g} s differs from the estimation data's "
            f"{result.sample_period_s:g} s"
        )
    model = simulate_output(
        result.structure, np.array(result.numerator), np.array(result.denominator), ts, u, y
    )
    return nrms_fit(y, model)


# --------------------------------------------------------------------------------------------
# from files


def load_record(
    path: str | Path,
    structure: Structure,
    start_s: float | None = None,
    end_s: float | None = None,
) -> tuple[float, Array, Array, float, str]:
    """Read and check a log for a model: ``(ts, u, y, start_s, source)``.

    Raises
    ------
    UserError
        For any of the problems listed in :func:`read_log`, :func:`check_finite`,
        :func:`sample_period` and :func:`check_contact`.
    """
    if structure.model == "membrane":
        data = read_log(path, MEMBRANE_COLUMNS, (CONTACT_COLUMN,), "membrane")
    else:
        data = read_log(path, STAGE_COLUMNS, (), "stage")
    if len(data) == 0:
        raise UserError(f"data {data.source}: no samples after the header")
    check_finite(data)
    sample_period(data)
    if start_s is not None or end_s is not None:
        data = window(data, start_s, end_s)
    ts = sample_period(data)
    if structure.model == "membrane":
        check_contact(data)
        u = data.columns["x_mm"] - data.columns["d_mm"]
        y = data.columns["force_measured_n"]
    else:
        u = data.columns["u_v"]
        y = data.columns["x_mm"]
    return ts, u, y, float(data.columns["t_s"][0]), data.source


def identify_file(
    path: str | Path,
    model: str,
    order: str | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    validation: str | Path | None = None,
    detrend: bool = False,
) -> Identification:
    """Identify a model from a log file in the ``simulate --out`` format.

    Parameters
    ----------
    path
        ``.csv`` or ``.parquet`` log.
    model
        ``"membrane"`` or ``"stage"``.
    order
        ``--order`` text (see :func:`parse_order`); ``None`` for the default.
    start_s, end_s
        Optional time window.
    validation
        Optional second log on which the normalised RMS fit is also reported.
    detrend
        Also estimate a quadratic drift of the output (see :class:`Structure`).
    """
    structure = parse_order(model, order)
    if detrend:
        structure = replace(structure, drift=DETREND_DEGREE)
    ts, u, y, start, source = load_record(path, structure, start_s, end_s)
    result = fit(structure, ts, u, y, source, start)
    if validation is None:
        return result
    vts, vu, vy, _, _ = load_record(validation, structure)
    score = validation_fit(result, vts, vu, vy)
    return replace(result, quality=replace(result.quality, validation_fit_pct=score))
