"""The headmotion command: outputs, JSON keys, and one-line errors with exit code 2."""

from __future__ import annotations

import csv
import json
import tomllib
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from headmotion.cli import main
from headmotion.sim.kernel import RECORD_COLUMNS


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(argv)
    captured = capsys.readouterr()
    return int(info.value.code or 0), captured.out, captured.err


def assert_user_error(argv: list[str], capsys: pytest.CaptureFixture[str], fragment: str) -> None:
    code, _, err = run(argv, capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("headmotion: error: ")
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err


def test_config_show_prints_valid_toml(capsys) -> None:
    code, out, _ = run(["config", "show", "--preset", "ideal"], capsys)
    assert code == 0
    data = tomllib.loads(out)
    assert data["preset"] == "ideal"
    assert data["membrane"]["one_sided"] is False


def test_reproduce_writes_every_output(tmp_path: Path, capsys) -> None:
    out_dir = tmp_path / "results"
    code, out, _ = run(["reproduce", "--out", str(out_dir), "--json"], capsys)
    assert code == 0
    printed = json.loads(out)
    written = json.loads((out_dir / "tables.json").read_text())
    assert printed == written
    assert set(written) >= {"preset", "window_s", "table1", "table2"}
    assert set(written["table1"][0]) >= {
        "frequency_hz",
        "amplitude_mm",
        "max_um",
        "rms_um",
        "paper_max_um",
        "paper_rms_um",
    }
    row = written["table2"][0]
    assert set(row) >= {
        "frequency_hz",
        "amplitude_mm",
        "force_only",
        "with_dob",
        "no_control",
        "paper",
        "rms_reduction_pct",
    }
    for key in ("force_only", "with_dob", "no_control"):
        assert set(row[key]) >= {"max_n", "rms_n", "rms_true_n", "contact_lost_s"}
    assert set(row["paper"]["with_dob"]) == {"max_n", "rms_n"}
    assert (out_dir / "fig5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Cells beyond a factor of 1.5" in (out_dir / "report.md").read_text()
    rows = list(csv.DictReader((out_dir / "tables.csv").open()))
    assert len(rows) == 6 * 2 + 6 * 6
    assert not list(out_dir.glob(".*.tmp"))


def test_reproduce_prints_tables(tmp_path: Path, capsys) -> None:
    code, out, _ = run(["reproduce", "--preset", "ideal", "--out", str(tmp_path)], capsys)
    assert code == 0
    assert "Table 1" in out and "Table 2" in out and "RMS reduction" in out


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_simulate_writes_time_series(tmp_path: Path, capsys, suffix: str) -> None:
    path = tmp_path / f"run{suffix}"
    code, out, _ = run(
        [
            "simulate",
            "--mode",
            "force+dob",
            "--head-motion",
            "sine:0.1:1",
            "--duration",
            "3",
            "--out",
            str(path),
            "--json",
        ],
        capsys,
    )
    assert code == 0
    metrics = json.loads(out)
    assert set(metrics) == {
        "mode",
        "rms_force_error_n",
        "max_force_error_n",
        "rms_true_force_error_n",
        "rms_estimation_error_um",
        "contact_lost_s",
    }
    assert metrics["mode"] == "force+dob"
    if suffix == ".csv":
        with path.open() as handle:
            reader = csv.reader(handle)
            assert tuple(next(reader)) == RECORD_COLUMNS
            assert sum(1 for _ in reader) == 3000
    else:
        table = pq.read_table(path)
        assert tuple(table.column_names) == RECORD_COLUMNS
        assert table.num_rows == 3000


def test_simulate_recorded_motion(tmp_path: Path, capsys) -> None:
    record = tmp_path / "head.csv"
    record.write_text(
        "time_s,displacement_mm\n" + "".join(f"{0.1 * k:.1f},{0.01 * k}\n" for k in range(51))
    )
    code, out, _ = run(
        ["simulate", "--mode", "force", "--head-motion", str(record), "--json"], capsys
    )
    assert code == 0
    assert json.loads(out)["mode"] == "force"


def test_simulate_prints_metrics(capsys) -> None:
    code, out, _ = run(
        ["simulate", "--mode", "none", "--head-motion", "sine:0.2:0.5", "--duration", "2"], capsys
    )
    assert code == 0
    assert "contact lost" in out


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (
            ["simulate", "--mode", "pid", "--head-motion", "sine:0.1:1"],
            "--mode 'pid': unknown mode (allowed: none, force, force+dob, force+dob3, "
            "force+dob3+lead, force+kf, force+dob3+lead+afc, best)",
        ),
        (
            ["simulate", "--mode", "force", "--head-motion", "sine:0.1"],
            "expected sine:FREQ_HZ:AMP_MM",
        ),
        (
            ["simulate", "--mode", "force", "--head-motion", "sine:0.1:1", "--duration", "-3"],
            "--duration -3: must be a positive",
        ),
        (
            ["simulate", "--mode", "force", "--head-motion", "sine:0.1:1", "--duration", "nan"],
            "--duration nan",
        ),
        (
            ["simulate", "--mode", "force", "--head-motion", "sine:0.1:1", "--out", "x.txt"],
            "unknown extension '.txt'",
        ),
        (["simulate", "--head-motion", "sine:0.1:1"], "Missing option '--mode'"),
        (
            ["simulate", "--mode", "force", "--head-motion", "sine:0.1:1", "--duration", "abc"],
            "--duration 'abc': not a number",
        ),
        (["reproduce", "--bogus"], "No such option: --bogus"),
        (["reproduce", "--preset", "fancy"], "unknown preset 'fancy'"),
        (["frobnicate"], "No such command 'frobnicate'"),
    ],
)
def test_bad_arguments(capsys, argv: list[str], fragment: str) -> None:
    assert_user_error(argv, capsys, fragment)


