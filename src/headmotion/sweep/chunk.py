"""One chunk of a sweep: its scenarios built from the plan, run in the batched kernels, as rows.

A chunk is scenarios ``[k C, (k + 1) C)`` of the plan for chunk size ``C``. Its rows depend on
the plan alone: each scenario's parameters and seed come from its index, and both kernels
(:func:`~headmotion.sim.kernel.run_batch`, and
:func:`~headmotion.sim.procedure.run_procedures`) give every scenario the same result whatever
else is in its batch and however many threads run it. So a chunk computed in this process, on a
Dask worker, or twice after a worker died, gives the same rows bit for bit.

Building a scenario's arrays costs more than a short run (about 3 ms of Python, mostly the
filter discretisations and the LQR), so scenarios that share a config, a mode and a head
motion (the replicates of a grid point differ only in their noise seed) are built once.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from headmotion.config import Config
from headmotion.layout import stack_batch
from headmotion.plant.head import HeadMotion, parse_head_motion, with_phase
from headmotion.sim import kernel
from headmotion.sim.procedure import ProcedureScenario, run_procedures
from headmotion.sim.scenario import ScenarioArrays, build_scenario, metrics_from_sums, window_steps
from headmotion.sweep import metrics as catalogue
from headmotion.sweep.plan import Scenario, SweepPlan
from headmotion.sweep.schema import JSON

METADATA_KEY = b"headmotion.sweep"
ARROW_TYPES = {
    catalogue.FLOAT: pa.float64(),
    catalogue.INT: pa.int64(),
    catalogue.BOOL: pa.bool_(),
    catalogue.STRING: pa.string(),
    JSON: pa.string(),
}
BUILD_ONLY_SECTIONS = frozenset(
    {
        "stage",
        "membrane",
        "force_sensor",
        "encoder",
        "motion_controller",
        "force_controller",
        "dob",
        "cutter",
        "experiment",
        "design",
        "faults",
        "runtime",
    }
)
"""Config sections a procedure reads only while its arrays are built. Procedures whose configs
differ only here share one :func:`run_procedures` call (one batch); any other difference,
including a section added later, gives them calls of their own."""


@functools.cache
def code_version() -> str:
    """A hash of the installed headmotion source: rows from different code are not mixed."""
    import headmotion
    from headmotion._numba_cache import source_digest

    return source_digest(Path(headmotion.__file__).parent)


def n_chunks(n_scenarios: int, chunk_size: int) -> int:
    """How many chunks ``n_scenarios`` make."""
    return math.ceil(n_scenarios / chunk_size)


def chunk_indices(plan: SweepPlan, chunk: int, chunk_size: int) -> range:
    """The scenario indices of one chunk."""
    start = chunk * chunk_size
    return range(start, min(start + chunk_size, plan.n_scenarios))


def _key(overrides: dict[str, Any]) -> str:
    return json.dumps(overrides, sort_keys=True)


class Builder:
    """Builds a chunk's configs, head motions and kernel arrays, each distinct one once."""

    def __init__(self, plan: SweepPlan) -> None:
        self.plan = plan
        self._configs: dict[str, Config] = {}
        self._arrays: dict[tuple[Any, ...], Any] = {}
        self._analysis: dict[tuple[str, int], tuple[bool, float]] = {}

    def config(self, scenario: Scenario) -> Config:
        """The scenario's config."""
        key = _key(scenario.overrides)
        if key not in self._configs:
            self._configs[key] = self.plan.config(scenario)
        return self._configs[key]

    def head_motion(self, scenario: Scenario) -> tuple[str, HeadMotion]:
        """The scenario's head-motion spec string and motion (phase applied)."""
        spec = self.plan.head_motion_spec(scenario, self.config(scenario))
        motion = parse_head_motion(spec)
        if scenario.phase_rad is not None:
            motion = with_phase(motion, scenario.phase_rad)
        return spec, motion

    def _template(self, scenario: Scenario) -> Any:
        spec, motion = self.head_motion(scenario)
        key = (_key(scenario.overrides), int(scenario.mode), spec, scenario.phase_rad)
        if key not in self._arrays:
            config = self.config(scenario)
            if self.plan.kind == catalogue.SIMULATION:
                self._arrays[key] = build_scenario(config, scenario.mode, motion)
            else:
                self._arrays[key] = ProcedureScenario.build(config, scenario.mode, motion)
        return self._arrays[key]

    def simulation(self, scenario: Scenario) -> ScenarioArrays:
        """Kernel arrays (shared with same-config scenarios; :func:`run_batch` gets copies)."""
        arrays: ScenarioArrays = self._template(scenario)
        return arrays._replace(seed=scenario.seed)

    def procedure(self, scenario: Scenario) -> ProcedureScenario:
        """A fresh :class:`~headmotion.sim.procedure.ProcedureScenario` (the run changes it)."""
        template: ProcedureScenario = self._template(scenario)
        return template.with_seed(scenario.seed)

    def stability(self, scenario: Scenario) -> tuple[bool, float]:
        """The linear loop's stability and rightmost pole, for the config and mode."""
        key = (_key(scenario.overrides), int(scenario.mode))
        if key not in self._analysis:
            from headmotion.analysis.design import is_stable
            from headmotion.analysis.loops import LoopModels

            models = LoopModels.from_config(self.config(scenario))
            self._analysis[key] = is_stable(models, scenario.mode)
        return self._analysis[key]


