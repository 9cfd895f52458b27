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

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import scipy.signal
from numpy.typing import NDArray
from scipy.optimize import least_squares

from headmotion.errors import UserError
from headmotion.lti import MAX_ORDER

Array = NDArray[np.float64]
Complex = NDArray[np.complex128]
ModelName = Literal["membrane", "stage"]

MODELS: tuple[str, ...] = ("membrane", "stage")
LOG_FORMATS = (".csv", ".parquet")

MAX_STATES = MAX_ORDER - 1
"""Most states an identified model may have.

The DOB realises ``Q P_fn^-1``, one state more than P_fn, in the packed layout of
:mod:`headmotion.lti` (``MAX_ORDER`` states), and the config accepts P_fn up to this order.
"""

MEMBRANE_COLUMNS: tuple[str, ...] = ("t_s", "x_mm", "d_mm", "force_measured_n")
STAGE_COLUMNS: tuple[str, ...] = ("t_s", "u_v", "x_mm")
CONTACT_COLUMN = "contact"

TIME_STEP_TOLERANCE = 0.01
"""Largest relative deviation of a time step from the median step."""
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


# --------------------------------------------------------------------------------------------
# reading logs


@dataclass(frozen=True)
class LogData:
    """Columns read from a log, and where each row came from.

    Parameters
    ----------
    source
        The file name, for messages.
    columns
        The requested columns as float arrays.
    locations
        The file line (CSV) or the 1-based row (Parquet) of every sample.
    location_word
        ``"line"`` or ``"row"``.
    """

    source: str
    columns: dict[str, Array]
    locations: NDArray[np.int64]
    location_word: str = "line"

    def where(self, index: int) -> str:
        """``"line 12"`` for sample ``index``."""
        return f"{self.location_word} {int(self.locations[index])}"

    def select(self, keep: NDArray[np.bool_]) -> LogData:
        """The samples where ``keep`` is true."""
        return LogData(
            self.source,
            {name: values[keep] for name, values in self.columns.items()},
            self.locations[keep],
            self.location_word,
        )

    def __len__(self) -> int:
        return int(self.locations.size)


def _missing(source: str, header: Sequence[str], required: Sequence[str], model: str) -> None:
    missing = [name for name in required if name not in header]
    if missing:
        raise UserError(
            f"data {source}: missing column {', '.join(repr(m) for m in missing)}; the {model} "
            f"fit needs the columns {', '.join(required)} (found: {', '.join(header) or 'none'})"
        )


