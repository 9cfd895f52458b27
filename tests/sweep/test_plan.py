"""The sweep spec: scenario numbering, grids, random draws, seeds, the hash, and configs."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest

from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.sweep.check import load_spec
from headmotion.sweep.plan import SweepPlan
from headmotion.sweep.schema import GridRange
from tests.sweep.specs import SIMULATION, plan_of, write


def test_scenarios_are_grid_points_times_replicates(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, SIMULATION)
    assert plan.n_grid_points == 2 * 3 * 2 and plan.n_scenarios == 24
    # C order over the grid as declared, the replicate fastest
    first, third, last = plan.scenario(0), plan.scenario(2), plan.scenario(23)
    assert (first.grid_point, first.replicate) == (0, 0)
    assert first.values["mode"] == "force" and first.values["membrane.stiffness_ratio"] == 0.5
    assert first.values["head.frequency_hz"] == 0.1
    assert third.grid_point == 1 and third.values["head.frequency_hz"] == 0.2
    assert third.values["membrane.stiffness_ratio"] == 0.5
    assert (last.grid_point, last.replicate) == (11, 1) and last.mode is Mode.FORCE_DOB
    assert last.values["membrane.stiffness_ratio"] == 2.0 and last.head_motion == "sine:0.2:1"
    with pytest.raises(IndexError):
        plan.scenario(24)


def test_grid_ranges() -> None:
    log = GridRange(start=1.0, stop=16.0, num=5, scale="log").values()
    assert log == [float(v) for v in np.geomspace(1.0, 16.0, 5)]
    assert log == pytest.approx([1.0, 2.0, 4.0, 8.0, 16.0], rel=1e-12)
    assert GridRange(start=0.0, stop=1.0, num=3).values() == [0.0, 0.5, 1.0]
    stepped = GridRange(start=0.1, stop=0.5, step=0.1).values()
    assert stepped == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5])
    assert GridRange(start=2.0, stop=2.0, num=1).values() == [2.0]


def test_draws_are_keyed_by_seed_replicate_and_name(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, SIMULATION)
    noise = plan.by_name["force_sensor.noise_std_n"]
    for index in (0, 1, 7, 23):
        scenario = plan.scenario(index)
        stream = np.random.default_rng([5, index % 2, zlib.crc32(b"force_sensor.noise_std_n")])
        assert scenario.values[noise.name] == stream.uniform(0.0005, 0.002)
    # paired: replicate r of every grid point shares its seed and its draws
    assert plan.scenario(0).seed == plan.scenario(2).seed == plan.scenario(22).seed
    assert plan.scenario(0).values[noise.name] == plan.scenario(22).values[noise.name]
    assert plan.scenario(0).seed != plan.scenario(1).seed


def test_unpaired_draws_every_scenario_on_its_own(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, SIMULATION.replace("seed = 5", "seed = 5\npaired = false"))
    seeds = [plan.scenario(i).seed for i in range(plan.n_scenarios)]
    noises = [plan.scenario(i).values["force_sensor.noise_std_n"] for i in range(24)]
    assert len(set(seeds)) == 24 and len(set(noises)) == 24
    assert all(0.0005 <= n < 0.002 for n in noises)


def test_adding_a_parameter_leaves_the_other_draws_alone(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, SIMULATION)
    extra = (
        SIMULATION
        + '"force_controller.kp_mm_per_n" = {distribution = "normal", mean = 0.58, std = 0.01}\n'
    )
    wider = load_spec(write(tmp_path, extra, "wider.toml"))
    for index in range(plan.n_scenarios):
        a, b = plan.scenario(index), wider.scenario(index)
        assert a.seed == b.seed
        assert a.values["force_sensor.noise_std_n"] == b.values["force_sensor.noise_std_n"]
    assert wider.scenario(0).values["force_controller.kp_mm_per_n"] != 0.58


def test_distributions(tmp_path: Path) -> None:
    text = """
