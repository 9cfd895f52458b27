"""The kernels of two checkouts, interleaved on one machine in one run: a refactor's cost.

Each round runs the same three workloads of :mod:`run` (``benchmarks/run.py``) in a fresh
process per checkout, the order alternating each round (A B, B A, ...), so both see the same
machine load on average:

* ``single``: ``run_scenario``, one force+dob scenario on the paper preset;
* ``batch``: ``run_batch`` on a batch of force+dob scenarios on all cores;
* ``supervised``: ``run_procedure``, one whole fault-free procedure.

Each checkout measures with its own ``benchmarks/run.py`` and its own ``src/``, so the two
may differ in their APIs. The ratio after/before of each round's rates is printed with the
median over rounds; a machine shared with other work makes single rounds noisy, the median
of ratios much less so. The numba caches of both checkouts should be warm (run each once
first): the first round's compile is not timed, but it slows the other process's round.

Usage::

    python benchmarks/before_after.py --before /path/to/old/checkout [--after .] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKLOAD = """
import json, sys
sys.path.insert(0, {benchmarks!r})
import run
from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.sim.scenario import build_scenario

config = load_config(preset="paper")
arrays = build_scenario(config, Mode.FORCE_DOB, run.HEAD_MOTION, run.SEED)
n_steps, window = run.window_steps(config, {seconds}, config.experiment.window_start_s)
single = run.time_kernel_single(arrays, n_steps, window, {repeats})
batch = run.time_kernel_batch(config, {batch}, n_steps, window, 1)
supervised = run.time_supervised(config, {repeats})
print(json.dumps({{"single": single.steps_per_s, "batch": batch.steps_per_s,
                   "supervised": supervised.steps_per_s}}))
"""
RATES = ("single", "batch", "supervised")


def measure(checkout: Path, seconds: float, batch: int, repeats: int) -> dict[str, float]:
    """One round of the three workloads in a fresh process on ``checkout``'s code."""
    code = WORKLOAD.format(
        benchmarks=str(checkout / "benchmarks"), seconds=seconds, batch=batch, repeats=repeats
    )
    env = dict(os.environ, PYTHONPATH=str(checkout / "src"))
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"{checkout}: the workload failed:\n{done.stderr[-2000:]}")
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, required=True, help="the old checkout")
    parser.add_argument("--after", type=Path, default=ROOT, help="the new checkout (this one)")
    parser.add_argument("--rounds", type=int, default=5, help="rounds, each A B or B A")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated s per scenario")
    parser.add_argument("--batch", type=int, default=64, help="scenarios in the batch")
    parser.add_argument("--repeats", type=int, default=3, help="repeats within a round")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds {args.rounds}: must be at least 1")
    ratios: dict[str, list[float]] = {name: [] for name in RATES}
    for i in range(args.rounds):
        order = [("before", args.before), ("after", args.after)]
        if i % 2:
            order.reverse()
        rates = {
            label: measure(path, args.seconds, args.batch, args.repeats) for label, path in order
        }
        for name in RATES:
            ratios[name].append(rates["after"][name] / rates["before"][name])
        line = "  ".join(f"{name} {ratios[name][-1]:.3f}" for name in RATES)
        print(f"round {i + 1}/{args.rounds} (after/before rate): {line}", flush=True)
    print("median after/before rate (1.00 = the same speed; above 1 = faster):")
    for name in RATES:
        values = ratios[name]
        spread = f"{min(values):.3f}-{max(values):.3f}"
        print(f"  {name:<11} {statistics.median(values):.3f}  (rounds: {spread})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
