"""``headmotion procedure``, ``faults`` and ``success-rate``: outputs, JSON keys, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from headmotion.sim.procedure import RECORD_COLUMNS
from tests.cli.test_paper import assert_user_error, run


class Started(Exception):
    """Raised where the simulation would start."""


@pytest.mark.parametrize("cold", [True, False], ids=["cold", "warm"])
def test_procedure_shows_its_progress_before_the_kernels_compile(monkeypatch, cold: bool) -> None:
    """On a cold cache the progress line, saying that the kernels compile and about how long,
    is on the terminal before the simulation (and so the compilation) starts."""
    import importlib
    import io

    from rich.console import Console

    app_module = importlib.import_module("headmotion.cli.app")
    terminal = io.StringIO()
    monkeypatch.setattr(app_module, "stderr", Console(file=terminal, force_terminal=True))
    monkeypatch.setattr(app_module, "kernels_cached", lambda dispatchers: not cold)
    shown: list[str] = []

    def simulate_procedure(*_: object, **__: object) -> None:
        shown.append(terminal.getvalue())
        raise Started

    monkeypatch.setattr("headmotion.sim.procedure.simulate_procedure", simulate_procedure)
    with pytest.raises(Started):
        run(["procedure", "--json"], None)  # type: ignore[arg-type]
    assert "procedure, force+dob" in shown[0]
    assert ("compiling the kernels (first run only, about" in shown[0]) == cold


def test_procedure_json_and_outputs(tmp_path: Path, capsys) -> None:
    code, out, _ = run(
        ["procedure", "--out", str(tmp_path), "--fault", "spike@4:0.2", "--json"], capsys
    )
    assert code == 0
    result = json.loads(out)
    assert {"success", "reason", "final_state", "max_true_force_n", "events", "detections"} <= set(
        result
    )
    assert result["success"] is True and result["final_state"] == "DONE"
    assert {"t_s", "state", "alarm"} == set(result["events"][0])
    # times are whole control periods, printed as such (0.045, not 0.045000000000000005)
    for t in [e["t_s"] for e in result["events"]] + [result["duration_s"]]:
        assert repr(t) == repr(round(t, 3)), t
    detection = result["detections"][0]
    assert detection["fault"] == "spike@4:0.2"
    assert detection["injected_s"] == 4.0 and detection["detected_s"] == pytest.approx(4.0)
    assert json.loads((tmp_path / "procedure.json").read_text()) == result
    assert (tmp_path / "procedure.png").stat().st_size > 10_000
    table = pq.read_table(tmp_path / "timeseries.parquet")
    assert tuple(table.column_names) == RECORD_COLUMNS


def test_procedure_timeline_on_stdout(tmp_path: Path, capsys) -> None:
    code, out, _ = run(
        ["procedure", "--mode", "force", "--out", str(tmp_path), "--fault", "nan@3.5:30"], capsys
    )
    assert code == 0
    assert "Timeline" in out and "RETRACT" in out and "force-nonfinite" in out
    assert "FAILED" in out and "nan@3.5:30" in out


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--fault", "smoke@1"], "unknown kind 'smoke'"),
        (["--fault", "nan"], "expected KIND@TIME_S[:MAGNITUDE]"),
        (["--fault", "nan@99"], "past the end of the run (30 s)"),
        (["--fault", "spike@2:x"], "MAGNITUDE = 'x' is not a number"),
        (["--mode", "none"], "the procedure needs a compensation mode"),
        (["--head-motion", "sine:0:1"], "FREQ_HZ = 0 must be positive"),
    ],
)
def test_procedure_bad_input_is_one_line(tmp_path: Path, capsys, argv, fragment) -> None:
    assert_user_error(["procedure", "--out", str(tmp_path), *argv], capsys, fragment)
    assert not (tmp_path / "procedure.json").exists()


@pytest.mark.parametrize(
    ("toml", "fragment"),
    [
        (
            "[procedure]\ntouch_threshold_n = 0.7\n",
            "procedure.touch_threshold_n = 0.7 N must be below",
        ),
        ("[procedure]\napproach_speed_mm_s = -2\n", "procedure.approach_speed_mm_s = -2"),
    ],
)
def test_procedure_bad_config_is_one_line(tmp_path: Path, capsys, toml, fragment) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    assert_user_error(
        ["procedure", "--config", str(path), "--out", str(tmp_path)], capsys, fragment
    )


def test_faults_campaign_outputs(tmp_path: Path, capsys) -> None:
    argv = ["faults", "--runs", "12", "--seed", "2", "--envelope", "nominal", "--json"]
    code, out, _ = run([*argv, "--out", str(tmp_path)], capsys)
    assert code == 0
    summary = json.loads(out)
    assert summary["runs"] == 12 and summary["breaches"] == 0
    assert summary["envelope"] == "nominal" and summary["with"] == []
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    rows = pq.read_table(tmp_path / "runs.parquet")
    assert rows.num_rows == 12
    assert {"kind", "step", "time_s", "magnitude", "outcome", "latency_samples"} <= set(
        rows.column_names
    )
    assert (tmp_path / "summary.md").read_text().startswith("| kind |")
    assert (tmp_path / "faults.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--runs", "0"], "--runs 0: must be at least 1"),
        (["--runs", "many"], "--runs 'many': not a whole number"),
        (["--runs", "3", "--seed", "-1"], "--seed -1: must be at least 0"),
        (["--runs", "3", "--envelope", "wide"], "--envelope 'wide': allowed: full, nominal"),
        (["--runs", "3", "--with", "airbag"], "unknown measure 'airbag'"),
    ],
)
def test_faults_bad_input_is_one_line(tmp_path: Path, capsys, argv, fragment) -> None:
    assert_user_error(["faults", "--out", str(tmp_path), *argv], capsys, fragment)


def test_success_rate_outputs(tmp_path: Path, capsys) -> None:
    record = tmp_path / "head.csv"
    record.write_text("time_s,displacement_mm\n0,0\n5,0.3\n10,0\n")
    argv = ["success-rate", "--runs", "1", "--modes", "force,force+dob", "--cases"]
    argv += ["sine-0.5Hz-2.0mm,startle", "--head-motion", str(record), "--out", str(tmp_path)]
    code, out, _ = run(argv, capsys)
    assert code == 0
    assert "sine-0.5Hz-2.0mm" in out and "startle" in out and "(best)" in out
    document = json.loads((tmp_path / "success.json").read_text())
    assert document["runs_per_case"] == 1 and document["modes"] == ["force", "force+dob"]
    assert {"case", "mode", "runs", "successes", "rate", "ci95"} <= set(document["cases"][0])
    assert [row["case"] for row in document["cases"][::2]] == [
        "sine-0.5Hz-2.0mm",
        "startle",
        str(record),
    ]
    assert set(document["best_mode"]) == {"sine-0.5Hz-2.0mm", "startle", str(record)}
    assert (tmp_path / "success.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--modes", "force,fast"], "--modes 'fast': not a compensation mode (allowed: force,"),
        (["--modes", ","], "--modes ',': name at least one mode"),
        (["--cases", "sine-9Hz"], "--cases 'sine-9Hz': unknown case (allowed: sine-0.05Hz"),
        (["--cases", ""], "--cases '': no case left to run"),
        (["--head-motion", "sine:0.1"], "--head-motion 'sine:0.1': expected sine:FREQ_HZ:AMP_MM"),
    ],
)
def test_success_rate_bad_input_is_one_line(tmp_path: Path, capsys, argv, fragment) -> None:
    assert_user_error(["success-rate", "--out", str(tmp_path / "out"), *argv], capsys, fragment)
    assert not (tmp_path / "out").exists()


def test_mode_best_is_the_recommended_mode_and_named(tmp_path: Path, capsys) -> None:
    overlay = tmp_path / "best.toml"
    overlay.write_text('[procedure]\nrecommended_mode = "force+dob3"\n')
    argv = ["procedure", "--mode", "best", "--config", str(overlay), "--out", str(tmp_path)]
    code, out, _ = run([*argv, "--json"], capsys)
    assert code == 0 and json.loads(out)["mode"] == "force+dob3"
    assert json.loads((tmp_path / "procedure.json").read_text())["mode"] == "force+dob3"
    overlay.write_text('[procedure]\nrecommended_mode = "none"\n')
    assert_user_error(
        argv, capsys, "config: procedure.recommended_mode = 'none' is not a compensation mode"
    )


def test_simulate_mode_best_names_the_mode_it_resolved_to(capsys) -> None:
    argv = ["simulate", "--mode", "best", "--head-motion", "sine:0.1:1", "--duration", "25"]
    code, out, _ = run([*argv, "--json"], capsys)
    assert code == 0 and json.loads(out)["mode"] == "force+dob3+lead+afc"
    code, out, _ = run(argv, capsys)
    assert code == 0 and "mode force+dob3+lead+afc" in out
    assert_user_error(
        ["simulate", "--mode", "bestest", "--head-motion", "sine:0.1:1"],
        capsys,
        "--mode 'bestest': unknown mode (allowed: none, force,",
    )