@pytest.mark.parametrize(
    ("toml", "fragment"),
    [
        ("[stage]\nfoo = 1\n", "unknown key 'stage.foo'"),
        ("[force_controller]\nkd_mm_s_per_n = -1\n", "force_controller.kd_mm_s_per_n = -1"),
        ("[dob]\nnatural_frequency_hz = 600\n", "below the Nyquist frequency"),
        ("[dob]\nquality_factor = 0\n", "dob.quality_factor = 0"),
        ("[simulation]\ncontrol_period_s = 0\n", "simulation.control_period_s = 0"),
    ],
)
def test_bad_config_files(tmp_path: Path, capsys, toml: str, fragment: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    out_dir = tmp_path / "never"
    assert_user_error(["reproduce", "--config", str(path), "--out", str(out_dir)], capsys, fragment)
    assert not out_dir.exists()


@pytest.mark.parametrize(
    "text",
    [
        "time_s,displacement_mm\n0,0\n1,oops\n",
        "time_s,displacement_mm\n0,0\n1,inf\n",
        "t,d\n0,0\n1,1\n",
        "time_s,displacement_mm\n0,0\n0,1\n",
    ],
)
def test_bad_csv_files(tmp_path: Path, capsys, text: str) -> None:
    record = tmp_path / "head.csv"
    record.write_text(text)
    out = tmp_path / "series.csv"
    assert_user_error(
        ["simulate", "--mode", "force", "--head-motion", str(record), "--out", str(out)],
        capsys,
        str(record),
    )
    assert not out.exists()


def test_duration_longer_than_record(tmp_path: Path, capsys) -> None:
    record = tmp_path / "head.csv"
    record.write_text("time_s,displacement_mm\n0,0\n1,0.1\n")
    assert_user_error(
        ["simulate", "--mode", "force", "--head-motion", str(record), "--duration", "5"],
        capsys,
        "longer than the head-motion record (1 s)",
    )
