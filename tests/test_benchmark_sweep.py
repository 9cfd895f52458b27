"""``benchmarks/sweep.py --quick --json`` runs end to end, LocalCluster included.

Nothing here is timed: rates depend on the machine and are only checked to be positive
numbers. The script exits 1 and withholds the ratios when the sweep's rows differ from the
bare kernel's, so a zero exit status with ratios present means that check passed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "sweep.py"
RATES = {
    "run_batch_scenarios_per_s",
    "in_process_scenarios_per_s",
    "local_cluster_scenarios_per_s",
    "local_cluster_per_worker_scenarios_per_s",
    "in_process_over_run_batch",
    "local_cluster_over_in_process",
    "local_cluster_ready_s",
}


def test_quick_json_has_every_rate_and_the_rows_matched_the_kernel() -> None:
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--json"],
        capture_output=True,
        text=True,
        timeout=300,  # about 10 s; the bound only stops a hung cluster
        cwd=ROOT,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    lines = run.stdout.strip().splitlines()
    assert len(lines) == 1, run.stdout
    result = json.loads(lines[0])
    assert set(result) == RATES | {"scenarios", "rows_identical"}
    assert result["scenarios"] == 40 and result["rows_identical"] is True
    for key in RATES:
        assert isinstance(result[key], float) and result[key] > 0.0, (key, result[key])
