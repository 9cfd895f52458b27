"""``export-c``: the generated C compiles strictly, holds no global mutable state, calls only
a freestanding libm, and replays the numba core's recorded inputs bit for bit in every mode,
through a whole procedure and a fault of every kind; and its errors are one line, exit 2.

The equality check here is the short version of ``headmotion export-c --verify DIR`` (60 s
per run; benchmarks/README.md has its output): :data:`CI_S` s per run, which still takes
the procedure from (a) to DONE and injects all ten fault kinds.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from headmotion.codegen import verify as check
from headmotion.codegen.export import EXPORTED_MODES, generate, write_export
from headmotion.config import FAULT_KINDS, Config
from headmotion.control.cascade import Mode
from headmotion.experiments.faults import NOMINAL_KINDS
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from tests.cli.test_paper import assert_user_error, run
from tests.codegen.test_translate import STRICT

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make"
)

CI_S = 30.0
"""Each run's length in CI, s: the paper preset's procedure reaches DONE in about 21 s."""
LIBM = {"sqrt", "cos", "sin", "exp", "fabs"}
"""The only functions the controller's object may call: all in any freestanding libm."""


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory, paper_config: Config) -> Path:
    folder = tmp_path_factory.mktemp("export")
    write_export(generate(paper_config), folder, paper_config)
    check.build(folder)  # -std=c99 -Wall -Wextra -Werror -pedantic -ffp-contract=off
    return folder


def test_controller_object_has_no_mutable_state_and_only_libm_calls(exported: Path) -> None:
    obj = exported / "controller.o"
    subprocess.run(
        # freestanding: gcc may not fuse sin and cos into glibc's sincos, so the calls left are
        # the source's own
        [
            *STRICT,
            "-ffreestanding",
            "-c",
            "-o",
            str(obj),
            str(exported / "headmotion_controller.c"),
        ],
        check=True,
    )
    symbols = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
    kinds = [line.split() for line in symbols.splitlines()]
    # data (D/d) or bss (B/b): a writable global; the parameter sets are read-only (R/r)
    writable = [fields[-1] for fields in kinds if fields[-2] in "DdBb"]
    assert writable == []
    undefined = {fields[-1] for fields in kinds if fields[-2] == "U"}
    assert undefined <= LIBM, undefined - LIBM
    assert not {"malloc", "calloc", "realloc", "free"} & undefined
    source = (exported / "headmotion_controller.c").read_text()
    assert "while" not in source  # every loop is a for with a constant bound


@pytest.fixture(scope="module")
def comparisons(exported: Path, paper_config: Config) -> list[check.Comparison]:
    return check.verify(exported, paper_config, EXPORTED_MODES, CI_S)


def test_c_equals_numba_bit_for_bit_in_every_mode(comparisons: list[check.Comparison]) -> None:
    assert {c.mode for c in comparisons} == set(EXPORTED_MODES)
    for c in comparisons:
        assert c.samples > 0.99 * CI_S / 1e-3  # a few late samples are skipped, no more
        assert c.command_difference == 0.0, (c.mode, c.scenario)  # -ffp-contract=off
        assert c.state_difference == 0.0, (c.mode, c.scenario)
        assert not any(c.mismatched.values()), (c.mode, c.scenario, c.mismatched)


def test_the_conditions_reach_the_whole_procedure_and_every_fault(
    comparisons: list[check.Comparison],
) -> None:
    """The check means something only if the runs went through the code: every step of the
    procedure to DONE, the supervisor's safe states, and each fault kind's detecting alarm."""
    for mode in EXPORTED_MODES:
        runs = {c.scenario: c for c in comparisons if c.mode == mode}
        whole = runs["procedure"]
        assert steps.DONE in whole.steps_visited, mode
        assert {steps.SETTLE, steps.MYRINGOTOMY, steps.INSERTION, steps.WITHDRAW} <= set(
            whole.steps_visited
        )
        fault_runs = [c for name, c in runs.items() if name.startswith("faults-")]
        assert len(fault_runs) == -(-len(FAULT_KINDS) // check.FAULTS_PER_RUN)
        faulted = 0
        for fault_run in fault_runs:
            faulted |= fault_run.alarms_raised
        # issue 7's kinds raise their alarm at the default magnitudes; issue 16's slow ones
        # (gain, drift, encoder scale and drift) need not within a sixth of the run, so they
        # are injected and compared, not counted on to alarm
        for kind in NOMINAL_KINDS:
            assert faulted & sup.DETECTED_BY[kind], (mode, kind)
        modes = set(runs["faults-1"].modes_visited) | set(runs["faults-2"].modes_visited)
        assert {sup.ARMED, sup.HOLD, sup.RETRACT} <= modes, mode
        assert steps.FAILED in runs["faults-2"].steps_visited


def test_the_comparison_sees_a_difference(
    exported: Path, paper_config: Config, tmp_path: Path
) -> None:
    """Replayed with another mode's parameter set, the C must differ from the numba core: the
    check is not comparing a thing with itself."""
    scenario = check.scenarios(CI_S)[0]
    recording = check.record_scenario(paper_config, Mode.FORCE_DOB, scenario, 8.0)
    same = check.replay(exported, Mode.FORCE_DOB, recording, tmp_path, "same")
    other = check.replay(exported, Mode.FORCE, recording, tmp_path, "other")
    assert same.command_difference == 0.0
    assert other.command_difference > 1e-6


def test_hm_init_is_the_rest_state_the_python_builds(paper_config: Config) -> None:
    from headmotion.codegen.export import rest_state
    from headmotion.procedure.controller import ControllerArrays

    for mode in EXPORTED_MODES:
        _, initial, slope = rest_state(paper_config, mode)
        for position in (-4.0, -1.0, 0.3):
            built = ControllerArrays.build(paper_config, mode, position).state
            line = initial + position * slope
            np.testing.assert_allclose(line, built, rtol=1e-13, atol=1e-13)


def test_bad_config_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[supervisor]\nforce_trip_n = -1.0\n")
    assert_user_error(
        ["export-c", "--config", str(bad), "--out", str(tmp_path / "c")], capsys, "force_trip_n"
    )
    assert not (tmp_path / "c").exists()


def test_unwritable_folder_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert_user_error(["export-c", "--out", str(blocker / "c")], capsys, "cannot write")


def test_missing_compiler_is_one_line(
    exported: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert_user_error(["export-c", "--verify", str(exported)], capsys, "no C compiler")


def test_export_then_verify_from_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "c"
    code, printed, _ = run(["export-c", "--out", str(out), "--mode", "force+dob"], capsys)
    assert code == 0, printed
    assert "force+dob" in printed
    code, printed, _ = run(["export-c", "--verify", str(out), "--duration", "3", "--json"], capsys)
    assert code == 0
    assert '"equal": true' in printed
    assert '"largest_command_difference_v": 0.0' in printed
