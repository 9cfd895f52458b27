"""A chunk's rows against the scenarios run one by one, and chunking that changes nothing."""

from __future__ import annotations

from pathlib import Path

import numba
import pyarrow as pa
import pytest

from headmotion.analysis.design import is_stable
from headmotion.analysis.loops import LoopModels
from headmotion.plant.head import parse_head_motion, with_phase
from headmotion.sim.procedure import simulate_procedure
from headmotion.sim.scenario import simulate
from headmotion.sweep.chunk import BUILD_ONLY_SECTIONS, _group_key, n_chunks, run_chunk
from headmotion.sweep.plan import SweepPlan
from tests.sweep.specs import PROCEDURE, SIMULATION, plan_of


def all_rows(plan: SweepPlan, chunk_size: int, threads: int | None = None) -> pa.Table:
    tables = [
        run_chunk(plan, chunk, chunk_size, threads).replace_schema_metadata(None)
        for chunk in range(n_chunks(plan.n_scenarios, chunk_size))
    ]
    return pa.concat_tables(tables)


@pytest.fixture(scope="module")
def simulation_plan(tmp_path_factory: pytest.TempPathFactory) -> SweepPlan:
    text = SIMULATION.replace(
        "seed = 5",
        'seed = 5\nmetrics = ["rms_force_error_n", "max_estimation_error_um", '
        '"contact_lost_s", "stable", "rightmost_pole_real"]',
    )
    return plan_of(tmp_path_factory.mktemp("spec"), text)


def test_simulation_rows_equal_single_runs(simulation_plan: SweepPlan) -> None:
    plan = simulation_plan
    rows = run_chunk(plan, 0, plan.n_scenarios).to_pylist()
    assert [row["scenario"] for row in rows] == list(range(plan.n_scenarios))
    for row in rows[::5]:
        scenario = plan.scenario(row["scenario"])
        config = plan.config(scenario)
        motion = with_phase(parse_head_motion(row["head_motion"]), scenario.phase_rad)
        single = simulate(config, scenario.mode, motion, seed=row["seed"]).metrics
        assert row["rms_force_error_n"] == single.rms_force_error_n
        assert row["max_estimation_error_um"] == single.max_estimation_error_um
        assert row["contact_lost_s"] == single.contact_lost_s
        stable, rightmost = is_stable(LoopModels.from_config(config), scenario.mode)
        assert (row["stable"], row["rightmost_pole_real"]) == (stable, rightmost)
        assert row["success"] == (single.contact_lost_s == 0.0)
    assert {row["success"] for row in rows} == {True, False}  # both outcomes occur here


def test_chunking_and_threads_change_nothing(tmp_path: Path) -> None:
    # the linear stability is a function of the config alone; leaving it out keeps this quick
    plan = plan_of(tmp_path, SIMULATION)
    whole = all_rows(plan, plan.n_scenarios)
    assert all_rows(plan, 1, threads=1).equals(whole)
    assert all_rows(plan, 7, threads=numba.config.NUMBA_NUM_THREADS).equals(whole)


def test_procedure_rows_equal_single_procedures(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, PROCEDURE)
    table = all_rows(plan, 4)
    assert table.num_rows == 12
    configs = [plan.config(plan.scenario(i)) for i in range(plan.n_scenarios)]
    # the configs differ in the membrane and the Q-filter only, so a chunk is one batch
    assert len({_group_key(c) for c in configs}) == 1
    assert {"membrane", "dob"} <= BUILD_ONLY_SECTIONS
    for row, config in zip(table.to_pylist(), configs, strict=True):
        scenario = plan.scenario(row["scenario"])
        motion = with_phase(
            parse_head_motion("sine:0.05:" + repr(row["head.amplitude_mm"])), scenario.phase_rad
        )
        single = simulate_procedure(config, scenario.mode, motion, seed=row["seed"])
        assert row["success"] == single.success
        assert row["reason"] == single.reason
        assert row["max_true_force_n"] == single.max_true_force_n
        assert row["engaged_max_relative_mm"] == single.engaged_max_relative_mm
    assert {row["success"] for row in table.to_pylist()} == {True, False}
