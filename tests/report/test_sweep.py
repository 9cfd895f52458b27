"""summary.json against numpy and scipy on the same rows; the figures are written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from scipy.stats import binomtest

from headmotion.report.sweep import summarize, worst_cases, write_figures
from headmotion.sweep.plan import SweepPlan
from headmotion.sweep.run import InProcess, run_sweep
from tests.sweep.specs import SIMULATION, plan_of

REPORTED = (
    SIMULATION
    + """
[report]
worst = 4
heatmaps = [
  {x = "membrane.stiffness_ratio", y = "force_sensor.noise_std_n", metric = "rms_force_error_n", statistic = "max"},
  {x = "head.frequency_hz", y = "mode", metric = "success"},
]
"""
)


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[SweepPlan, pa.Table, Path]:
    out = tmp_path_factory.mktemp("out")
    plan = plan_of(out, REPORTED)
    return plan, run_sweep(plan, out, InProcess()).table, out


def test_success_rate_and_interval(swept) -> None:
    plan, table, _ = swept
    summary = summarize(plan, table)
    success = np.array(table.column("success").to_pylist())
    assert summary["scenarios"] == 24 and summary["successes"] == int(success.sum())
    assert 0 < summary["successes"] < 24
    interval = binomtest(int(success.sum()), 24).proportion_ci(0.95, method="wilson")
    assert summary["ci95"] == pytest.approx([interval.low, interval.high], rel=1e-12)
    by_mode = {entry["value"]: entry for entry in summary["by_value"]["mode"]}
    modes = np.array(table.column("mode").to_pylist())
    for mode, entry in by_mode.items():
        assert entry["successes"] == int(success[modes == mode].sum())
    assert len(summary["by_grid_point"]) == 12
    point = summary["by_grid_point"][3]
    chosen = np.array(table.column("grid_point").to_pylist()) == 3
    rms = np.array(table.column("rms_force_error_n").to_pylist())
    assert point["median"]["rms_force_error_n"] == np.median(rms[chosen])
    assert point["scenarios"] == 2


def test_quantiles_of_the_rms_force_error(swept) -> None:
    plan, table, _ = swept
    rms = np.array(table.column("rms_force_error_n").to_pylist())
    quantiles = summarize(plan, table)["rms_force_error_n"]
    assert quantiles["count"] == 24 and quantiles["non_finite"] == 0
    assert quantiles["q0.5"] == np.quantile(rms, 0.5)
    assert quantiles["q0.95"] == np.quantile(rms, 0.95)
    assert quantiles["max"] == rms.max()


def test_worst_cases_come_first(swept) -> None:
    plan, table, _ = swept
    worst = worst_cases(plan, table)
    assert len(worst) == 4
    rows = table.to_pylist()
    failures = sorted((r for r in rows if not r["success"]), key=lambda r: -r["rms_force_error_n"])
    expected = (
        failures + sorted((r for r in rows if r["success"]), key=lambda r: -r["rms_force_error_n"])
    )[:4]
    assert [w["scenario"] for w in worst] == [r["scenario"] for r in expected]
    assert set(worst[0]) >= {"seed", "mode", "membrane.stiffness_ratio", "rms_force_error_n"}


def test_figures(swept) -> None:
    plan, table, out = swept
    paths = write_figures(plan, table, out)
    names = [p.name for p in paths]
    assert names == [
        "heatmap-rms_force_error_n-membrane.stiffness_ratio-force_sensor.noise_std_n.png",
        "heatmap-success-head.frequency_hz-mode.png",
        "distributions.png",
    ]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    assert not list(out.glob(".*.tmp"))
