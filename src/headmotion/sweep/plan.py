"""The plan a sweep spec defines: scenario index → parameters, seed, config.

Parameters are named ``mode`` (a label of :class:`~headmotion.control.cascade.Mode`),
``head_motion`` (a head-motion spec string, as ``--head-motion`` takes it, whose
``{head.NAME}`` placeholders are filled from ``head.NAME`` parameters), ``head.phase_rad``
(shifts every tone of a sine head motion), or ``SECTION.KEY`` of the config, applied to each
scenario with :func:`~headmotion.config.load_config` overrides, so the config's own models
validate every value.

Scenario ``i`` is replicate ``i % samples`` of grid point ``i // samples`` (grid points in
C order over the grid parameters as declared). Its noise seed and random draws come from
``numpy`` streams keyed by ``(sweep.seed, key, parameter name)``, where ``key`` is the
replicate (``paired``, the default: common random numbers, so grid points compare like for
like) or the scenario index. Nothing depends on how scenarios are chunked or where they run.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ValidationError

from headmotion.config import PRESET_NAMES, Config, load_config, read_toml
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.sweep import metrics as catalogue
from headmotion.sweep.metrics import BOOL, FLOAT, INT, NUMERIC, STRING
from headmotion.sweep.schema import (
    DISTRIBUTION_ADAPTER,
    DISTRIBUTIONS,
    HEAD_MOTION,
    HEAD_NAME,
    HEAD_PREFIX,
    JSON,
    MODE,
    PHASE,
    PLACEHOLDER,
    RANGE_KEYS,
    RESERVED,
    SECTIONS,
    SEED_HIGH,
    SEED_STREAM,
    SPEC_FORMAT,
    Choice,
    GridRange,
    Integers,
    SpecFile,
    mode_labels,
    validation_line,
)


@dataclass(frozen=True)
class Parameter:
    """One varied or fixed parameter.

    ``values`` holds the fixed value or the grid's values; ``distribution`` the random one.
    """

    name: str
    source: Literal["fixed", "grid", "random"]
    dtype: str
    values: tuple[Any, ...] = ()
    distribution: Any = None

    @property
    def role(self) -> str:
        """``mode``, ``head_motion``, ``head`` (a ``head.NAME``) or ``config``."""
        if self.name in (MODE, HEAD_MOTION):
            return self.name
        return "head" if self.name.startswith(HEAD_PREFIX) else "config"

    @property
    def swept(self) -> bool:
        """Whether it varies between scenarios (a row column)."""
        return self.source != "fixed"

    def described(self) -> dict[str, Any]:
        """JSON form for the spec hash and ``spec.json``."""
        out: dict[str, Any] = {"name": self.name, "source": self.source, "dtype": self.dtype}
        if self.distribution is not None:
            out["distribution"] = self.distribution.model_dump()
        else:
            out["values"] = list(self.values)
        return out


@dataclass(frozen=True)
class Condition:
    """A success condition on one metric: ``minimum <= value <= maximum`` or ``value == equals``."""

    metric: str
    minimum: float | None = None
    maximum: float | None = None
    equals: bool | None = None

    def holds(self, value: Any) -> bool:
        """Whether ``value`` meets the condition (NaN never does)."""
        if self.equals is not None:
            return bool(value) == self.equals
        number = float(value)
        if math.isnan(number):
            return False
        if self.minimum is not None and not number >= self.minimum:
            return False
        return not (self.maximum is not None and not number <= self.maximum)

    def described(self) -> dict[str, Any]:
        """JSON form."""
        return {
            key: value
            for key, value in (
                ("metric", self.metric),
                ("min", self.minimum),
                ("max", self.maximum),
                ("equals", self.equals),
            )
            if value is not None
        }


@dataclass(frozen=True)
class Scenario:
    """One scenario of a sweep: where it sits, its seed, and its parameter values."""

    index: int
    grid_point: int
    replicate: int
    seed: int
    values: dict[str, Any]  # every swept parameter, by name
    mode: Mode
    head_motion: str | None  # resolved spec string, None for the kind's default
    phase_rad: float | None
    overrides: dict[str, Any] = field(default_factory=dict)  # nested config overrides


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    merged = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _nested(name: str, value: Any) -> dict[str, Any]:
    section, key = name.split(".", 1)
    return {section: {key: value}}


def _stream(seed: int, key: int, name: str) -> np.random.Generator:
    # one independent stream per (scenario key, parameter): adding a parameter to a spec
    # leaves every other parameter's draws, and the noise seeds, as they were
    return np.random.default_rng([seed, key, zlib.crc32(name.encode())])


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _infer_dtype(values: list[Any]) -> str | None:
    if all(isinstance(v, bool) for v in values):
        return BOOL
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return INT
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return FLOAT
    if all(isinstance(v, str) for v in values):
        return STRING
    if all(isinstance(v, list) for v in values):
        return JSON
    return None


class SweepPlan:
    """A validated spec: the parameters, the scenario count, and each scenario on demand.

    Build it with :func:`~headmotion.sweep.check.load_spec` or :meth:`from_dict`. It is small
    and picklable: the Dask executor ships it to the workers, which rebuild their chunk's
    scenarios from it.
    """

    def __init__(
        self,
        spec: SpecFile,
        origin: str,
        base_config: dict[str, Any],
        preset: str,
        parameters: list[Parameter],
        conditions: list[Condition],
        files: dict[str, str],
    ) -> None:
        self.spec = spec
        self.origin = origin
        self.base_config = base_config
        self.preset = preset
        self.parameters = parameters
        self.conditions = conditions
        self.files = files
        self.grid = [p for p in parameters if p.source == "grid"]
        self.grid_shape = tuple(len(p.values) for p in self.grid)
        self.n_grid_points = math.prod(self.grid_shape)
        self.n_scenarios = self.n_grid_points * spec.sweep.samples
        self.swept = [p for p in parameters if p.swept]
        self.by_name = {p.name: p for p in parameters}
        metrics = list(spec.sweep.metrics or catalogue.default_metrics(self.kind))
        for condition in conditions:
            if condition.metric not in metrics and condition.metric != "success":
                metrics.append(condition.metric)
        self.metrics = metrics
        self.metric_types = {
            name: catalogue.available(self.kind)[name] for name in metrics if name != "success"
        }

    # ----------------------------------------------------------------- construction

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], origin: str = "sweep spec", base_dir: Path | None = None
    ) -> SweepPlan:
        """Validate a parsed spec; every problem is a one-line :class:`UserError`.

        Raises
        ------
        UserError
            ``sweep spec ORIGIN: ...`` naming the table, the parameter, the value and what is
            allowed.
        """

        def fail(message: str) -> UserError:
            return UserError(f"{origin}: {message}")

        unknown = [name for name in data if name not in SECTIONS]
        if unknown:
            raise fail(f"unknown table [{unknown[0]}] (allowed: {', '.join(SECTIONS)})")
        try:
            spec = SpecFile.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]["loc"]
            where = f"[{first[0]}]" if first else "spec"
            raise fail(validation_line(exc, where, drop=1 if first else 0)) from None
        kind = spec.sweep.kind

        file_data: dict[str, Any] = {}
        if spec.sweep.config is not None:
            path = Path(spec.sweep.config)
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            file_data = read_toml(path)
        preset = spec.sweep.preset or str(file_data.pop("preset", "paper"))
        file_data.pop("preset", None)
        if preset not in PRESET_NAMES:
            raise fail(
                f"sweep.preset = {preset!r}: unknown preset (allowed: {', '.join(PRESET_NAMES)})"
            )

        parameters: list[Parameter] = []
        seen: dict[str, str] = {}
        for source in ("fixed", "grid", "random"):
            table: dict[str, Any] = getattr(spec, source)
            for name, raw in _flatten(table, source).items():
                where = f"[{source}] {name}"
                if name in seen:
                    raise fail(f"{where}: already given in [{seen[name]}]")
                seen[name] = source
                _check_name(name, fail, where)
                parameters.append(_parameter(name, source, raw, fail, where))

        available = catalogue.available(kind)
        for name in spec.sweep.metrics or []:
            if name not in available:
                raise fail(
                    f"sweep.metrics: unknown metric {name!r} for a {kind} sweep "
                    f"(allowed: {', '.join(available)})"
                )
        conditions = [
            _condition(metric, raw, available, kind, fail) for metric, raw in spec.success.items()
        ]
        if not spec.success and kind == catalogue.SIMULATION:
            conditions = [Condition("contact_lost_s", maximum=0.0)]

        files = {}
        for p in parameters:
            if p.name == HEAD_MOTION:
                candidates = p.values if p.distribution is None else p.distribution.values
                for text in candidates:
                    if "{" not in text and Path(text).is_file():
                        files[text] = hashlib.sha256(Path(text).read_bytes()).hexdigest()

        plan = cls(spec, origin, file_data, preset, parameters, conditions, files)
        plan._check_head_placeholders(fail)
        plan._check_report(fail)
        return plan

    def _check_head_placeholders(self, fail: Any) -> None:
        head = self.by_name.get(HEAD_MOTION)
        templates: list[str] = []
        if head is not None:
            templates = list(head.values if head.distribution is None else head.distribution.values)
            for text in templates:
                if not isinstance(text, str):
                    raise fail(f"[{head.source}] head_motion: {text!r} is not a head-motion spec")
        used = set()
        for text in templates:
            for name in PLACEHOLDER.findall(text):
                if name not in self.by_name or not name.startswith(HEAD_PREFIX):
                    raise fail(
                        f"head_motion {text!r}: placeholder {{{name}}} names no head.NAME "
                        "parameter of the spec"
                    )
                used.add(name)
        for p in self.parameters:
            if p.role == "head" and p.name != PHASE and p.name not in used:
                raise fail(
                    f"[{p.source}] {p.name}: no head_motion uses it (write "
                    f"{{{p.name}}} into head_motion, e.g. 'sine:{{{p.name}}}:1')"
                )

    def _check_report(self, fail: Any) -> None:
        report = self.spec.report
        swept = [p.name for p in self.swept]
        numeric = [m for m, t in self.metric_types.items() if t in NUMERIC]
        for i, heatmap in enumerate(report.heatmaps):
            where = f"report.heatmaps[{i}]"
            for axis in ("x", "y", "facet"):
                name = getattr(heatmap, axis)
                if name is not None and name not in swept:
                    raise fail(
                        f"{where}.{axis} = {name!r}: not a swept parameter "
                        f"(swept: {', '.join(swept) or 'none'})"
                    )
            if heatmap.x == heatmap.y:
                raise fail(f"{where}: x and y are both {heatmap.x!r}")
            allowed = ["success", *self.metric_types]
            if heatmap.metric not in allowed:
                raise fail(
                    f"{where}.metric = {heatmap.metric!r}: not a collected metric "
                    f"(collected: {', '.join(allowed)})"
                )
        if report.worst_by is not None and report.worst_by not in numeric:
            raise fail(
                f"report.worst_by = {report.worst_by!r}: not a collected numeric metric "
                f"(collected: {', '.join(numeric)})"
            )

    # ----------------------------------------------------------------- the plan

    @property
    def kind(self) -> str:
        """``simulation`` or ``procedure``."""
        return self.spec.sweep.kind

    @property
    def samples(self) -> int:
        """Scenarios per grid point."""
        return self.spec.sweep.samples

    def described(self) -> dict[str, Any]:
        """Everything that determines the results, as JSON (``spec.json``; hashed)."""
        settings = self.spec.sweep
        return {
            "format": SPEC_FORMAT,
            "kind": self.kind,
            "samples": settings.samples,
            "seed": settings.seed,
            "paired": settings.paired,
            "preset": self.preset,
            "config": self.base_config,
            "metrics": self.metrics,
            "parameters": [p.described() for p in self.parameters],
            "success": [c.described() for c in self.conditions],
            "files": self.files,
            "scenarios": self.n_scenarios,
        }

    @property
    def spec_hash(self) -> str:
        """SHA-256 of :meth:`described`: two specs with the same hash give the same rows."""
        text = json.dumps(self.described(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def key(self, index: int) -> int:
        """The stream key of scenario ``index``: its replicate when paired, else itself."""
        return index % self.samples if self.spec.sweep.paired else index

    def draw(self, parameter: Parameter, key: int) -> Any:
        """The value of a random parameter for stream ``key``."""
        return parameter.distribution.draw(_stream(self.spec.sweep.seed, key, parameter.name))

    def seed_for(self, key: int) -> int:
        """The noise seed for stream ``key``."""
        rng = _stream(self.spec.sweep.seed, key, SEED_STREAM)
        return int(rng.integers(1, SEED_HIGH))

    def scenario(self, index: int, replace: dict[str, Any] | None = None) -> Scenario:
        """Scenario ``index`` (``0 <= index < n_scenarios``).

        ``replace`` substitutes parameter values (used to check a value before any work).
        """
        if not 0 <= index < self.n_scenarios:
            raise IndexError(index)
        grid_point, replicate = divmod(index, self.samples)
        position = np.unravel_index(grid_point, self.grid_shape) if self.grid else ()
        key = self.key(index)
        grid_values = {p.name: p.values[int(i)] for p, i in zip(self.grid, position, strict=True)}
        values: dict[str, Any] = {}
        for p in self.parameters:
            if p.source == "fixed":
                values[p.name] = p.values[0]
            elif p.source == "grid":
                values[p.name] = grid_values[p.name]
            else:
                values[p.name] = self.draw(p, key)
        values.update(replace or {})
        overrides: dict[str, Any] = {}
        for p in self.parameters:
            if p.role == "config":
                overrides = _merge(overrides, _nested(p.name, values[p.name]))
        template = values.get(HEAD_MOTION)
        head_motion = None
        if template is not None:
            head_motion = PLACEHOLDER.sub(lambda m: _format_value(values[m.group(1)]), template)
        phase = values.get(PHASE)
        return Scenario(
            index=index,
            grid_point=grid_point,
            replicate=replicate,
            seed=self.seed_for(key),
            values={p.name: values[p.name] for p in self.swept},
            mode=Mode.parse(str(values.get(MODE, "force+dob"))),
            head_motion=head_motion,
            phase_rad=None if phase is None else float(phase),
            overrides=overrides,
        )

    def config(self, scenario: Scenario) -> Config:
        """The scenario's validated config: preset, ``sweep.config``, then its parameters."""
        return load_config(self.preset, overrides=_merge(self.base_config, scenario.overrides))

    def head_motion_spec(self, scenario: Scenario, config: Config) -> str:
        """The head-motion spec string: the scenario's, or the kind's default from the config."""
        if scenario.head_motion is not None:
            return scenario.head_motion
        if self.kind == catalogue.PROCEDURE:
            return config.procedure.head_motion
        experiment = config.experiment
        return f"sine:{experiment.fig5_frequency_hz!r}:{experiment.fig5_amplitude_mm!r}"

    def row_columns(self) -> list[tuple[str, str]]:
        """Column names and types of a results row."""
        columns = [
            ("scenario", INT),
            ("grid_point", INT),
            ("replicate", INT),
            ("seed", INT),
        ]
        columns += [(p.name, p.dtype) for p in self.swept]
        if any(p.role in ("head", HEAD_MOTION) for p in self.swept) and HEAD_MOTION not in [
            p.name for p in self.swept
        ]:
            columns.append((HEAD_MOTION, STRING))
        columns += list(self.metric_types.items())
        columns.append(("success", BOOL))
        return columns

    def candidates(self, parameter: Parameter) -> list[Any]:
        """The values to check before running: every fixed or grid value, the extremes of the
        draws (or every choice)."""
        if parameter.distribution is None:
            return list(parameter.values)
        if isinstance(parameter.distribution, Choice):
            return list(parameter.distribution.values)
        keys = range(self.samples if self.spec.sweep.paired else self.n_scenarios)
        draws = [self.draw(parameter, key) for key in keys]
        return sorted({min(draws), max(draws)})