def build_one(plan: SweepPlan, scenario: Scenario) -> None:
    """Build one scenario's arrays (the pre-flight check of a mode and a head motion).

    Raises
    ------
    UserError
        When the scenario cannot be built (a procedure in mode ``none``, a bad head motion).
    """
    builder = Builder(plan)
    if plan.kind == catalogue.SIMULATION:
        builder.simulation(scenario)
    else:
        builder.procedure(scenario)


def _simulate(plan: SweepPlan, scenarios: list[Scenario], builder: Builder) -> list[dict[str, Any]]:
    # one run_batch per (length, window, period): the kernel takes them as scalars
    groups: dict[tuple[int, int, float], list[int]] = {}
    arrays: list[ScenarioArrays] = []
    for position, scenario in enumerate(scenarios):
        config = builder.config(scenario)
        experiment = config.experiment
        n_steps, first = window_steps(config, experiment.duration_s, experiment.window_start_s)
        key = (n_steps, first, config.simulation.control_period_s)
        groups.setdefault(key, []).append(position)
        arrays.append(builder.simulation(scenario))
    outcomes: list[dict[str, Any]] = [{} for _ in scenarios]
    for (n_steps, first, ts), members in groups.items():
        batch = stack_batch([arrays[i] for i in members])
        sums = np.zeros((len(members), kernel.N_METRICS))
        kernel.run_batch(batch, n_steps, first, sums)
        for row, position in enumerate(members):
            mode = scenarios[position].mode
            metrics = metrics_from_sums(sums[row], mode, ts, (first * ts, n_steps * ts))
            outcomes[position] = {
                name: getattr(metrics, name) for name in catalogue.SIMULATION_METRICS
            }
    return outcomes


def _group_key(config: Config) -> str:
    dump = config.model_dump(mode="json")
    return json.dumps(
        {k: v for k, v in dump.items() if k not in BUILD_ONLY_SECTIONS}, sort_keys=True
    )


def _procedures(
    plan: SweepPlan, scenarios: list[Scenario], builder: Builder
) -> list[dict[str, Any]]:
    groups: dict[str, list[int]] = {}
    for position, scenario in enumerate(scenarios):
        groups.setdefault(_group_key(builder.config(scenario)), []).append(position)
    outcomes: list[dict[str, Any]] = [{} for _ in scenarios]
    for members in groups.values():
        config = builder.config(scenarios[members[0]])
        procedures = [builder.procedure(scenarios[i]) for i in members]
        results = run_procedures(config, procedures, chunk_size=max(len(procedures), 1))
        for position, result in zip(members, results, strict=True):
            outcome = {name: getattr(result, name) for name in catalogue.PROCEDURE_METRICS}
            outcome["success"] = bool(result.success)
            outcomes[position] = outcome
    return outcomes