def read_log(
    path: str | Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    model: str = "model",
) -> LogData:
    """Read the named columns of a CSV or Parquet log, and nothing else.

    Parameters
    ----------
    path
        A ``.csv`` file with a header line, or a ``.parquet`` file.
    required
        Columns that must be present.
    optional
        Columns read when present.
    model
        Named in the message for a missing column.

    Raises
    ------
    UserError
        For an unknown extension, an unreadable file, a missing column or a cell that is not a
        number, naming the file, the line and the value.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in LOG_FORMATS:
        raise UserError(
            f"data {path}: unknown extension '{path.suffix}' (allowed: {', '.join(LOG_FORMATS)})"
        )
    if suffix == ".parquet":
        return _read_parquet(path, required, optional, model)
    return _read_csv(path, required, optional, model)


def _read_csv(path: Path, required: Sequence[str], optional: Sequence[str], model: str) -> LogData:
    try:
        handle = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise UserError(f"data {path}: cannot read it ({exc.strerror})") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader, [])]
        except (csv.Error, UnicodeDecodeError) as exc:
            raise UserError(f"data {path} line 1: not a CSV header ({exc})") from None
        if not header:
            raise UserError(f"data {path}: empty; expected a header with {', '.join(required)}")
        _missing(str(path), header, required, model)
        names = list(required) + [name for name in optional if name in header]
        indices = [header.index(name) for name in names]
        rows: list[list[float]] = []
        lines: list[int] = []
        try:
            for row in reader:
                if not row or all(not cell.strip() for cell in row):
                    continue
                line = reader.line_num
                if len(row) != len(header):
                    raise UserError(
                        f"data {path} line {line}: expected {len(header)} columns, got {len(row)}"
                    )
                values = []
                for name, index in zip(names, indices, strict=True):
                    cell = row[index].strip()
                    try:
                        values.append(float(cell))
                    except ValueError:
                        raise UserError(
                            f"data {path} line {line}: {name} = {cell!r} is not a number"
                        ) from None
                rows.append(values)
                lines.append(line)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise UserError(f"data {path} line {reader.line_num}: not valid CSV ({exc})") from None
    table = np.array(rows, dtype=float).reshape(len(rows), len(names))
    return LogData(
        str(path),
        {name: table[:, i].copy() for i, name in enumerate(names)},
        np.array(lines, dtype=np.int64),
        "line",
    )


def _read_parquet(
    path: Path, required: Sequence[str], optional: Sequence[str], model: str
) -> LogData:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as exc:
        raise UserError(f"data {path}: cannot read it as Parquet ({exc})") from None
    header = list(schema.names)
    _missing(str(path), header, required, model)
    names = list(required) + [name for name in optional if name in header]
    try:
        table = pq.read_table(path, columns=names)
    except (OSError, pa.ArrowException) as exc:
        raise UserError(f"data {path}: cannot read it as Parquet ({exc})") from None
    columns: dict[str, Array] = {}
    for name in names:
        column = table.column(name)
        if not (pa.types.is_floating(column.type) or pa.types.is_integer(column.type)):
            raise UserError(f"data {path}: column {name} has type {column.type}, expected numbers")
        values = column.to_numpy(zero_copy_only=False)
        columns[name] = np.asarray(values, dtype=float)
    return LogData(str(path), columns, np.arange(1, table.num_rows + 1, dtype=np.int64), "row")


def check_finite(data: LogData) -> None:
    """Refuse a NaN or infinite value, naming its column and line."""
    for name, values in data.columns.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(bad[0])
            raise UserError(
                f"data {data.source} {data.where(i)}: {name} = {values[i]} is not finite "
                f"({bad.size} non-finite values in {name}); every value must be a finite number"
            )


def sample_period(data: LogData, time_column: str = "t_s") -> float:
    """The uniform sample period of a log, in s.

    Raises
    ------
    UserError
        When time does not strictly increase, or a step differs from the median step by more
        than :data:`TIME_STEP_TOLERANCE`.
    """
    t = data.columns[time_column]
    if t.size < 2:
        raise UserError(f"data {data.source}: {t.size} sample(s); a fit needs many more")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise UserError(
            f"data {data.source} {data.where(i)}: {time_column} = {t[i]:.9g} does not increase "
            f"(previous {t[i - 1]:.9g}); time must be strictly increasing and uniform"
        )
    step = float(np.median(steps))
    deviation = np.abs(steps - step)
    bad = np.flatnonzero(deviation > TIME_STEP_TOLERANCE * step)
    if bad.size:
        i = int(bad[0]) + 1
        raise UserError(
            f"data {data.source} {data.where(i)}: time step {steps[i - 1]:.6g} s (from "
            f"{time_column} = {t[i - 1]:.9g} to {t[i]:.9g}) differs from the median step "
            f"{step:.6g} s by more than {100 * TIME_STEP_TOLERANCE:g} %; time must be uniform "
            "(resample the record first)"
        )
    return step


def window(data: LogData, start_s: float | None, end_s: float | None) -> LogData:
    """The samples with ``start_s <= t_s <= end_s``."""
    t = data.columns["t_s"]
    keep = np.ones(t.size, dtype=bool)
    if start_s is not None:
        keep &= t >= start_s - 1e-9
    if end_s is not None:
        keep &= t <= end_s + 1e-9
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise UserError(f"--end {end_s:g} must be after --start {start_s:g}")
    if not np.any(keep):
        low = "-" if start_s is None else f"{start_s:g}"
        high = "-" if end_s is None else f"{end_s:g}"
        raise UserError(
            f"data {data.source}: no samples between {low} and {high} s (the record spans "
            f"{t[0]:g}-{t[-1]:g} s)"
        )
    return data.select(keep)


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
# model structures


@dataclass(frozen=True)
class Structure:
    """A model structure: the free coefficients and how they form num(s) and den(s).

    Parameters
    ----------
    model
        ``"membrane"`` or ``"stage"``.
    numerator_order, denominator_order
        Orders of the fitted numerator and denominator. For the stage the denominator is
        ``s D(s)`` and ``denominator_order`` counts the poles besides the integrator.
    drift
        Degree of a polynomial output drift estimated with the initial state (0: none; 2 for
        ``--detrend``: a slowly drifting sensor, or a stage creeping under asymmetric friction).
    """

    model: ModelName
    numerator_order: int
    denominator_order: int
    drift: int = 0

    @property
    def integrator(self) -> bool:
        """Whether the model has a fixed pole at s = 0 (the stage)."""
        return self.model == "stage"

    @property
    def hold(self) -> Literal["foh", "zoh"]:
        """How the input moves between samples: linearly (membrane) or held (stage)."""
        return "zoh" if self.integrator else "foh"

    @property
    def states(self) -> int:
        """Number of states of the model."""
        return self.denominator_order + (1 if self.integrator else 0)

    @property
    def n_free(self) -> int:
        """Number of fitted coefficients."""
        return self.numerator_order + 1 + self.denominator_order

    @property
    def offset(self) -> bool:
        """Whether a constant output offset is estimated (not for an integrating model)."""
        return not self.integrator

    @property
    def n_nuisance(self) -> int:
        """Initial-state, offset and drift terms eliminated by linear least squares."""
        return self.states + (1 if self.offset else 0) + self.drift

    @property
    def label(self) -> str:
        """``1/2`` for a membrane, ``1`` for a stage (poles besides the integrator)."""
        if self.integrator:
            return str(self.denominator_order)
        return f"{self.numerator_order}/{self.denominator_order}"

    def parameter_names(self) -> list[str]:
        """Names of the free coefficients, in the order of the parameter vector."""
        m, n = self.numerator_order, self.denominator_order
        if self.integrator and m == 0 and n == 1:
            return ["gain_mm_per_v_s2", "pole_rad_s"]
        names = [f"b{i}" for i in range(m, -1, -1)]
        return names + [f"a{i}" for i in range(n - 1, -1, -1)]

    def coefficients(self, theta: Array) -> tuple[Array, Array]:
        """num(s) and den(s), highest power first, from the parameter vector."""
        m = self.numerator_order
        num = np.asarray(theta[: m + 1], dtype=float)
        den = np.concatenate([[1.0], theta[m + 1 :]])
        if self.integrator:
            den = np.concatenate([den, [0.0]])
        return num, den

    def theta(self, num: Array, den: Array) -> Array:
        """The parameter vector of a monic ``den`` (without the integrator for the stage)."""
        den = np.asarray(den, dtype=float)
        return np.concatenate([np.asarray(num, dtype=float) / den[0], den[1:] / den[0]])

    def check(self, text: str | None = None) -> None:
        """Refuse orders outside the supported range (``text``: the ``--order`` as typed)."""
        m, n = self.numerator_order, self.denominator_order
        source = f"--order {self.label if text is None else text}"
        if self.integrator:
            if n < 1:
                raise UserError(f"{source}: the stage needs at least 1 pole besides the integrator")
            if self.states > MAX_STATES:
                raise UserError(
                    f"{source}: {n} poles plus the integrator make {self.states} states, "
                    f"above the limit of {MAX_STATES} (allowed: 1 to {MAX_STATES - 1})"
                )
            return
        if n < 1 or m < 0 or m >= n:
            raise UserError(
                f"{source}: the membrane model must be strictly proper with "
                "0 <= numerator order < denominator order"
            )
        if n > MAX_STATES:
            raise UserError(
                f"{source}: denominator order {n} exceeds the limit of {MAX_STATES} "
                f"states (the DOB realises Q P_fn^-1 with one state more, and packed models "
                f"hold at most headmotion.lti.MAX_ORDER = {MAX_ORDER})"
            )


def parse_order(model: str, text: str | None) -> Structure:
    """Parse ``--order`` for a model.

    For the membrane ``N`` means numerator N-1 over denominator N, and ``M/N`` gives both
    (M must be N-1: the config's P_fn has relative degree 1 because the DOB inverts it). For
    the stage ``P`` is the number of poles besides the integrator.

    Raises
    ------
    UserError
        For a malformed or unsupported order.
    """
    if model not in MODELS:
        raise UserError(f"--model {model!r}: unknown model (allowed: {', '.join(MODELS)})")
    name: ModelName = "membrane" if model == "membrane" else "stage"
    if text is None:
        structure = Structure(name, 1, 2) if name == "membrane" else Structure(name, 0, 1)
        structure.check()
        return structure
    parts = text.split("/")
    try:
        numbers = [int(part.strip()) for part in parts]
    except ValueError:
        expected = "N or M/N" if name == "membrane" else "P (poles besides the integrator)"
        raise UserError(f"--order {text!r}: not an order (expected {expected})") from None
    if name == "stage":
        if len(numbers) != 1:
            raise UserError(
                f"--order {text!r}: the stage order is one number P, the poles besides the "
                "integrator (P_m = b/(s D(s)) with D of order P)"
            )
        structure = Structure(name, 0, numbers[0])
        structure.check(text)
        return structure
    if len(numbers) == 1:
        numbers = [numbers[0] - 1, numbers[0]]
    if len(numbers) != 2:
        raise UserError(f"--order {text!r}: expected N or M/N")
    structure = Structure(name, numbers[0], numbers[1])
    structure.check(text)
    if numbers[0] != numbers[1] - 1:
        raise UserError(
            f"--order {text}: the config's P_fn must have relative degree 1 (numerator order "
            f"= denominator order - 1, since the DOB inverts it); use --order "
            f"{numbers[1] - 1}/{numbers[1]}"
        )
    return structure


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