def _flatten(table: dict[str, Any], source: str) -> dict[str, Any]:
    """``{"membrane": {"stiffness_ratio": v}}`` (unquoted dotted TOML keys) → dotted names."""

    def leaf(value: Any) -> bool:
        if not isinstance(value, dict) or not value:
            return True
        if source == "grid":
            return bool(RANGE_KEYS & set(value))
        if source == "random":
            return "distribution" in value or bool({"low", "high", "mean", "std"} & set(value))
        return False

    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if leaf(value):
            out[prefix] = value
        else:
            for key, inner in value.items():
                walk(f"{prefix}.{key}", inner)

    for key, value in table.items():
        walk(key, value)
    return out


def _check_name(name: str, fail: Any, where: str) -> None:
    if name in RESERVED:
        raise fail(f"{where}: cannot be swept: {RESERVED[name]}")
    if name in (MODE, HEAD_MOTION):
        return
    if name.startswith(HEAD_PREFIX):
        if not HEAD_NAME.fullmatch(name):
            raise fail(f"{where}: a head parameter is head.NAME with NAME a plain identifier")
        return
    sections = [
        s
        for s, f in Config.model_fields.items()
        if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel)
    ]
    parts = name.split(".")
    section_field = Config.model_fields.get(parts[0])
    model = section_field.annotation if section_field is not None else None
    if len(parts) != 2 or not (isinstance(model, type) and issubclass(model, BaseModel)):
        raise fail(
            f"{where}: unknown parameter (allowed: mode, head_motion, head.NAME, or "
            f"SECTION.KEY of the config with SECTION one of {', '.join(sections)})"
        )
    if parts[1] not in model.model_fields:
        raise fail(
            f"{where}: unknown parameter: config section {parts[0]} has no key {parts[1]!r} "
            f"(allowed: {', '.join(sorted(model.model_fields))})"
        )