[sweep]
samples = 300
paired = false
[fixed]
"experiment.duration_s" = 1.0
"experiment.window_start_s" = 0.5
[random]
"membrane.stiffness_ratio" = {distribution = "loguniform", low = 0.25, high = 4.0}
"membrane.damping_scale" = {distribution = "lognormal", median = 1.0, sigma = 0.2}
"force_controller.ki_mm_per_n_s" = {distribution = "normal", mean = 6.72, std = 0.1}
"simulation.plant_substeps" = {distribution = "integers", low = 5, high = 10}
mode = {distribution = "choice", values = ["force", "force+dob"]}
"""
    plan = plan_of(tmp_path, text)
    rows = [plan.scenario(i).values for i in range(plan.n_scenarios)]
    stiffness = np.array([r["membrane.stiffness_ratio"] for r in rows])
    assert stiffness.min() >= 0.25 and stiffness.max() < 4.0
    assert abs(np.median(np.log(stiffness))) < 0.3  # log-uniform: median near 1
    damping = np.array([r["membrane.damping_scale"] for r in rows])
    assert np.std(np.log(damping)) == pytest.approx(0.2, rel=0.2)
    ki = np.array([r["force_controller.ki_mm_per_n_s"] for r in rows])
    assert np.mean(ki) == pytest.approx(6.72, abs=0.03)
    substeps = {r["simulation.plant_substeps"] for r in rows}
    assert substeps == set(range(5, 11))
    assert {r["mode"] for r in rows} == {"force", "force+dob"}
    assert dict(plan.row_columns())["simulation.plant_substeps"] == "int64"


def test_config_and_head_motion_of_a_scenario(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, SIMULATION)
    scenario = plan.scenario(7)  # grid point 3: force, k = 1, 0.2 Hz
    config = plan.config(scenario)
    assert config.membrane.stiffness_ratio == scenario.values["membrane.stiffness_ratio"] == 1.0
    assert config.force_sensor.noise_std_n == scenario.values["force_sensor.noise_std_n"]
    assert config.experiment.duration_s == 2.0
    assert plan.head_motion_spec(scenario, config) == "sine:0.2:1"
    assert scenario.phase_rad == scenario.values["head.phase_rad"]


def test_hash_names_the_results_only(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, SIMULATION)
    same = plan_of(
        tmp_path,
        SIMULATION.replace("chunk_size = 5", "chunk_size = 9") + "\n[report]\nworst = 3\n",
    )
    assert plan.spec_hash == same.spec_hash
    other = plan_of(tmp_path, SIMULATION.replace("seed = 5", "seed = 6"))
    assert other.spec_hash != plan.spec_hash
    wider = plan_of(tmp_path, SIMULATION.replace("[0.5, 1.0, 2.0]", "[0.5, 1.0, 2.5]"))
    assert wider.spec_hash != plan.spec_hash


def test_dotted_tables_read_like_quoted_keys(tmp_path: Path) -> None:
    quoted = plan_of(tmp_path, SIMULATION)
    unquoted = SIMULATION.replace(
        '"experiment.duration_s" = 2.0\n"experiment.window_start_s" = 0.5\n',
        "experiment.duration_s = 2.0\nexperiment.window_start_s = 0.5\n",
    )
    assert unquoted != SIMULATION
    assert plan_of(tmp_path, unquoted).spec_hash == quoted.spec_hash


def test_a_simulation_succeeds_by_default_when_contact_holds(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, SIMULATION)
    (condition,) = plan.conditions
    assert condition.metric == "contact_lost_s" and condition.maximum == 0.0
    assert condition.holds(0.0) and not condition.holds(0.001) and not condition.holds(float("nan"))


def test_bad_values_are_caught_before_any_work(tmp_path: Path) -> None:
    text = SIMULATION.replace(
        '{distribution = "uniform", low = 0.0005, high = 0.002}',
        '{distribution = "normal", mean = 0.0005, std = 0.01}',
    )
    with pytest.raises(UserError, match=r"\[random\] force_sensor.noise_std_n = -"):
        plan_of(tmp_path, text)
    unchecked = load_spec(write(tmp_path, text), check=False)
    assert isinstance(unchecked, SweepPlan)
