"""Scenarios per second of a 2000-scenario sweep, three ways, measured in one run.

The workload is a population study as ``headmotion sweep`` runs it: mode force+dob, the
``paper`` preset, 8 membrane stiffnesses (0.6-1.3 x P_fn) x 5 sine head motions (0.05-0.5 Hz,
±1 mm) x 50 noise seeds = 2000 scenarios of 20 s each (metrics over 5-20 s), in chunks of 64.

Measured:

1. the bare batched kernel: ``headmotion.sim.kernel.run_batch`` on all 2000 scenarios at once,
   all cores, with every array built before the clock starts (the ceiling);
2. in-process: ``headmotion.sweep.run.run_sweep`` with the ``InProcess`` executor, the whole
   call: building each chunk's scenarios, the batch, the chunk files and the assembled
   ``results.parquet``;
3. a Dask ``LocalCluster`` of 2 single-threaded worker processes on 127.0.0.1
   (``local_cluster(2)``), the whole ``run_sweep`` call; the cluster is started and its workers
   warmed up (kernels loaded) before the clock starts, and that start-up is reported apart.

The three take turns within each repeat, so a change of load on the shared machine falls on
all three. Before any ratio is printed, the sweep's rows must hold exactly the RMS force
errors the bare kernel computed for the same scenarios (same configs, head motions and
seeds); if not, the ratios are withheld and the exit status is 1. Rates are medians over
repeats, ratios medians of each repeat's ratios; the machine is shared, so read the ratios,
not the absolute numbers.

Targets (issue 10): in-process ≥ 80% of the bare ``run_batch`` rate; the LocalCluster ≥ 60%
of in-process.

Usage::

    python benchmarks/sweep.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np

from headmotion.layout import stack_batch
from headmotion.plant.head import parse_head_motion
from headmotion.sim import kernel
from headmotion.sim.scenario import ScenarioArrays, build_scenario, metrics_from_sums, window_steps
from headmotion.sweep.check import check_plan
from headmotion.sweep.plan import SweepPlan
from headmotion.sweep.run import InProcess, local_cluster, run_sweep

IN_PROCESS_TARGET = 0.8
"""In-process sweep rate / bare run_batch rate, at least (issue 10)."""
CLUSTER_TARGET = 0.6
"""LocalCluster sweep rate / in-process sweep rate, at least (issue 10)."""
CLUSTER_WORKERS = 2


@dataclass(frozen=True)
class Settings:
    """Size and repeats of one benchmark run."""

    samples: int  # noise seeds per grid point (40 grid points)
    duration_s: float
    window_start_s: float
    repeats: int


FULL = Settings(samples=50, duration_s=20.0, window_start_s=5.0, repeats=5)
QUICK = Settings(samples=1, duration_s=0.5, window_start_s=0.25, repeats=1)


def spec(settings: Settings) -> dict[str, Any]:
    """The sweep spec, as the TOML file would parse."""
    return {
        "sweep": {"samples": settings.samples, "seed": 1, "chunk_size": 64},
        "fixed": {
            "mode": "force+dob",
            "head_motion": "sine:{head.frequency_hz}:1",
            "experiment.duration_s": settings.duration_s,
            "experiment.window_start_s": settings.window_start_s,
        },
        "grid": {
            "membrane.stiffness_ratio": {"start": 0.6, "stop": 1.3, "num": 8},
            "head.frequency_hz": [0.05, 0.1, 0.2, 0.3, 0.5],
        },
    }


def plan_for(settings: Settings) -> SweepPlan:
    """The checked plan of the benchmark's sweep."""
    plan = SweepPlan.from_dict(spec(settings), "benchmark sweep spec")
    check_plan(plan)
    return plan


@dataclass(frozen=True)
class Rate:
    """Scenarios per second over repeats: the median and the spread (max - min)/median."""

    scenarios_per_s: float
    spread: float
    repeats: int

    @classmethod
    def from_times(cls, seconds: list[float], scenarios: int) -> Rate:
        """From wall times of repeated runs of ``scenarios`` scenarios."""
        rates = [scenarios / s for s in seconds]
        median = statistics.median(rates)
        return cls(median, (max(rates) - min(rates)) / median, len(rates))