def _cell(value: Any, dtype: str) -> Any:
    if dtype == JSON:
        return json.dumps(value)
    if dtype == catalogue.FLOAT:
        return float(value)
    if dtype == catalogue.INT:
        return int(value)
    if dtype == catalogue.BOOL:
        return bool(value)
    return value


def chunk_metadata(plan: SweepPlan, chunk: int, chunk_size: int) -> dict[bytes, bytes]:
    """The Parquet metadata of a chunk: which sweep, which chunk, which code."""
    text = json.dumps(
        {
            "spec_hash": plan.spec_hash,
            "chunk": chunk,
            "chunk_size": chunk_size,
            "code": code_version(),
        }
    )
    return {METADATA_KEY: text.encode()}


def schema(plan: SweepPlan) -> pa.Schema:
    """The columns of a results row."""
    return pa.schema([(name, ARROW_TYPES[dtype]) for name, dtype in plan.row_columns()])


def run_chunk(plan: SweepPlan, chunk: int, chunk_size: int, threads: int | None = None) -> pa.Table:
    """Build and run one chunk; one row per scenario, in scenario order.

    Parameters
    ----------
    plan
        The sweep.
    chunk, chunk_size
        Which scenarios: ``[chunk * chunk_size, (chunk + 1) * chunk_size)``.
    threads
        numba threads for the batch (numba keeps the setting per calling thread); ``None``
        keeps the current setting (all cores by default).
    """
    if threads is not None:
        import numba

        numba.set_num_threads(threads)
    with single_threaded_blas():
        return _run_chunk(plan, chunk, chunk_size)


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Limit OpenBLAS (numpy's, scipy's) to one thread while a chunk is built and run.

    A scenario's build solves dozens of 3x3 systems; with OpenBLAS's threads awake, each
    solve waits on thread hand-offs, and the idle threads spin on the cores numba's threads
    need. Measured on 2 cores: 64 ms per build instead of 2.5 ms, and the batch 40% slower.
    Dask's nanny sets ``OPENBLAS_NUM_THREADS=1`` in its workers for the same reason; this
    does it for the in-process executor. Without threadpoolctl the limit is not applied
    (the rows are the same either way, only slower).
    """
    controller = _blas_controller()
    if controller is None:
        yield
        return
    with controller.limit(limits=1, user_api="blas"):
        yield


@functools.cache
def _blas_controller() -> Any:
    # finding the loaded BLAS libraries costs about 2 ms: once per process, not per chunk
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController()


def _run_chunk(plan: SweepPlan, chunk: int, chunk_size: int) -> pa.Table:
    scenarios = [plan.scenario(i) for i in chunk_indices(plan, chunk, chunk_size)]
    builder = Builder(plan)
    if plan.kind == catalogue.SIMULATION:
        outcomes = _simulate(plan, scenarios, builder)
    else:
        outcomes = _procedures(plan, scenarios, builder)
    wants_stability = any(name in plan.metric_types for name in catalogue.ANALYSIS_METRICS)
    columns = plan.row_columns()
    data: dict[str, list[Any]] = {name: [] for name, _ in columns}
    for scenario, outcome in zip(scenarios, outcomes, strict=True):
        if wants_stability:
            outcome["stable"], outcome["rightmost_pole_real"] = builder.stability(scenario)
        success = outcome.get("success", True) and all(
            condition.holds(outcome[condition.metric]) for condition in plan.conditions
        )
        row: dict[str, Any] = {
            "scenario": scenario.index,
            "grid_point": scenario.grid_point,
            "replicate": scenario.replicate,
            "seed": scenario.seed,
            **scenario.values,
            **{name: outcome[name] for name in plan.metric_types},
            "success": success,
        }
        if "head_motion" in data and "head_motion" not in scenario.values:
            row["head_motion"] = builder.head_motion(scenario)[0]
        for name, dtype in columns:
            data[name].append(_cell(row[name], dtype))
    table = pa.table(
        {name: pa.array(data[name], type=ARROW_TYPES[dtype]) for name, dtype in columns}
    )
    return table.replace_schema_metadata(chunk_metadata(plan, chunk, chunk_size))
