"""``benchmarks/dashboard.py --changes 2 --json`` runs end to end and reports its numbers.

Nothing here is timed: the times depend on the machine and are only checked to be numbers.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "dashboard.py"
CHROMIUM = Path(os.environ.get("HEADMOTION_CHROMIUM", "/usr/bin/chromium"))


def test_the_dashboard_benchmark_runs() -> None:
    if not CHROMIUM.exists():
        if os.environ.get("HEADMOTION_REQUIRE_CHROMIUM") or os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing: .ci/run installs Debian's chromium")
        pytest.skip(f"{CHROMIUM} is missing: apt-get install chromium")
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--changes", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout)
    assert results["changes"] == 2
    assert set(results["browser_per_kind_s"]) == {"kp", "ki"}
    for key in ("browser_s", "compute_s", "ratio_browser_over_compute"):
        assert set(results[key]) == {"p50", "p90"}
        assert all(math.isfinite(v) and v > 0 for v in results[key].values())
    assert isinstance(results["pass"], bool) and results["target_s"] == 1.0
