"""The sweep spec file (TOML): its tables and their validation.

A spec has six tables; only ``[sweep]`` settings have defaults worth knowing::

    [sweep]
    kind = "simulation"      # or "procedure": each scenario is a whole procedure
    samples = 4              # scenarios per grid point, each with its own seed and draws
    seed = 1
    preset = "paper"         # base config; `config = "file.toml"` adds a partial config
    metrics = ["rms_force_error_n", "stable"]   # default: the kind's own metrics
    paired = true            # replicate r of every grid point shares its seed and draws

    [fixed]                  # one value for every scenario
    mode = "force+dob"
    head_motion = "sine:0.2:{head.amplitude_mm}"

    [grid]                   # the cartesian product of these
    "dob.natural_frequency_hz" = {start = 1, stop = 16, num = 9, scale = "log"}
    "membrane.stiffness_ratio" = [0.5, 1.0, 2.0]

    [random]                 # drawn per scenario
    "head.amplitude_mm" = {distribution = "uniform", low = 0.5, high = 1.5}

    [success]                # conditions on metrics; a simulation's default: contact kept
    rms_force_error_n = {max = 0.005}
    stable = true

    [report]                 # figures and worst cases; not part of the results' identity
    heatmaps = [{x = "dob.natural_frequency_hz", y = "membrane.stiffness_ratio",
                 metric = "rms_force_error_n"}]

This module holds the tables' schema; :mod:`headmotion.sweep.plan` interprets them.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from headmotion.control.cascade import MODE_LABELS, Mode

SPEC_FORMAT = 1
"""Bumped when the meaning of a spec changes, so old chunk files are not reused."""
JSON = "json"
"""Column type of a list-valued parameter: stored as its JSON text."""

MODE = "mode"
HEAD_MOTION = "head_motion"
HEAD_PREFIX = "head."
PHASE = "head.phase_rad"
SEED_STREAM = "seed"
SEED_HIGH = 2**31 - 1
SECTIONS = ("sweep", "fixed", "grid", "random", "success", "report")
RANGE_KEYS = frozenset({"start", "stop", "num", "step", "scale"})
RESERVED = {
    "simulation.seed": "each scenario's noise seed is drawn from sweep.seed",
    "preset": "set sweep.preset",
}
PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
HEAD_NAME = re.compile(r"head\.[A-Za-z_][A-Za-z0-9_]*")
CONFIG_ERROR = re.compile(r"config: ([A-Za-z_]\w*\.[A-Za-z_]\w*) = ")


def mode_labels() -> list[str]:
    return [MODE_LABELS[mode] for mode in Mode]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _finite(*values: float) -> None:
    for value in values:
        if not math.isfinite(value):
            raise ValueError(f"{value} is not finite")


class GridRange(_Strict):
    """``{start, stop, num, scale}`` (``linear`` or ``log``) or ``{start, stop, step}``."""

    start: float
    stop: float
    num: int | None = None
    step: float | None = None
    scale: Literal["linear", "log"] = "linear"

    @model_validator(mode="after")
    def _check(self) -> GridRange:
        _finite(self.start, self.stop)
        if (self.num is None) == (self.step is None):
            raise ValueError("give exactly one of num and step")
        if self.num is not None and self.num < 1:
            raise ValueError(f"empty range: num = {self.num} (at least 1)")
        if self.step is not None:
            _finite(self.step)
            if self.scale != "linear":
                raise ValueError("step goes with a linear scale; use num for scale = 'log'")
            if self.step <= 0.0 or self.stop < self.start:
                raise ValueError(
                    f"empty range: start = {self.start}, stop = {self.stop}, step = {self.step} "
                    "(need step > 0 and stop >= start)"
                )
        if self.scale == "log" and not (self.start > 0.0 and self.stop > 0.0):
            raise ValueError(f"a log range needs start and stop > 0, got {self.start}, {self.stop}")
        return self

    def values(self) -> list[float]:
        """The grid values, in order."""
        if self.step is not None:
            count = math.floor((self.stop - self.start) / self.step * (1.0 + 1e-12)) + 1
            return [self.start + i * self.step for i in range(count)]
        assert self.num is not None
        if self.scale == "log":
            return [float(v) for v in np.geomspace(self.start, self.stop, self.num)]
        return [float(v) for v in np.linspace(self.start, self.stop, self.num)]


class Uniform(_Strict):
    """Uniform on ``[low, high)``."""

    distribution: Literal["uniform"]
    low: float
    high: float

    @model_validator(mode="after")
    def _check(self) -> Uniform:
        _finite(self.low, self.high)
        if not self.low < self.high:
            raise ValueError(f"empty range: low = {self.low} must be below high = {self.high}")
        return self

    def draw(self, rng: np.random.Generator) -> float:
        """One draw."""
        return float(rng.uniform(self.low, self.high))


class LogUniform(_Strict):
    """Uniform in log on ``[low, high)``, ``0 < low < high``."""

    distribution: Literal["loguniform"]
    low: float = Field(gt=0.0)
    high: float

    @model_validator(mode="after")
    def _check(self) -> LogUniform:
        _finite(self.low, self.high)
        if not self.low < self.high:
            raise ValueError(f"empty range: low = {self.low} must be below high = {self.high}")
        return self

    def draw(self, rng: np.random.Generator) -> float:
        """One draw."""
        return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))


class Normal(_Strict):
    """Normal with ``mean`` and standard deviation ``std > 0``."""

    distribution: Literal["normal"]
    mean: float
    std: float = Field(gt=0.0)

    @model_validator(mode="after")
    def _check(self) -> Normal:
        _finite(self.mean, self.std)
        return self

    def draw(self, rng: np.random.Generator) -> float:
        """One draw."""
        return float(rng.normal(self.mean, self.std))


class LogNormal(_Strict):
    """Log-normal with ``median > 0`` and log standard deviation ``sigma > 0``."""

    distribution: Literal["lognormal"]
    median: float = Field(gt=0.0)
    sigma: float = Field(gt=0.0)

    @model_validator(mode="after")
    def _check(self) -> LogNormal:
        _finite(self.median, self.sigma)
        return self

    def draw(self, rng: np.random.Generator) -> float:
        """One draw."""
        return float(self.median * math.exp(rng.normal(0.0, self.sigma)))


class Integers(_Strict):
    """Whole numbers uniform on ``low..high``, both included."""

    distribution: Literal["integers"]
    low: int
    high: int

    @model_validator(mode="after")
    def _check(self) -> Integers:
        if not self.low <= self.high:
            raise ValueError(f"empty range: low = {self.low} is above high = {self.high}")
        return self

    def draw(self, rng: np.random.Generator) -> int:
        """One draw."""
        return int(rng.integers(self.low, self.high + 1))


class Choice(_Strict):
    """One of ``values``, each equally likely."""

    distribution: Literal["choice"]
    values: list[Any] = Field(min_length=1)

    def draw(self, rng: np.random.Generator) -> Any:
        """One draw."""
        return self.values[int(rng.integers(len(self.values)))]


Distribution = Annotated[
    Uniform | LogUniform | Normal | LogNormal | Integers | Choice,
    Field(discriminator="distribution"),
]
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "lognormal", "integers", "choice")
DISTRIBUTION_ADAPTER: TypeAdapter[Any] = TypeAdapter(Distribution)


class SweepSettings(_Strict):
    """``[sweep]``: the kind of scenario, how many, the seed, the base config, the metrics."""

    kind: Literal["simulation", "procedure"] = "simulation"
    samples: int = Field(default=1, ge=1)
    seed: int = Field(default=1, ge=0)
    preset: str | None = None
    config: str | None = None
    metrics: list[str] | None = None
    paired: bool = True
    chunk_size: int = Field(default=64, ge=1)


class Heatmap(_Strict):
    """A heatmap of ``metric`` (or ``success``: the success rate) over two swept parameters.

    Cells aggregate every scenario at that (x, y) with ``statistic``; a random parameter is
    binned. ``facet`` draws one panel per value of a third parameter (``mode`` by default,
    when it varies and is not an axis).
    """

    x: str
    y: str
    metric: str = "success"
    statistic: Literal["median", "mean", "min", "max"] = "median"
    facet: str | None = None


class ReportSettings(_Strict):
    """``[report]``: figures and worst cases. Changing it never changes the results."""

    heatmaps: list[Heatmap] = []
    worst: int = Field(default=10, ge=0)
    worst_by: str | None = None
    quantiles: list[float] = [0.05, 0.25, 0.5, 0.75, 0.95]

    @model_validator(mode="after")
    def _check(self) -> ReportSettings:
        for q in self.quantiles:
            if not 0.0 <= q <= 1.0:
                raise ValueError(f"quantiles must lie in [0, 1], got {q}")
        return self


class SpecFile(_Strict):
    """The spec file's tables, before the parameters are interpreted."""

    sweep: SweepSettings = SweepSettings()
    fixed: dict[str, Any] = {}
    grid: dict[str, Any] = {}
    random: dict[str, Any] = {}
    success: dict[str, Any] = {}
    report: ReportSettings = ReportSettings()


def validation_line(error: ValidationError, where: str, drop: int = 0) -> str:
    # an unknown key is the likelier cause of a missing one (a misspelt name)
    errors = sorted(error.errors(), key=lambda e: e["type"] != "extra_forbidden")
    first = errors[0]
    # drop the table name (in `where`) or the distribution tag pydantic puts in front
    parts = list(first["loc"])[drop:]
    if parts and parts[0] in DISTRIBUTIONS:
        parts = parts[1:]
    loc = ".".join(str(p) for p in parts)
    kind = first["type"]
    if kind == "extra_forbidden":
        return f"{where}: unknown key '{loc}'"
    if kind == "union_tag_not_found":
        return f"{where}: needs distribution = one of {', '.join(DISTRIBUTIONS)}"
    if kind == "union_tag_invalid":
        tag = first.get("ctx", {}).get("tag", first.get("input"))
        return f"{where}: unknown distribution {tag!r} (allowed: {', '.join(DISTRIBUTIONS)})"
    message = str(first["msg"]).removeprefix("Value error, ")
    if kind == "missing":
        return f"{where}: missing '{loc}'"
    if loc:
        return f"{where}: {loc} = {first.get('input')!r}: {message}"
    return f"{where}: {message}"
