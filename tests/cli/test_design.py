"""headmotion design: JSON keys, outputs, fragments that load, and one-line errors."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from headmotion.config import load_config
from tests.cli.test_paper import assert_user_error, run

SMALL = """
[design]
stiffness_points = 3
damping_points = 3
frequency_points = 60
cross_check_points = [[1.0, 1.0], [0.25, 0.05]]
"""


@pytest.fixture()
def small_config(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def test_design_json_and_files(tmp_path: Path, small_config: Path, capsys) -> None:
    out = tmp_path / "design"
    code, stdout, _ = run(
        ["design", "--config", str(small_config), "--out", str(out), "--json"], capsys
    )
    assert code == 0
    result = json.loads(stdout)
    assert set(result["inner_loop"]) >= {
        "crossover_hz",
        "phase_margin_deg",
        "gain_margin_db",
        "bandwidth_hz",
    }
    assert set(result["q_filter"]) == {"fn_hz", "q", "cutoff_hz"}
    for key in ("remark1", "remark2"):
        assert set(result[key]) == {"pass", "ratio"} and result[key]["pass"] is True
    assert set(result["outer_loop"]) == {
        "force",
        "force+dob",
        "force+dob3",
        "force+dob3+lead",
        "force+kf",
        "force+dob3+lead+afc",
    }
    assert set(result["outer_loop"]["force+dob"]) >= {
        "crossover_hz",
        "phase_margin_deg",
        "gain_margin_db",
    }
    assert set(result["disturbance_to_force"][0]) >= {"frequency_hz", "force", "force+dob"}
    assert len(result["disturbance_to_force"]) == 60
    assert result["f_gmc_hz"] > 0
    checks = result["robustness"]["cross_check"]
    assert (
        [c["predicted_stable"] for c in checks]
        == [c["simulated_stable"] for c in checks]
        == [True, False]
    )
    for name in (
        "inner_loop.png",
        "q_filter.png",
        "outer_loop.png",
        "disturbance_to_force.png",
        "robustness.png",
    ):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "design.json").read_text()) == result
    assert "Remark 2" in (out / "design.md").read_text()


def test_design_prints_summary(tmp_path: Path, small_config: Path, capsys) -> None:
    code, stdout, _ = run(["design", "--config", str(small_config), "--out", str(tmp_path)], capsys)
    assert code == 0
    assert "remark1" in stdout and "f_gmc" in stdout


def test_q_filter_fragment_loads_and_passes(tmp_path: Path, small_config: Path, capsys) -> None:
    code, stdout, _ = run(
        ["design", "q-filter", "--disturbance-bandwidth", "0.1", "--out", str(tmp_path), "--json"],
        capsys,
    )
    assert code == 0
    fragment = json.loads(stdout)["fragment"]
    path = tmp_path / "q.toml"
    path.write_text(small_config.read_text() + fragment)
    config = load_config(path=path)
    assert config.dob.disturbance_bandwidth_hz == 0.1
    assert (tmp_path / "q_filter_tradeoff.png").exists()
    code, stdout, _ = run(
        ["design", "--config", str(path), "--out", str(tmp_path / "d"), "--json"], capsys
    )
    result = json.loads(stdout)
    assert result["remark1"]["pass"] and result["remark2"]["pass"]


def test_tune_pid_redirected_is_toml_that_loads(tmp_path: Path, capsys) -> None:
    """``design tune-pid > pid.toml`` (stdout not a terminal): the fragment alone, valid TOML,
    with the published gains in its comments and the weights exactly as given."""
    code, stdout, _ = run(["design", "tune-pid"], capsys)
    assert code == 0
    assert tomllib.loads(stdout)["motion_controller"] == {
        "lqr_state_weights": [25600.0, 1529.0, 0.019073],
        "lqr_input_weight": 1.0,
    }
    assert "# Kpm = 40.5069 V/mm, Kim = 160 V/(mm s), Kdm = 0.0993993 V s/mm" in stdout
    path = tmp_path / "pid.toml"
    path.write_text(stdout)
    assert load_config(path=path).motion_controller.lqr_state_weights == [25600, 1529, 0.019073]


def test_tune_pid_on_a_terminal_prints_a_table(monkeypatch, capsys) -> None:
    monkeypatch.setattr("headmotion.cli.design.stdout_is_terminal", lambda: True)
    code, stdout, _ = run(["design", "tune-pid"], capsys)
    assert code == 0
    assert re.search(r"Kpm\s*│\s*40\.5069\s*│\s*V/mm", stdout)
    assert "[motion_controller]" in stdout  # and the fragment to copy
    with pytest.raises(tomllib.TOMLDecodeError):
        tomllib.loads(stdout)


def test_tune_pid_out_writes_the_fragment(tmp_path: Path, capsys) -> None:
    path = tmp_path / "pid.toml"
    code, stdout, _ = run(["design", "tune-pid", "--r", "2", "--out", str(path)], capsys)
    assert code == 0
    assert f"Wrote the config fragment to {path}" in stdout
    assert load_config(path=path).motion_controller.lqr_input_weight == 2.0


def test_q_filter_redirected_is_toml(small_config: Path, tmp_path: Path, capsys) -> None:
    code, stdout, _ = run(
        ["design", "q-filter", "--disturbance-bandwidth", "0.1", "--out", str(tmp_path)], capsys
    )
    assert code == 0
    assert tomllib.loads(stdout)["dob"]["disturbance_bandwidth_hz"] == 0.1


def test_tune_pid_with_weights(tmp_path: Path, capsys) -> None:
    code, stdout, _ = run(
        ["design", "tune-pid", "--q", "10000,1000,0.01", "--r", "2", "--json"], capsys
    )
    assert code == 0
    result = json.loads(stdout)
    assert result["ki_v_per_mm_s"] == pytest.approx((10000 / 2) ** 0.5)
    path = tmp_path / "pid.toml"
    path.write_text(result["fragment"])
    assert load_config(path=path).motion_controller.lqr_input_weight == 2.0


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (
            ["design", "q-filter", "--disturbance-bandwidth", "30"],
            "--disturbance-bandwidth 30: no Q-filter",
        ),
        (
            ["design", "q-filter", "--disturbance-bandwidth", "-1"],
            "--disturbance-bandwidth -1: must be a positive number of Hz",
        ),
        (["design", "q-filter"], "Missing option '--disturbance-bandwidth'"),
        (["design", "tune-pid", "--q", "1,2"], "--q '1,2': needs three finite weights"),
        (["design", "tune-pid", "--q", "a,b,c"], "--q 'a,b,c': expected three numbers"),
        (["design", "tune-pid", "--r", "0"], "--r 0: must be a positive number"),
    ],
)
def test_bad_design_arguments(capsys, argv: list[str], fragment: str) -> None:
    assert_user_error(argv, capsys, fragment)


def test_bad_design_config(tmp_path: Path, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[design]\nstiffness_ratio_range = [4.0, 0.25]\n")
    assert_user_error(
        ["design", "--config", str(path), "--out", str(tmp_path)],
        capsys,
        "design.stiffness_ratio_range",
    )
