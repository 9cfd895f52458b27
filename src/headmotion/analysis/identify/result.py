"""What an identification found: the model, its uncertainty, its fit quality, and the config
fragment that puts it into use."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from headmotion.analysis.identify.structure import Array, Complex, Structure
from headmotion.errors import UserError


@dataclass(frozen=True)
class FrequencyResponse:
    """The measured (H1) and model frequency responses.

    Parameters
    ----------
    frequency_hz
        Frequencies of the Welch bins, excluding 0.
    measured
        ``S_uy / S_uu``.
    coherence
        Magnitude-squared coherence of input and output.
    model
        The sampled model's response at the same frequencies.
    used
        Bins used for the starting point and the error measure (coherent and excited).
    """

    frequency_hz: Array
    measured: Complex
    coherence: Array
    model: Complex
    used: NDArray[np.bool_]


# --------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class FitQuality:
    """How well the model explains the data.

    Parameters
    ----------
    nrms_fit_pct
        ``100 (1 - |y - y_model| / |y - mean(y)|)`` of the simulated output, on the estimation
        record (100 % is a perfect fit; white noise caps it below 100 %).
    residual_rms
        RMS of ``y - y_model`` in the output unit (compare with the sensor noise).
    frf_error_pct
        Coherence-weighted relative error of the H1 estimate against the model frequency
        response, ``sqrt(sum w |H/H_model - 1|^2 / sum w)`` over the used bins with
        ``w = g2 / (1 - g2)`` (the inverse relative variance of H1); it includes the noise of
        the estimate itself, a few % for a one-minute chirp.
    residual_correlation, residual_correlation_lag_s, residual_correlation_limit
        The largest autocorrelation of the residual (lags up to a quarter of the record), its
        lag, and the level white noise stays below. Above it the standard errors, which assume
        white noise, are optimistic: the model is too simple, the noise is correlated, or a
        periodic excitation repeats a deterministic quantisation error.
    validation_fit_pct
        The normalised RMS fit on a separate validation record, when one was given.
    """

    nrms_fit_pct: float
    residual_rms: float
    frf_error_pct: float
    residual_correlation: float = 0.0
    residual_correlation_lag_s: float = 0.0
    residual_correlation_limit: float = math.inf
    validation_fit_pct: float | None = None

    @property
    def residual_white(self) -> bool:
        """Whether the residual looks like white noise."""
        return self.residual_correlation <= self.residual_correlation_limit


@dataclass(frozen=True)
class Identification:
    """An identified continuous transfer function with its uncertainty and fit quality.

    Parameters
    ----------
    structure
        The model structure.
    numerator, denominator
        Coefficients of num(s) and den(s), highest power first (den monic; for the stage it
        ends with the integrator's 0).
    numerator_stderr, denominator_stderr
        Standard errors of the same entries (0 for the fixed leading 1 and integrator).
    covariance
        Covariance of the free parameters, in the order of ``structure.parameter_names()``.
    sample_period_s, n_samples, start_s, end_s, source
        The record the fit used.
    quality
        Fit-quality measures.
    frequency
        Measured and model frequency responses, for the fit-quality figure.
    time_s, measured_output, model_output
        The time response, for the figure.
    input_unit, output_unit
        ``mm``/``N`` (membrane) or ``V``/``mm`` (stage).
    warnings
        One-line cautions: a residual that is not white (optimistic standard errors), a
        pole and a zero that nearly cancel (an order higher than the data need).
    """

    structure: Structure
    numerator: tuple[float, ...]
    denominator: tuple[float, ...]
    numerator_stderr: tuple[float, ...]
    denominator_stderr: tuple[float, ...]
    covariance: Array
    sample_period_s: float
    n_samples: int
    start_s: float
    end_s: float
    source: str
    quality: FitQuality
    frequency: FrequencyResponse
    time_s: Array
    measured_output: Array
    model_output: Array
    input_unit: str
    output_unit: str
    warnings: tuple[str, ...] = ()

    @property
    def model(self) -> str:
        """``"membrane"`` or ``"stage"``."""
        return self.structure.model

    @property
    def parameters(self) -> dict[str, tuple[float, float]]:
        """Every free parameter as ``name: (value, standard error)``."""
        theta = self.structure.theta(
            np.array(self.numerator),
            np.array(self.denominator[:-1] if self.structure.integrator else self.denominator),
        )
        stderr = np.sqrt(np.diag(self.covariance))
        names = self.structure.parameter_names()
        return {name: (float(v), float(e)) for name, v, e in zip(names, theta, stderr, strict=True)}

    @property
    def poles(self) -> Complex:
        """Poles of the model (rad/s)."""
        return np.asarray(np.roots(self.denominator), dtype=complex)

    @property
    def zeros(self) -> Complex:
        """Zeros of the model (rad/s)."""
        if len(self.numerator) < 2:
            return np.zeros(0, dtype=complex)
        return np.asarray(np.roots(self.numerator), dtype=complex)

    @property
    def has_config_fragment(self) -> bool:
        """Whether the config can represent the model (any membrane; a stage of order 1)."""
        return not self.structure.integrator or self.structure.denominator_order == 1

    def transfer_function_text(self) -> str:
        """The model as text, e.g. ``(24.3 s + 35.9) / (s^2 + 7.68 s + 19)``."""
        return f"{_poly_text(self.numerator)} / {_poly_text(self.denominator)}"

    def summary(self) -> dict[str, Any]:
        """The result as JSON-ready data (``headmotion identify --json``)."""
        quality = self.quality
        return {
            "model": self.model,
            "order": self.structure.label,
            "detrend": bool(self.structure.drift),
            "source": self.source,
            "samples": self.n_samples,
            "sample_period_s": self.sample_period_s,
            "window_s": [self.start_s, self.end_s],
            "numerator": list(self.numerator),
            "numerator_stderr": list(self.numerator_stderr),
            "denominator": list(self.denominator),
            "denominator_stderr": list(self.denominator_stderr),
            "parameters": {
                name: {"value": value, "stderr": stderr}
                for name, (value, stderr) in self.parameters.items()
            },
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "zeros": [[float(z.real), float(z.imag)] for z in self.zeros],
            "fit": {
                "nrms_fit_pct": quality.nrms_fit_pct,
                "validation_fit_pct": quality.validation_fit_pct,
                "residual_rms": quality.residual_rms,
                "residual_unit": self.output_unit,
                "frf_error_pct": quality.frf_error_pct,
                "residual_correlation": quality.residual_correlation,
                "residual_correlation_lag_s": quality.residual_correlation_lag_s,
                "residual_correlation_limit": quality.residual_correlation_limit,
                "residual_white": quality.residual_white,
            },
            "warnings": list(self.warnings),
        }


def _poly_text(coefficients: Sequence[float]) -> str:
    n = len(coefficients) - 1
    terms = []
    for i, c in enumerate(coefficients):
        power = n - i
        if c == 0.0:
            continue
        if power == 0:
            body = f"{c:.6g}"
        else:
            s = "s" if power == 1 else f"s^{power}"
            body = s if c == 1.0 else f"{c:.6g} {s}"
        terms.append(body)
    text = " + ".join(terms).replace("+ -", "- ")
    return f"({text})" if len(terms) > 1 else text


def nrms_fit(y: Array, model: Array) -> float:
    """Normalised RMS fit in %: ``100 (1 - |y - model| / |y - mean(y)|)``."""
    spread = float(np.linalg.norm(y - np.mean(y)))
    if spread == 0.0:
        return math.nan
    return 100.0 * (1.0 - float(np.linalg.norm(y - model)) / spread)


# --------------------------------------------------------------------------------------------
# config fragment


def _number(value: float, digits: int = 7) -> str:
    """A float with ``digits`` significant digits, always written as a TOML float."""
    return repr(float(f"{value:.{digits}g}"))


def _numbers(values: Sequence[float], digits: int = 7) -> str:
    return "[" + ", ".join(_number(v, digits) for v in values) + "]"


def config_fragment(result: Identification) -> str:
    """A partial TOML for ``--config`` that puts the identified model into the config.

    The membrane sets ``nominal_numerator``/``nominal_denominator`` and ``stiffness_ratio =
    damping_scale = 1`` (so the twin's true membrane is the fit); the stage sets
    ``gain_mm_per_v_s2``, ``pole_rad_s`` and ``viscous_v_s_per_mm = 0`` (the fitted pole
    already contains any viscous friction). Uncertainty and fit quality are comments.

    Raises
    ------
    UserError
        For a stage of order above 1, which the config's ``b/(s(s+a))`` cannot represent.
    """
    if not result.has_config_fragment:
        raise UserError(
            f"stage of order {result.structure.label}: the config's stage model is b/(s(s+a)) "
            "(order 1), so this fit has no config fragment"
        )
    q = result.quality
    lines = [
        f"# headmotion identify --model {result.model} --order {result.structure.label}",
        f"# data: {result.source}, {result.n_samples} samples at {1 / result.sample_period_s:g}"
        f" Hz, {result.start_s:g}-{result.end_s:g} s",
        f"# model: {result.transfer_function_text()}"
        + (" N/mm" if result.model == "membrane" else " mm/V"),
        "# method: output-error least squares (continuous time, "
        + ("first" if result.structure.hold == "foh" else "zero")
        + "-order hold"
        + (", quadratic output drift removed" if result.structure.drift else "")
        + "), standard errors from s^2 (J^T J)^-1",
        f"# fit: {q.nrms_fit_pct:.2f} % normalised RMS fit on the estimation data"
        + (
            f", {q.validation_fit_pct:.2f} % on the validation data"
            if q.validation_fit_pct is not None
            else ""
        )
        + f"; residual RMS {q.residual_rms:.4g} {result.output_unit}; "
        f"coherence-weighted frequency-response error {q.frf_error_pct:.2f} %",
        f"# residual autocorrelation: max {q.residual_correlation:.3g} at lag "
        f"{q.residual_correlation_lag_s:g} s (white noise: below "
        f"{q.residual_correlation_limit:.3g})"
        + ("" if q.residual_white else "; NOT WHITE: the standard errors are optimistic"),
    ]
    lines += [f"# warning: {message}" for message in result.warnings]
    if result.model == "membrane":
        lines += [
            f"# numerator standard errors:   {_numbers(result.numerator_stderr, 2)}",
            f"# denominator standard errors: {_numbers(result.denominator_stderr, 2)}",
            "",
            "[membrane]",
            f"nominal_numerator = {_numbers(result.numerator)}",
            f"nominal_denominator = {_numbers(result.denominator)}",
            "# the twin's true membrane equals the fit",
            "stiffness_ratio = 1.0",
            "damping_scale = 1.0",
        ]
    else:
        params = result.parameters
        gain, gain_se = params["gain_mm_per_v_s2"]
        pole, pole_se = params["pole_rad_s"]
        lines += [
            f"# gain_mm_per_v_s2 = {gain:.7g} ± {gain_se:.2g} (standard error)",
            f"# pole_rad_s = {pole:.7g} ± {pole_se:.2g} (standard error)",
            "",
            "[stage]",
            f"gain_mm_per_v_s2 = {_number(gain)}",
            f"pole_rad_s = {_number(pole)}",
            "# the fitted pole already includes any viscous friction",
            "viscous_v_s_per_mm = 0.0",
        ]
    return "\n".join(lines) + "\n"


def write_config_fragment(path: str | Path, result: Identification) -> None:
    """Write :func:`config_fragment` atomically, after checking that the config accepts it.

    Raises
    ------
    UserError
        When the fragment does not load with :func:`headmotion.config.load_config` (the
        target is then left untouched).
    """
    from headmotion.config import load_config
    from headmotion.io import atomic_path

    text = config_fragment(result)
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")
        try:
            load_config(path=temporary)
        except UserError as exc:
            message = str(exc).replace(str(temporary), str(path))
            raise UserError(f"identified model rejected by the config: {message}") from None