def built_arrays(plan: SweepPlan) -> tuple[list[ScenarioArrays], int, int, float]:
    """Every scenario's kernel arrays, built with the simulator's own ``build_scenario``.

    Scenarios that differ only in their seed share one build, as the sweep shares them.
    Returns the arrays, the step count, the first window step and the control period.
    """
    built: dict[tuple[float, str], ScenarioArrays] = {}
    arrays = []
    config = plan.config(plan.scenario(0))
    for index in range(plan.n_scenarios):
        scenario = plan.scenario(index)
        config = plan.config(scenario)
        motion_spec = plan.head_motion_spec(scenario, config)
        key = (config.membrane.stiffness_ratio, motion_spec)
        if key not in built:
            built[key] = build_scenario(config, scenario.mode, parse_head_motion(motion_spec))
        arrays.append(built[key]._replace(seed=scenario.seed))
    experiment = config.experiment
    n_steps, first = window_steps(config, experiment.duration_s, experiment.window_start_s)
    return arrays, n_steps, first, config.simulation.control_period_s


class BareBatch:
    """The bare kernel on every scenario of the plan at once, the arrays built beforehand."""

    def __init__(self, plan: SweepPlan) -> None:
        arrays, self.n_steps, self.first, self.period = built_arrays(plan)
        self.stacked = stack_batch(arrays)
        self.sums = np.zeros((len(arrays), kernel.N_METRICS))
        self.mode = plan.scenario(0).mode
        self.run(10)  # load the cached machine code and start the thread pool

    def run(self, steps: int | None = None) -> float:
        """One call of ``run_batch`` on fresh states; returns its wall time."""
        steps = self.n_steps if steps is None else steps
        stacked = self.stacked
        fresh = stacked._replace(control_s=stacked.control_s.copy(), plant_s=stacked.plant_s.copy())
        start = time.perf_counter()
        kernel.run_batch(fresh, steps, min(self.first, steps - 1), self.sums)
        return time.perf_counter() - start

    def rms_force_errors(self) -> np.ndarray:
        """The RMS force error of each scenario in the last full run."""
        window = (self.first * self.period, self.n_steps * self.period)
        return np.array(
            [
                metrics_from_sums(row, self.mode, self.period, window).rms_force_error_n
                for row in self.sums
            ]
        )


def time_sweep(plan: SweepPlan, executor: Any) -> tuple[float, np.ndarray]:
    """One whole ``run_sweep`` call into a fresh directory: its wall time and RMS column."""
    with tempfile.TemporaryDirectory(prefix="headmotion-bench-sweep-") as out:
        start = time.perf_counter()
        run = run_sweep(plan, Path(out), executor)
        seconds = time.perf_counter() - start
        return seconds, np.asarray(run.table.column("rms_force_error_n").to_numpy())


def measure(settings: Settings) -> dict[str, Any]:
    """Everything, in one run, as plain data.

    The three ways take turns within each repeat (bare batch, in-process, cluster), so a
    change of load on the shared machine falls on all three; the ratios are medians of the
    ratios of each repeat.
    """
    started = time.perf_counter()
    plan = plan_for(settings)
    warm_up = plan_for(QUICK)
    with tempfile.TemporaryDirectory(prefix="headmotion-bench-sweep-") as out:
        run_sweep(warm_up, Path(out), InProcess())  # load the kernels here
    bare = BareBatch(plan)
    in_process = InProcess()
    times: dict[str, list[float]] = {"batch": [], "in_process": [], "cluster": []}
    identical = True
    cluster_start = time.perf_counter()
    with local_cluster(CLUSTER_WORKERS) as cluster:
        with tempfile.TemporaryDirectory(prefix="headmotion-bench-sweep-") as out:
            run_sweep(warm_up, Path(out), cluster)  # the workers import headmotion, load kernels
        cluster_ready_s = time.perf_counter() - cluster_start
        for _ in range(settings.repeats):
            times["batch"].append(bare.run())
            reference = bare.rms_force_errors()
            for name, executor in (("in_process", in_process), ("cluster", cluster)):
                seconds, rms = time_sweep(plan, executor)
                times[name].append(seconds)
                identical = identical and bool(np.array_equal(rms, reference))
    n = plan.n_scenarios
    return {
        "settings": settings,
        "scenarios": n,
        "steps_per_scenario": bare.n_steps,
        "threads": numba.get_num_threads(),
        "batch": Rate.from_times(times["batch"], n),
        "in_process": Rate.from_times(times["in_process"], n),
        "cluster": Rate.from_times(times["cluster"], n),
        # a longer time is a lower rate: rate ratio = inverse time ratio, repeat by repeat
        "in_process_over_batch": statistics.median(
            b / p for b, p in zip(times["batch"], times["in_process"], strict=True)
        ),
        "cluster_over_in_process": statistics.median(
            p / c for p, c in zip(times["in_process"], times["cluster"], strict=True)
        ),
        "cluster_ready_s": cluster_ready_s,
        "identical": identical,
        "seconds": time.perf_counter() - started,
    }


