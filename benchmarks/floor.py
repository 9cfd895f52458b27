"""The floor of one control step: how fast this loop could be stepped on one core of this machine.

One control step of the benchmark workload (``paper`` preset, force+dob, a sliding stage, a
second-order membrane, one head-motion sine, 10 plant sub-steps) is counted by hand from
``headmotion.sim.kernel.run_scenario`` and the blocks it inlines (see benchmarks/README.md for
the table), then priced with costs measured on this machine in the same run:

* the **throughput floor**: every floating-point operation, load and transcendental call at the
  machine's rate for independent work (the code is perfectly scheduled and nothing waits);
* the **latency floor**: the dependent chain that no scheduling can shorten: the controller
  (readings -> DOB -> PIDF -> motion controller -> command), then the stage sub-steps one after
  another (each needs the previous velocity), then the fused membrane update that gives the next
  step's contact force.

The floor is the larger of the two. Both are lower bounds for scalar code; SIMD across scenarios
(a batch) could divide the throughput floor by the vector width, but not the latency floor of a
single scenario.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

SUBSTEPS = 10

# Operation inventory of one control step (see benchmarks/README.md for the derivation).
# Floating-point operations: add, sub, mul, min/max, compare, abs, floor (numba does not fuse
# multiply-adds without fastmath, so a*b + c counts as two).
FP_OPERATIONS = {
    "time and loop control": 4,
    "contact force: indentation, load, C z, clipping": 11,
    "noise: two uniforms, Box-Muller radius and angle (force channel)": 10,
    "force sensor and encoder: bias, noise, quantisation": 16,
    "DOB: DF2T filters of order 2 and 3, difference": 23,
    "force PIDF: error, integral, filtered derivative, output, anti-windup": 18,
    "motion controller: PID, velocity estimate, Coulomb term, sliding mode, limits": 47,
    "window metrics": 17,
    "stage sub-steps: clip, friction, drive, velocity, position, stick and travel": 26 * SUBSTEPS,
    "sub-step time, head rotation, sub-step load": 17 * SUBSTEPS,
    "fused membrane update: Phi^N z + G loads (order 2)": 2 * 2 * (2 + SUBSTEPS),
}
# Loads from memory (parameters and states): the compiler cannot keep parameters in registers
# across iterations because the state arrays might alias them.
LOADS = {
    "stage parameters per sub-step": 13 * SUBSTEPS,
    "head-motion parameters and phasors per sub-step": 7 * SUBSTEPS,
    "membrane update: Phi, G, loads, states": 4 + 2 * SUBSTEPS + SUBSTEPS + 2,
    "controller parameters and states": 75,
    "sensors, contact force, head phase": 20,
}
# Box-Muller for the force channel (the head phasors are re-computed only every 1000 steps)
TRANSCENDENTAL_CALLS = {"cos": 1, "log": 1, "sqrt": 1}
INTEGER_OPERATIONS = 40  # four SplitMix64 finalisers and the counter arithmetic
# The dependent chain, in floating-point operations one after another.
CRITICAL_PATH = {
    "controller: reading -> DOB -> PIDF -> motion controller -> limited command": 31,
    "stage sub-steps (velocity -> friction -> drive -> next velocity)": 10 * SUBSTEPS,
    "last sub-step load -> fused membrane row (serial sum) -> contact force": 2
    + (2 + SUBSTEPS)
    + 5,
}


@njit(cache=True)
def _dependent_chain(n: int, a: float, b: float) -> float:
    x = 1.0
    for _ in range(n):
        x = x * a + b  # two dependent operations per iteration
    return x


@njit(cache=True)
def _independent_chains(n: int, a: float, b: float) -> float:
    x0 = x1 = x2 = x3 = x4 = x5 = x6 = x7 = 1.0
    for _ in range(n):  # 16 operations per iteration in 8 independent chains
        x0 = x0 * a + b
        x1 = x1 * a + b
        x2 = x2 * a + b
        x3 = x3 * a + b
        x4 = x4 * a + b
        x5 = x5 * a + b
        x6 = x6 * a + b
        x7 = x7 * a + b
    return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7


@njit(cache=True)
def _loads(values: np.ndarray, n: int) -> float:
    # eight independent loads per iteration from an L1-resident array (values has 64 entries)
    t0 = t1 = t2 = t3 = t4 = t5 = t6 = t7 = 0.0
    for _ in range(n // 8):
        for j in range(0, 64, 8):
            t0 += values[j]
            t1 += values[j + 1]
            t2 += values[j + 2]
            t3 += values[j + 3]
            t4 += values[j + 4]
            t5 += values[j + 5]
            t6 += values[j + 6]
            t7 += values[j + 7]
    return t0 + t1 + t2 + t3 + t4 + t5 + t6 + t7


@njit(cache=True)
def _sin(n: int) -> float:
    total = 0.0
    for i in range(n):
        total += math.sin(1e-3 * i)
    return total


@njit(cache=True)
def _cos(n: int) -> float:
    total = 0.0
    for i in range(n):
        total += math.cos(1e-3 * i)
    return total


@njit(cache=True)
def _log(n: int) -> float:
    total = 0.0
    for i in range(n):
        total += math.log(1.0 + 1e-3 * i)
    return total


@njit(cache=True)
def _sqrt(n: int) -> float:
    total = 0.0
    for i in range(n):
        total += math.sqrt(1.0 + 1e-3 * i)
    return total


def _seconds_per(
    run: Callable[[int], float], n: int, per_iteration: int, repeats: int = 7
) -> float:
    run(1000)  # compile or load from the cache
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run(n)
        times.append(time.perf_counter() - start)
    return statistics.median(times) / (n * per_iteration)


@dataclass(frozen=True)
class Costs:
    """Measured costs on this machine, seconds each."""

    dependent_operation: float
    independent_operation: float
    load: float
    transcendental: dict[str, float]

    @classmethod
    def measure(cls, n: int = 2_000_000) -> Costs:
        values = np.arange(64, dtype=np.float64)
        transcendental = {
            "sin": _seconds_per(_sin, n, 1),
            "cos": _seconds_per(_cos, n, 1),
            "log": _seconds_per(_log, n, 1),
            "sqrt": _seconds_per(_sqrt, n, 1),
        }
        return cls(
            dependent_operation=_seconds_per(lambda k: _dependent_chain(k, 0.999, 1e-3), n, 2),
            independent_operation=_seconds_per(
                lambda k: _independent_chains(k, 0.999, 1e-3), n, 16
            ),
            load=_seconds_per(lambda k: _loads(values, k), n, 8),  # 8 n loads
            transcendental=transcendental,
        )


@dataclass(frozen=True)
class Floor:
    """The two floors of one control step and the binding one, in seconds."""

    throughput_s: float
    latency_s: float
    costs: Costs

    @property
    def step_s(self) -> float:
        """The floor: the larger of the two."""
        return max(self.throughput_s, self.latency_s)

    @property
    def steps_per_s(self) -> float:
        """Control steps per second at the floor."""
        return 1.0 / self.step_s


def estimate(costs: Costs | None = None) -> Floor:
    """Price the operation inventory with measured costs."""
    costs = costs or Costs.measure()
    arithmetic = sum(FP_OPERATIONS.values()) * costs.independent_operation
    memory = sum(LOADS.values()) * costs.load
    calls = sum(count * costs.transcendental[name] for name, count in TRANSCENDENTAL_CALLS.items())
    # integer ALUs run beside the floating-point pipes; their share is small, priced like FP ops
    integer = INTEGER_OPERATIONS * costs.independent_operation
    throughput = max(arithmetic, memory) + calls + integer
    latency = sum(CRITICAL_PATH.values()) * costs.dependent_operation
    return Floor(throughput_s=throughput, latency_s=latency, costs=costs)


def describe(floor: Floor) -> list[str]:
    """Lines for the benchmark report."""
    c = floor.costs
    return [
        f"  measured: dependent FP op {c.dependent_operation * 1e9:.2f} ns, independent FP op "
        f"{c.independent_operation * 1e9:.3f} ns, L1 load {c.load * 1e9:.3f} ns, "
        + ", ".join(f"{name} {t * 1e9:.1f} ns" for name, t in c.transcendental.items()),
        f"  per control step: {sum(FP_OPERATIONS.values())} FP ops, {sum(LOADS.values())} loads, "
        f"{sum(TRANSCENDENTAL_CALLS.values())} transcendental calls, "
        f"{sum(CRITICAL_PATH.values())} FP ops on the dependent chain",
        f"  throughput floor {floor.throughput_s * 1e9:.0f} ns/step, latency floor "
        f"{floor.latency_s * 1e9:.0f} ns/step -> floor {floor.steps_per_s:.3g} steps/s",
    ]
