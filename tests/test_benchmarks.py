"""``benchmarks/run.py --quick --json`` runs end to end and its peers reproduce the kernel.

Nothing here is timed: rates depend on the machine and are only checked to be numbers. The
harness exits 1 and withholds every ratio when a peer does not reproduce the kernel, so a zero
exit status with ratios present means the equivalence check passed.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "run.py"
KEYS = {
    "single_steps_per_s",
    "batch_steps_per_s",
    "python_control_steps_per_s",
    "bdsim_steps_per_s",
    "dlsim_steps_per_s",
    "ratio_vs_python_control",
    "ratio_vs_bdsim",
    "controller_call_us_median",
    "floor_steps_per_s",
    "supervised_steps_per_s",
    "supervised_slowdown",
    "batch_per_thread_over_single",
}
HAS_BDSIM = importlib.util.find_spec("bdsim") is not None
# run the script as `python benchmarks/run.py` would, with `import bdsim` made to fail
WITHOUT_BDSIM = (
    "import runpy, sys; sys.modules['bdsim'] = None; sys.path.insert(0, sys.argv[1]); "
    "sys.argv = sys.argv[2:]; runpy.run_path(sys.argv[0], run_name='__main__')"
)


def run_quick(without_bdsim: bool) -> subprocess.CompletedProcess[str]:
    if without_bdsim:
        command = [sys.executable, "-c", WITHOUT_BDSIM, str(SCRIPT.parent), str(SCRIPT)]
    else:
        command = [sys.executable, str(SCRIPT)]
    return subprocess.run(
        [*command, "--quick", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
        check=False,
    )


@pytest.fixture(scope="module")
def quick_run() -> subprocess.CompletedProcess[str]:
    return run_quick(without_bdsim=False)


def parse(run: subprocess.CompletedProcess[str]) -> dict[str, float | None]:
    assert run.returncode == 0, run.stderr
    lines = run.stdout.strip().splitlines()
    assert len(lines) == 1, run.stdout
    result = json.loads(lines[0])
    assert set(result) == KEYS
    for key, value in result.items():
        assert value is None or isinstance(value, float), (key, value)
    return result


def test_quick_json_has_the_keys_and_the_equivalence_check_passed(quick_run) -> None:
    result = parse(quick_run)
    for key in KEYS - {"bdsim_steps_per_s", "ratio_vs_bdsim", "floor_steps_per_s"}:
        assert result[key] is not None, key
    if HAS_BDSIM:
        assert result["bdsim_steps_per_s"] is not None
        assert result["ratio_vs_bdsim"] is not None
    else:
        assert result["bdsim_steps_per_s"] is None
        assert result["ratio_vs_bdsim"] is None


def test_quick_run_without_bdsim_reports_null_for_it() -> None:
    if not HAS_BDSIM:
        pytest.skip("bdsim is not installed: the plain quick run already covers this")
    run = run_quick(without_bdsim=True)
    result = parse(run)
    assert result["bdsim_steps_per_s"] is None
    assert result["ratio_vs_bdsim"] is None
    assert result["ratio_vs_python_control"] is not None
    assert "bdsim is not installed" in run.stderr