def summary(results: dict[str, Any]) -> dict[str, Any]:
    """The ``--json`` object; ratios are null when the rows did not match the kernel's."""
    batch = results["batch"].scenarios_per_s
    in_process = results["in_process"].scenarios_per_s
    cluster = results["cluster"].scenarios_per_s
    passed = results["identical"]
    return {
        "scenarios": results["scenarios"],
        "run_batch_scenarios_per_s": batch,
        "in_process_scenarios_per_s": in_process,
        "local_cluster_scenarios_per_s": cluster,
        "local_cluster_per_worker_scenarios_per_s": cluster / CLUSTER_WORKERS,
        "in_process_over_run_batch": results["in_process_over_batch"] if passed else None,
        "local_cluster_over_in_process": results["cluster_over_in_process"] if passed else None,
        "local_cluster_ready_s": results["cluster_ready_s"],
        "rows_identical": passed,
    }


def verdict(value: float | None, target: float) -> str:
    """PASS or FAIL against a minimum ratio."""
    if value is None:
        return "withheld"
    return "PASS" if value >= target else "FAIL"


def print_report(results: dict[str, Any], quick: bool) -> None:
    """The human-readable report."""
    settings: Settings = results["settings"]
    numbers = summary(results)
    print(
        f"headmotion sweep benchmark: {results['scenarios']} scenarios of "
        f"{settings.duration_s:g} s (force+dob, paper preset, 8 membranes x 5 sines x "
        f"{settings.samples} seeds), chunks of 64" + (" [--quick]" if quick else "")
    )
    print(
        f"  numba threads: {results['threads']}; median of {settings.repeats} repeats, "
        "the three ways in turn within each; ratios are medians of each repeat's ratios"
    )
    print()
    rows = [
        ("bare run_batch, all arrays prebuilt", results["batch"]),
        ("in-process sweep (run_sweep)", results["in_process"]),
        (f"LocalCluster, {CLUSTER_WORKERS} workers (run_sweep)", results["cluster"]),
    ]
    print("Scenarios per second")
    for label, rate in rows:
        print(
            f"  {label:<40} {rate.scenarios_per_s:10.1f}   spread {rate.spread:.0%}   "
            f"({rate.scenarios_per_s * results['steps_per_scenario']:.3g} scenario-steps/s)"
        )
    print(
        f"  LocalCluster start-up and warm-up (not in its rate): {results['cluster_ready_s']:.1f} s"
    )
    print()
    if not results["identical"]:
        print("Ratios withheld: the sweep's rows differ from the bare kernel's (see FAILED)")
        print("  rows identical to run_batch: FAILED")
    else:
        print("Rows identical to the bare kernel's RMS force errors: ok")
        ratio = numbers["in_process_over_run_batch"]
        print(
            f"  in-process / run_batch   {ratio:6.1%}   target ≥ {IN_PROCESS_TARGET:.0%}   "
            f"{verdict(ratio, IN_PROCESS_TARGET)}"
        )
        ratio = numbers["local_cluster_over_in_process"]
        print(
            f"  LocalCluster / in-process {ratio:6.1%}   target ≥ {CLUSTER_TARGET:.0%}   "
            f"{verdict(ratio, CLUSTER_TARGET)}"
        )
    print(
        f"  per worker core on the LocalCluster: "
        f"{numbers['local_cluster_per_worker_scenarios_per_s']:.1f} scenarios/s"
    )
    print(f"\nThis run took {results['seconds']:.0f} s.")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; exit status 1 when the sweep's rows differ from the kernel's."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="40 scenarios of 0.5 s, no repeats")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    args = parser.parse_args(argv)
    settings = QUICK if args.quick else FULL
    if args.json:
        # keep stdout for the JSON object alone, whatever the libraries print
        with contextlib.redirect_stdout(sys.stderr):
            results = measure(settings)
        print(json.dumps(summary(results)))
    else:
        results = measure(settings)
        print_report(results, args.quick)
    if not results["identical"]:
        print("the sweep's rows differ from the bare kernel's: ratios withheld", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # the LocalCluster's worker processes import this file again
    sys.exit(main())
