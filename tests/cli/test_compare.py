"""``headmotion compare``: the JSON document, the files, the best mode and the errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.plant.head import sine
from headmotion.sim.scenario import simulate
from tests.cli.test_paper import assert_user_error, run


def test_json_files_and_the_best_mode(tmp_path: Path, capsys) -> None:
    out = tmp_path / "compare"
    argv = ["compare", "--mode", "force+dob3+lead", "--mode", "force+kf", "--case"]
    argv += ["sine:0.2:1", "--case", "physio:calm", "--no-procedures", "--out", str(out)]
    code, stdout, _ = run([*argv, "--json"], capsys)
    assert code == 0
    document = json.loads(stdout)
    assert [case["name"] for case in document["cases"]] == ["sine-0.2Hz-1.0mm", "physio-calm"]
    cell_keys = {"rms_n", "rms_true_n", "max_n", "est_rms_um", "contact_lost_s"}
    for case in document["cases"]:
        # the reference mode is always run, beside the ones asked for
        assert set(case["modes"]) == {"force+dob", "force+dob3+lead", "force+kf"}
        for cell in case["modes"].values():
            assert cell_keys <= set(cell)
            assert cell["procedure_success"] is None  # --no-procedures
    # force+kf is unstable for a soft membrane (headmotion design), so never the best
    assert document["robust_stability"]["force+kf"] is False
    assert document["best_mode"] == "force+dob3+lead"
    assert json.loads((out / "compare.json").read_text())["best_mode"] == "force+dob3+lead"
    for name in ("compare.png", "hardest-case.png", "disturbance-response.png"):
        assert (out / name).stat().st_size > 10_000
    # the numbers are those of one simulate run of the same case
    config = load_config(preset="paper")
    single = simulate(config, Mode.FORCE_DOB3_LEAD, sine(0.2, 1.0)).metrics
    cell = document["cases"][0]["modes"]["force+dob3+lead"]
    assert cell["rms_true_n"] == pytest.approx(single.rms_true_force_error_n, rel=1e-12)
    assert cell["est_rms_um"] == pytest.approx(single.rms_estimation_error_um, rel=1e-12)
    ratio = document["ratios_to_reference"]["force+dob3+lead"]["sine-0.2Hz-1.0mm"]
    reference = document["cases"][0]["modes"]["force+dob"]["rms_true_n"]
    assert ratio == pytest.approx(cell["rms_true_n"] / reference, rel=1e-12)


def test_the_table_and_the_targets_are_printed(tmp_path: Path, capsys) -> None:
    argv = ["compare", "--mode", "force+dob3+lead", "--case", "sine:0.2:1", "--no-procedures"]
    code, stdout, _ = run([*argv, "--out", str(tmp_path)], capsys)
    assert code == 0
    assert "sine-0.2Hz-1.0mm" in stdout
    assert "at most 1/3 of force+dob" in stdout and "PASS" in stdout
    assert "Best mode: force+dob3+lead." in stdout


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["compare", "--mode", "pid"], "--mode 'pid': unknown mode"),
        (["compare", "--case", "sine:0.2"], "expected sine:FREQ_HZ:AMP_MM"),
        (["compare", "--case", "physio:panic"], "unknown preset 'panic'"),
        (["compare", "--preset", "fast"], "unknown preset 'fast' (allowed: paper, ideal)"),
    ],
)
def test_bad_arguments_are_one_line(argv: list[str], fragment: str, capsys) -> None:
    assert_user_error(argv, capsys, fragment)


def test_out_must_be_a_folder(tmp_path: Path, capsys) -> None:
    target = tmp_path / "file"
    target.write_text("x")
    assert_user_error(
        ["compare", "--case", "sine:0.2:1", "--out", str(target)], capsys, "is a file"
    )
    assert target.read_text() == "x"
