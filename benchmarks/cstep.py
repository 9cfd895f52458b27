"""The exported C controller's step against the numba core's, on the same inputs, in one run.

For each mode: the numba core records 60 s of a whole procedure on the paper preset
(``export-c --verify``'s ``procedure`` condition); then, on those inputs,

* ``hm_bench`` times every ``hm_step`` (``CLOCK_MONOTONIC`` around each call; the clock's own
  cost is printed beside it, not subtracted);
* Python times every numba call as the Python runtime makes it (``write_sample`` then
  ``controller_sample`` on the controller's vectors, ``time.perf_counter_ns`` around both);
* a compiled numba loop over the same inputs gives the numba core's mean step without the
  call from Python (a mean only: there is no clock inside the compiled loop).

Medians and p99 per step. Both sides start from the same rest state, and the C's commands
are checked equal to the numba core's before anything is printed.

    python benchmarks/cstep.py [--duration 60] [--mode force+dob ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.codegen import verify as check
from headmotion.codegen.export import EXPORTED_MODES, generate, rest_state, write_export
from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.procedure.controller import controller_sample, write_sample


@njit(cache=True, error_model="numpy")
def numba_loop(
    p: NDArray[np.float64], s: NDArray[np.float64], inputs: NDArray[np.float64]
) -> float:
    """All the recorded samples through the numba core, compiled (the sum of the commands)."""
    total = 0.0
    for k in range(inputs.shape[0]):
        row = inputs[k]
        write_sample(s, row[0], row[1], row[2] != 0.0, row[3] != 0.0, row[4], row[5], int(row[6]))
        total += controller_sample(p, s)
    return total


def stats(ns: NDArray[np.float64]) -> dict[str, float]:
    """Median, p99 and max of per-step times, µs."""
    us = np.asarray(ns, dtype=np.float64) / 1e3
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


def measure(duration_s: float, modes: tuple[Mode, ...]) -> dict[str, Any]:
    """Time the C and the numba step per mode (see the module's docstring)."""
    config = load_config(preset="paper")
    work = Path(tempfile.mkdtemp(prefix="hm-cstep-"))
    write_export(generate(config, modes), work, config)
    check.make(work, "hm_bench")
    check.build(work)
    scenario = check.scenarios(duration_s)[0]
    results: dict[str, Any] = {
        "duration_s": duration_s,
        "loadavg_before": os.getloadavg(),
        "modes": {},
    }
    for mode in modes:
        recording = check.record_scenario(config, mode, scenario, duration_s)
        comparison = check.replay(work, mode, recording, work, "bench")
        if not comparison.equal:
            raise SystemExit(f"{mode.label}: the C differs from the numba core; no timing")
        inputs_path = work / "bench-inputs.csv"
        check.write_inputs(inputs_path, recording.inputs)
        times_path = work / "times.bin"
        where = ["--mode", str(int(mode)), "--position", repr(recording.position)]
        clock = subprocess.run(
            [str(work / "hm_bench"), str(inputs_path), str(times_path), *where],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        c_ns = np.fromfile(times_path, dtype=np.int64).astype(np.float64)
        params, initial, slope = rest_state(config, mode)
        inputs = recording.inputs
        s = initial + recording.position * slope
        numba_loop(params, s.copy(), inputs[:10])  # compile (or load) first
        python_ns = np.empty(inputs.shape[0])
        for _ in range(2):  # the second pass is timed (the first warms the caches)
            s = initial + recording.position * slope
            for k in range(inputs.shape[0]):
                row = inputs[k]
                start = time.perf_counter_ns()
                write_sample(
                    s, row[0], row[1], row[2] != 0.0, row[3] != 0.0, row[4], row[5], int(row[6])
                )
                controller_sample(params, s)
                python_ns[k] = time.perf_counter_ns() - start
        loop_s = []
        for _ in range(3):
            s = initial + recording.position * slope
            start = time.perf_counter_ns()
            numba_loop(params, s, inputs)
            loop_s.append((time.perf_counter_ns() - start) / inputs.shape[0])
        c_stats = stats(c_ns)
        py_stats = stats(python_ns)
        results["modes"][mode.label] = {
            "steps": int(inputs.shape[0]),
            "c": c_stats,
            "c_mean_us": float(c_ns.mean() / 1e3),
            "clock_read_ns": float(clock),
            "numba_from_python": py_stats,
            "numba_compiled_loop_mean_us": float(min(loop_s) / 1e3),
            "ratio_median": py_stats["median_us"] / c_stats["median_us"],
            "ratio_p99": py_stats["p99_us"] / c_stats["p99_us"],
        }
    results["loadavg_after"] = os.getloadavg()
    return results


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="s of procedure per mode")
    parser.add_argument("--mode", action="append", help="a mode label (default: every mode)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    args = parser.parse_args(argv)
    modes = tuple(Mode.parse(m) for m in args.mode) if args.mode else EXPORTED_MODES
    results = measure(args.duration, modes)
    if args.json:
        print(json.dumps(results))
        return 0
    print(
        f"one step, {args.duration:g} s of the paper preset's procedure per mode "
        f"(load {results['loadavg_before'][0]:.1f} before, {results['loadavg_after'][0]:.1f} "
        "after); µs"
    )
    print(
        f"{'mode':22s} {'C median':>9s} {'C p99':>7s} {'numba call median':>18s} "
        f"{'p99':>6s} {'ratio med/p99':>14s} {'numba loop mean':>16s} {'C mean':>7s}"
    )
    for label, r in results["modes"].items():
        print(
            f"{label:22s} {r['c']['median_us']:9.3f} {r['c']['p99_us']:7.3f} "
            f"{r['numba_from_python']['median_us']:18.3f} {r['numba_from_python']['p99_us']:6.2f} "
            f"{r['ratio_median']:6.1f}/{r['ratio_p99']:<6.1f} "
            f"{r['numba_compiled_loop_mean_us']:16.3f} {r['c_mean_us']:7.3f}"
        )
    clock = next(iter(results["modes"].values()))["clock_read_ns"]
    print(f"(the C times include one clock read, {clock:.0f} ns median)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