def _parameter(
    name: str, source: Literal["fixed", "grid", "random"], raw: Any, fail: Any, where: str
) -> Parameter:
    values: list[Any]
    distribution: Any = None
    if source == "random":
        if not isinstance(raw, dict):
            raise fail(
                f"{where}: a random parameter is a table "
                f"{{distribution = ..., ...}} (distributions: {', '.join(DISTRIBUTIONS)})"
            )
        try:
            distribution = DISTRIBUTION_ADAPTER.validate_python(raw)
        except ValidationError as exc:
            raise fail(validation_line(exc, where)) from None
        if isinstance(distribution, Choice):
            values = list(distribution.values)
        elif isinstance(distribution, Integers):
            values = [distribution.low, distribution.high]
        else:
            values = [0.0]
    elif source == "grid":
        if isinstance(raw, dict):
            try:
                values = GridRange.model_validate(raw).values()
            except ValidationError as exc:
                raise fail(validation_line(exc, where)) from None
        elif isinstance(raw, list):
            values = list(raw)
            if not values:
                raise fail(f"{where}: empty range: the list has no values")
        else:
            raise fail(
                f"{where}: a grid parameter is a list of values or a range "
                "{start, stop, num[, scale]} or {start, stop, step}"
            )
    else:
        values = [raw]
    dtype = _infer_dtype(values)
    if dtype is None:
        raise fail(f"{where}: values of mixed types {values!r}")
    if dtype == FLOAT:
        values = [float(v) for v in values]
    if name == MODE:
        if dtype != STRING:
            raise fail(f"{where}: modes are labels (allowed: {', '.join(mode_labels())})")
        for label in values:
            try:
                Mode.parse(str(label))
            except ValueError:
                raise fail(
                    f"{where}: unknown mode {label!r} (allowed: {', '.join(mode_labels())})"
                ) from None
    if name == HEAD_MOTION and dtype != STRING:
        raise fail(f"{where}: head motions are spec strings such as 'sine:0.1:1'")
    if name.startswith(HEAD_PREFIX) and dtype not in NUMERIC and source != "fixed":
        raise fail(f"{where}: head parameters are numbers, got {values!r}")
    if source == "random":
        return Parameter(name, source, dtype, distribution=distribution)
    if source == "grid" and len(set(map(json.dumps, values))) != len(values):
        raise fail(f"{where}: repeated values in {values!r}")
    return Parameter(name, source, dtype, values=tuple(values))


def _condition(metric: str, raw: Any, available: dict[str, str], kind: str, fail: Any) -> Condition:
    where = f"[success] {metric}"
    if metric == "success":
        raise fail(f"{where}: success is the outcome, not a condition")
    if metric not in available:
        raise fail(f"{where}: unknown metric for a {kind} sweep (allowed: {', '.join(available)})")
    dtype = available[metric]
    if isinstance(raw, bool):
        if dtype != BOOL:
            raise fail(f"{where}: a {dtype} metric takes {{min = ..., max = ...}}")
        return Condition(metric, equals=raw)
    if isinstance(raw, dict) and raw and set(raw) <= {"min", "max"}:
        if dtype not in NUMERIC:
            raise fail(f"{where}: a {dtype} metric takes true or false")
        bounds = {}
        for key, value in raw.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise fail(f"{where}: {key} = {value!r} is not a number")
            bounds[key] = float(value)
        low, high = bounds.get("min"), bounds.get("max")
        if low is not None and high is not None and not low <= high:
            raise fail(f"{where}: empty range: min = {low} is above max = {high}")
        return Condition(metric, minimum=low, maximum=high)
    raise fail(f"{where}: expected {{min = ..., max = ...}} or true/false, got {raw!r}")
