"""``headmotion sweep``: outputs, ``--json``, resume after a kill, and one-line spec errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from headmotion.sweep import run as sweep_run
from tests.cli.test_paper import assert_user_error, run
from tests.sweep.specs import SIMULATION, write

ROOT = Path(__file__).resolve().parents[2]
KILL_WAIT_S = 300.0  # the first chunk needs the kernels compiled (cached after that)
CHUNKS = 10  # 48 scenarios in chunks of 5


def results(out: Path):
    return pq.read_table(out / "results.parquet").replace_schema_metadata(None)


def test_sweep_writes_results_summary_and_figures(tmp_path: Path, capsys) -> None:
    spec = write(tmp_path, SIMULATION)
    out = tmp_path / "out"
    code, printed, _ = run(["sweep", str(spec), "--out", str(out), "--json"], capsys)
    assert code == 0
    summary = json.loads(printed)
    assert json.loads((out / "summary.json").read_text()) == summary
    assert {"success_rate", "ci95", "rms_force_error_n", "worst", "by_grid_point"} <= set(summary)
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 24 == summary["scenarios"]
    assert table.column_names[:6] == [
        "scenario",
        "grid_point",
        "replicate",
        "seed",
        "mode",
        "membrane.stiffness_ratio",
    ]
    assert {"rms_force_error_n", "success", "head_motion"} <= set(table.column_names)
    assert len(list((out / "chunks").glob("chunk-*.parquet"))) == 5
    manifest = json.loads((out / "spec.json").read_text())
    assert manifest["chunk_size"] == 5 and manifest["spec"]["scenarios"] == 24
    assert (out / "distributions.png").stat().st_size > 10_000
    assert len(list(out.glob("heatmap-*.png"))) == 2
    assert not list(out.rglob(".*.tmp"))


def test_sweep_prints_the_summary_and_worst_cases(tmp_path: Path, capsys) -> None:
    spec = write(tmp_path, SIMULATION)
    code, printed, _ = run(
        ["sweep", str(spec), "--out", str(tmp_path / "o"), "--chunk-size", "24"], capsys
    )
    assert code == 0
    assert "success" in printed and "95% CI" in printed and "Worst cases" in printed
    assert "24 scenarios in" in printed and "in-process" in printed


def test_resume_after_the_process_was_killed(tmp_path: Path, capsys) -> None:
    # the first half of the scenarios (2 s each) is quick, the second (240 s each) is not:
    # a kill at the first chunk file always lands mid-sweep
    spec = write(
        tmp_path,
        SIMULATION.replace('"experiment.duration_s" = 2.0\n', "").replace(
            "[grid]\n", '[grid]\n"experiment.duration_s" = [2.0, 240.0]\n'
        ),
    )
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    process = subprocess.Popen(
        [sys.executable, "-m", "headmotion", "sweep", str(spec), "--out", str(killed)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + KILL_WAIT_S
        first = sweep_run.chunk_path(killed, 0, CHUNKS)
        while not first.exists() and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)  # waits for an event (the first chunk file), times nothing
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait(timeout=60)
    written = list((killed / "chunks").glob("chunk-*.parquet"))
    assert 1 <= len(written) < CHUNKS, "the kill came too late to interrupt anything"
    assert not (killed / "results.parquet").exists()
    code, printed, _ = run(["sweep", str(spec), "--out", str(killed), "--resume"], capsys)
    assert code == 0 and "were already on disk" in printed
    code, _, _ = run(["sweep", str(spec), "--out", str(whole)], capsys)
    assert code == 0
    assert results(killed).equals(results(whole))
    assert (killed / "summary.json").read_text() == (whole / "summary.json").read_text()


SPEC_ERRORS = [
    (
        '[grid]\n"membrane.stiffnes_ratio" = [1.0]\n',
        "config section membrane has no key 'stiffnes_ratio'",
    ),
    (
        '[grid]\n"membrain.k" = [1.0]\n',
        "[grid] membrain.k: unknown parameter (allowed: mode, head_motion, head.NAME",
    ),
    (
        '[random]\ngain = {distribution = "uniform", low = 0, high = 1}\n',
        "[random] gain: unknown parameter",
    ),
    ('[grid]\n"membrane.stiffness_ratio" = []\n', "[grid] membrane.stiffness_ratio: empty range"),
    (
        '[grid]\n"membrane.stiffness_ratio" = {start = 1, stop = 2, num = 0}\n',
        "empty range: num = 0",
    ),
    (
        '[grid]\n"membrane.stiffness_ratio" = {start = 2, stop = 1, step = 0.1}\n',
        "empty range: start = 2.0, stop = 1.0",
    ),
    (
        '[random]\n"membrane.stiffness_ratio" = {distribution = "uniform", low = 2, high = 1}\n',
        "empty range: low = 2.0 must be below high = 1.0",
    ),
    (
        '[random]\n"membrane.stiffness_ratio" = {distribution = "gauss", mean = 1}\n',
        "unknown distribution 'gauss'",
    ),
    (
        '[random]\n"membrane.stiffness_ratio" = {low = 0.5, high = 1}\n',
        "needs distribution = one of uniform",
    ),
    (
        '[random]\n"membrane.stiffness_ratio" = {distribution = "normal", mean = 1, std = 0}\n',
        "std = 0: Input should be greater than 0",
    ),
    (
        '[random]\n"membrane.stiffness_ratio" = {distribution = "normal", mean = 1, sd = 0.1}\n',
        "[random] membrane.stiffness_ratio: unknown key 'sd'",
    ),
    ('[random]\n"membrane.stiffness_ratio" = 1.0\n', "a random parameter is a table"),
    (
        '[grid]\nmode = ["force", "force+dobb"]\n',
        "unknown mode 'force+dobb' (allowed: none, force, force+dob",
    ),
    (
        '[grid]\n"membrane.stiffness_ratio" = [1.0, -1.0]\n',
        "[grid] membrane.stiffness_ratio = -1.0: config: membrane.stiffness_ratio = -1.0: Input should be greater than 0",
    ),
    (
        '[fixed]\nhead_motion = "sine:{head.f}:1"\n',
        "placeholder {head.f} names no head.NAME parameter",
    ),
    ('[grid]\n"head.amplitude_mm" = [1.0]\n', "[grid] head.amplitude_mm: no head_motion uses it"),
    (
        '[fixed]\nhead_motion = "sine:0.1:{head.a}"\n[grid]\n"head.a" = [0.0, 1.0]\n',
        "[grid] head.a = 0.0: --head-motion 'sine:0.1:0.0': AMP_MM = 0.0 must be positive",
    ),
    ('[fixed]\nhead_motion = "no-such-file.csv"\n', "no-such-file.csv: cannot read it"),
    ('[sweep]\nmetrics = ["rms"]\n', "sweep.metrics: unknown metric 'rms' for a simulation sweep"),
    ("[success]\nrms = {max = 1}\n", "[success] rms: unknown metric"),
    (
        "[success]\nrms_force_error_n = {max = 0.1, min = 0.2}\n",
        "empty range: min = 0.2 is above max = 0.1",
    ),
    ("[grd]\n", "unknown table [grd]"),
    ("[sweep]\nsample = 3\n", "[sweep]: unknown key 'sample'"),
    ("[sweep]\nsamples = 0\n", "samples = 0: Input should be greater than or equal to 1"),
    ('[sweep]\nkind = "study"\n', "[sweep]: kind = 'study'"),
    ('[sweep]\npreset = "real"\n', "sweep.preset = 'real': unknown preset"),
    ('[grid]\n"simulation.seed" = [1, 2]\n', "[grid] simulation.seed: cannot be swept"),
    (
        '[grid]\n"membrane.damping_scale" = [1.0]\n[random]\n"membrane.damping_scale" = {distribution = "uniform", low = 0.5, high = 1}\n',
        "[random] membrane.damping_scale: already given in [grid]",
    ),
    (
        '[grid]\nmode = ["force"]\n"membrane.damping_scale" = [1.0]\n[report]\nheatmaps = [{x = "mode", y = "dob.quality_factor"}]\n',
        "report.heatmaps[0].y = 'dob.quality_factor': not a swept parameter",
    ),
    (
        '[sweep]\nkind = "procedure"\n[grid]\nmode = ["none", "force"]\n',
        "[grid] mode = 'none': --mode none: the procedure needs a compensation mode",
    ),
    ("[sweep\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "fragment"), SPEC_ERRORS)
def test_a_spec_error_is_one_line_before_any_work(tmp_path: Path, capsys, text, fragment) -> None:
    spec = write(tmp_path, text)
    out = tmp_path / "out"
    assert_user_error(["sweep", str(spec), "--out", str(out), "--workers", "2"], capsys, fragment)
    assert not out.exists()


def test_option_errors_are_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    spec = str(write(tmp_path, SIMULATION))
    out = ["--out", str(tmp_path / "out")]
    assert_user_error(
        ["sweep", str(tmp_path / "none.toml"), *out], capsys, "none.toml: cannot read it"
    )
    assert_user_error(
        ["sweep", spec, *out, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
        capsys,
        "give one of them",
    )
    assert_user_error(
        ["sweep", spec, *out, "--workers", "0"], capsys, "--workers 0: must be at least 1"
    )
    assert_user_error(
        ["sweep", spec, *out, "--chunk-size", "x"], capsys, "--chunk-size 'x': not a whole number"
    )
    assert_user_error(
        ["sweep", spec, *out, "--scheduler", "127.0.0.1:8786"],
        capsys,
        "expected an address such as tcp://HOST:8786",
    )
    monkeypatch.setattr(sweep_run, "CONNECT_TIMEOUT_S", 1)
    with __import__("socket").socket() as probe:  # a loopback port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert_user_error(
        ["sweep", spec, *out, "--scheduler", f"tcp://127.0.0.1:{port}"],
        capsys,
        "no Dask scheduler answered within 1 s",
    )
    assert not (tmp_path / "out").exists()


def test_another_sweep_in_the_same_directory_is_refused(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    code, _, _ = run(["sweep", str(write(tmp_path, SIMULATION)), "--out", str(out)], capsys)
    assert code == 0
    other = write(tmp_path, SIMULATION.replace("seed = 5", "seed = 9"), "other.toml")
    assert_user_error(
        ["sweep", str(other), "--out", str(out), "--resume"], capsys, "holds another sweep"
    )
    again = write(tmp_path, SIMULATION, "again.toml")
    assert_user_error(
        ["sweep", str(again), "--out", str(out)], capsys, "pass --resume to finish it"
    )


def test_the_worst_cases_table_keeps_every_name_at_80_columns() -> None:
    """Swept parameters with long dotted names, at 80 columns: every header and every value
    is there whole (folded if need be), nothing ends in an ellipsis."""
    import importlib

    from headmotion.cli.sweep import _worst_table
    from tests.cli.test_app import _column

    app_module = importlib.import_module("headmotion.cli.app")
    swept = ["head.frequency_hz", "membrane.stiffness_ratio", "compensators.engage_s"]
    worst = [
        {
            "scenario": 1000 + i,
            "seed": 123456789 + i,
            "head.frequency_hz": 0.3,
            "membrane.stiffness_ratio": 2.5,
            "compensators.engage_s": 0.75,
            "rms_force_error_n": 0.0123,
            "success": False,
        }
        for i in range(3)
    ]
    table = _worst_table({"worst": worst, "worst_by": "rms_force_error_n"}, swept)
    assert table is not None
    console = app_module.ResultConsole(width=80, record=True, color_system=None)
    console.print(table)
    text = console.export_text()
    lines = text.splitlines()
    assert "…" not in text and all(len(line) <= 80 for line in lines)
    body = lines[lines.index(next(line for line in lines if line.startswith("┡"))) :]
    head = lines[: len(lines) - len(body)]
    for index, name in enumerate(["scenario", "seed", *swept, "rms_force_error_n", "success"]):
        assert _column(head, index) == name
    assert _column(body, 1) == "".join(str(123456789 + i) for i in range(3))
