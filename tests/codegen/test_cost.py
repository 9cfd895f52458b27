"""The worst-case operation count against counts done by hand, and the stack from gcc's call
graph; cppcheck on the exported C."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from numpy.typing import NDArray

from headmotion.codegen.cost import Cost, stack_use, worst_case_operations
from headmotion.codegen.export import EXPORTED_MODES, generate, rest_state, write_export
from headmotion.codegen.verify import make
from headmotion.compiled import bounded
from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.procedure.controller import controller_sample

LIMIT = 5


@njit(inline="always", error_model="numpy")
def scaled(p: NDArray[np.float64], s: NDArray[np.float64], at: int) -> float:
    return p[at] * s[at] + 1.0  # 1 mul, 1 add, 1 load (p[at] is known before the run)


@njit(error_model="numpy")
def block(p: NDArray[np.float64], s: NDArray[np.float64]) -> float:
    if p[0] == 0.0:  # decided by the parameters: no cost, and the rest never runs
        return 0.0
    total = 0.0
    for i in range(bounded(int(p[1]), LIMIT)):  # p[1] = 3 iterations
        total += s[i]  # 1 add, 1 load
    if s[4] > 0.5:  # 1 comparison, 1 load; then the dearer branch
        total = total * 2.0 - s[5]  # 2 arithmetic, 1 load
    else:
        total = -total  # 1 arithmetic
    s[6] = total  # 1 store
    return scaled(p, s, 2)


def test_counts_by_hand() -> None:
    p = np.array([1.0, 3.0, 0.0])
    cost = worst_case_operations(block, p)
    # the loop: 3 x (1 add + 1 load), plus its 3 index comparisons and increments
    loop = Cost(arithmetic=3 + 3, comparisons=3, loads=3)
    branch = Cost(arithmetic=2, comparisons=1, loads=2)
    tail = Cost(stores=1, arithmetic=2, loads=1)  # scaled: p[2] is known (0.0): s[2] is loaded
    assert cost == loop + branch + tail
    assert worst_case_operations(block, np.array([0.0, 3.0, 0.0])) == Cost()


def test_modes_cost_what_they_switch_on(paper_config: Config) -> None:
    """A mode switches blocks on through its parameters: the adaptive canceller's harmonics
    (sin and cos each) appear in its count only, and every mode runs the estimator."""
    counts = {
        m: worst_case_operations(controller_sample, rest_state(paper_config, m)[0])
        for m in EXPORTED_MODES
    }
    harmonics = paper_config.compensators.afc_harmonics
    # per harmonic a cos, a sin and the amplitude's sqrt
    extra = counts[Mode.FORCE_LEARNING].libm - counts[Mode.FORCE_DOB3_LEAD].libm
    assert extra == 3 * harmonics
    assert len({counts[m].libm for m in EXPORTED_MODES if m != Mode.FORCE_LEARNING}) == 1
    # the paper's DOB runs in mode force too (so a switch finds it settled): same arithmetic
    assert counts[Mode.FORCE].arithmetic == counts[Mode.FORCE_DOB].arithmetic


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_stack_from_the_call_graph(tmp_path: Path, paper_config: Config) -> None:
    write_export(generate(paper_config, (Mode.FORCE_DOB,)), tmp_path, paper_config)
    make(tmp_path, "stack-usage")
    use = stack_use(tmp_path / "headmotion_controller.ci")
    frames = {
        line.split("\t")[0].split(":")[-1]: int(line.split("\t")[1])
        for line in (tmp_path / "headmotion_controller.su").read_text().splitlines()
    }
    assert use.path[0] == "hm_step"
    assert use.bytes == sum(frames[name] for name in use.path)
    assert use.bytes >= frames["hm_step"] > 0
    assert set(use.libm) <= {"sqrt", "cos", "sin", "sincos", "exp", "fabs"}


CPPCHECK = shutil.which("cppcheck")
CPPCHECK_FLAGS = [
    "--std=c99",
    "--enable=warning,performance,portability",
    "--error-exitcode=1",
    "-q",
]
"""Every check but style (the generated C declares its locals at the top, zero-initialised,
which cppcheck's style checks would rather see in the innermost scope)."""


@pytest.mark.skipif(
    CPPCHECK is None and os.environ.get("HEADMOTION_REQUIRE_CPPCHECK") != "1",
    reason="cppcheck is not installed (.ci/run installs it)",
)
def test_cppcheck_finds_nothing(tmp_path: Path, paper_config: Config) -> None:
    assert CPPCHECK is not None, "HEADMOTION_REQUIRE_CPPCHECK=1 but cppcheck is not on PATH"
    write_export(generate(paper_config), tmp_path, paper_config)
    result = subprocess.run(
        [CPPCHECK, *CPPCHECK_FLAGS, *sorted(p.name for p in tmp_path.glob("*.c"))],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
