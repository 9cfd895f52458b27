"""The headmotion kernel against peers on the same closed loop, measured in one run.

The workload is the paper's loop: mode force+dob, the ``paper`` preset (stick-slip friction,
Coulomb compensation, adaptive sliding mode, sensor noise and quantisation, one-sided contact),
a 0.1 Hz ±1 mm sine head motion, Ts = 1 ms with 10 plant sub-steps per control step. One
*control step* below always includes its 10 plant sub-steps.

Measured:

1. the kernel on one scenario (``headmotion.sim.kernel.run_scenario``), 60 s;
2. the kernel on a batch of 1024 scenarios on all cores (``run_batch``), in scenario-steps/s;
3. python-control (``benchmarks/peers/python_control_loop.py``), a short horizon extrapolated;
4. bdsim (``benchmarks/peers/bdsim_loop.py``), a short horizon extrapolated; null if missing;
5. ``scipy.signal.dlsim`` on the linear loop of the ``ideal`` preset (``peers/dlsim_loop.py``);
6. one ``CascadeController.step`` call from Python (the runtime path), median µs per call;
7. the procedure kernel (``headmotion.sim.procedure.run_procedure``: supervisor, procedure,
   cascade and plant) on one fault-free procedure, against (1).

Before any ratio is printed, (1), (3), (4) and (5) must produce the same trajectory on the
``ideal`` preset, and (3) and (4) the kernel's force-error RMS on the ``paper`` preset; if not,
the ratios are null and the exit status is 1. Rates are medians over repeats; the machine is
shared, so read the ratios, not the absolute numbers.

Usage::

    python benchmarks/run.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from typing import Any

import floor as floor_model
import numba
import numpy as np
from numpy.typing import NDArray
from peers import bdsim_loop
from peers.common import LoopSpec, Trajectory, noise_table
from peers.dlsim_loop import DlsimLoop
from peers.python_control_loop import PythonControlLoop

from headmotion.config import Config, load_config, with_overrides
from headmotion.control.cascade import CascadeController, Mode
from headmotion.layout import stack_batch
from headmotion.plant.head import HeadMotion, parse_head_motion, sine
from headmotion.sim import kernel
from headmotion.sim import procedure as procedure_kernel
from headmotion.sim.procedure import ProcedureScenario, step_limits
from headmotion.sim.scenario import ScenarioArrays, build_scenario, window_steps

HEAD_MOTION = sine(0.1, 1.0)
SEED = 1
# Ideal preset: the peers implement the same discrete loop, so only rounding separates them;
# 1e-9 N is 2.5e-8 of the 0.04 N preload and ~1e-6 of the force error.
FORCE_TOLERANCE_N = 1e-9
POSITION_TOLERANCE_MM = 1e-9
# Paper preset: one stick/slip decision flipped by rounding changes the path from there on, so
# the peers are held to the kernel's force-error RMS over the short horizon, not sample by sample.
RMS_TOLERANCE = 0.05

PYTHON_CONTROL = "python-control"
BDSIM = "bdsim"
DLSIM = "scipy dlsim"


@dataclass(frozen=True)
class Settings:
    """Horizons and repeats of one benchmark run."""

    kernel_duration_s: float  # one scenario, and dlsim
    batch_size: int
    batch_duration_s: float
    peer_duration_s: float  # python-control and bdsim (slow: extrapolated)
    check_duration_s: float  # the ideal-preset equivalence check
    fast_repeats: int
    slow_repeats: int
    controller_batches: int
    controller_batch_calls: int


FULL = Settings(
    kernel_duration_s=60.0,
    batch_size=1024,
    batch_duration_s=60.0,
    peer_duration_s=2.0,
    check_duration_s=3.0,
    fast_repeats=7,
    slow_repeats=3,
    controller_batches=200,
    controller_batch_calls=1000,
)
QUICK = Settings(
    kernel_duration_s=1.0,
    batch_size=8,
    batch_duration_s=1.0,
    peer_duration_s=0.05,
    check_duration_s=0.2,
    fast_repeats=1,
    slow_repeats=1,
    controller_batches=5,
    controller_batch_calls=200,
)


@dataclass(frozen=True)
class Rate:
    """Steps per second over repeats: the median and the spread (max - min)/median."""

    steps_per_s: float
    spread: float
    repeats: int
    steps: int

    @classmethod
    def from_times(cls, seconds: list[float], steps: int) -> Rate:
        rates = [steps / s for s in seconds]
        median = statistics.median(rates)
        return cls(median, (max(rates) - min(rates)) / median, len(rates), steps)


@dataclass(frozen=True)
class TrajectoryCheck:
    """A peer against the kernel on the ideal preset, sample by sample."""

    peer: str
    max_force_deviation_n: float
    max_position_deviation_mm: float

    @property
    def passed(self) -> bool:
        return (
            self.max_force_deviation_n <= FORCE_TOLERANCE_N
            and self.max_position_deviation_mm <= POSITION_TOLERANCE_MM
        )


@dataclass(frozen=True)
class RmsCheck:
    """A nonlinear peer against the kernel on the paper preset: the force-error RMS."""

    peer: str
    peer_rms_n: float
    kernel_rms_n: float
    max_force_deviation_n: float

    @property
    def relative_deviation(self) -> float:
        return abs(self.peer_rms_n - self.kernel_rms_n) / self.kernel_rms_n

    @property
    def passed(self) -> bool:
        return self.relative_deviation <= RMS_TOLERANCE


def control_steps(config: Config, duration_s: float) -> int:
    """Number of control steps in ``duration_s``."""
    return round(duration_s / config.simulation.control_period_s)


def kernel_trajectory(arrays: ScenarioArrays, n_steps: int) -> Trajectory:
    """The kernel's recorded position and measured force, one row per control step."""
    record = np.zeros((n_steps, kernel.N_RECORD))
    fresh = arrays._replace(control_s=arrays.control_s.copy(), plant_s=arrays.plant_s.copy())
    kernel.run_scenario(fresh, n_steps, 0, np.zeros(kernel.N_METRICS), record, 1)
    return Trajectory(
        position_mm=record[:, kernel.RECORD.x_mm].copy(),
        force_measured_n=record[:, kernel.RECORD.force_measured_n].copy(),
    )


def max_deviation(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """max |a - b|."""
    return float(np.max(np.abs(a - b)))


def check_ideal_preset(n_seconds: float) -> list[TrajectoryCheck]:
    """Kernel, python-control, bdsim and dlsim from the same equilibrium on the ideal preset."""
    config = load_config(preset="ideal")
    arrays = build_scenario(config, Mode.FORCE_DOB, HEAD_MOTION, SEED)
    n_steps = control_steps(config, n_seconds)
    reference = kernel_trajectory(arrays, n_steps)
    spec = LoopSpec.from_scenario(config, arrays)
    noise = noise_table(arrays.seed, n_steps)
    trajectories = {PYTHON_CONTROL: PythonControlLoop(spec).run(n_steps, noise)}
    if bdsim_loop.available():
        trajectories[BDSIM] = bdsim_loop.BdsimLoop(spec).run(n_steps, noise)
    linear = DlsimLoop(spec)
    trajectories[DLSIM] = linear.run(linear.inputs(n_steps))
    return [
        TrajectoryCheck(
            peer,
            max_deviation(trajectory.force_measured_n, reference.force_measured_n),
            max_deviation(trajectory.position_mm, reference.position_mm),
        )
        for peer, trajectory in trajectories.items()
    ]


def time_kernel_single(arrays: ScenarioArrays, n_steps: int, window: int, repeats: int) -> Rate:
    """``run_scenario`` on fresh copies of the state arrays, metrics only."""
    metrics = np.zeros(kernel.N_METRICS)
    no_record = np.zeros((0, kernel.N_RECORD))

    def once() -> float:
        fresh = arrays._replace(control_s=arrays.control_s.copy(), plant_s=arrays.plant_s.copy())
        start = time.perf_counter()
        kernel.run_scenario(fresh, n_steps, window, metrics, no_record, 1)
        return time.perf_counter() - start

    once()  # compile, or load the cached machine code
    return Rate.from_times([once() for _ in range(repeats)], n_steps)


def batch_inputs(config: Config, n: int) -> list[ScenarioArrays]:
    """``n`` force+dob scenarios: stiffness ratio 0.6-1.3, 0.05-0.2 Hz, 0.5-1 mm, own seeds."""
    ratios = [0.6 + 0.1 * i for i in range(8)]
    motions: list[HeadMotion] = [sine(f, a) for f in (0.05, 0.1, 0.2) for a in (0.5, 1.0)]
    configs = {r: with_overrides(config, {"membrane": {"stiffness_ratio": r}}) for r in ratios}
    built: dict[tuple[int, int], ScenarioArrays] = {}
    scenarios = []
    for i in range(n):
        key = (i % len(ratios), (i // len(ratios)) % len(motions))
        if key not in built:
            built[key] = build_scenario(
                configs[ratios[key[0]]], Mode.FORCE_DOB, motions[key[1]], SEED
            )
        scenarios.append(built[key])
    return scenarios


def time_kernel_batch(config: Config, n: int, n_steps: int, window: int, repeats: int) -> Rate:
    """``run_batch`` on ``n`` scenarios; the rate counts scenario-steps."""
    scenarios = batch_inputs(config, n)
    stacked = stack_batch([s._replace(seed=1000 + i) for i, s in enumerate(scenarios)])
    metrics = np.zeros((n, kernel.N_METRICS))

    def once(steps: int) -> float:
        fresh = stacked._replace(control_s=stacked.control_s.copy(), plant_s=stacked.plant_s.copy())
        start = time.perf_counter()
        kernel.run_batch(fresh, steps, min(window, steps - 1), metrics)
        return time.perf_counter() - start

    once(10)  # compile or load, and start the thread pool
    return Rate.from_times([once(n_steps) for _ in range(repeats)], n * n_steps)


def time_supervised(config: Config, repeats: int) -> Rate:
    """The procedure kernel (supervisor, procedure, cascade, plant) on one whole procedure."""
    motion = parse_head_motion(config.procedure.head_motion)
    max_steps, settle_steps = step_limits(config)

    def once() -> tuple[float, int]:
        scenario = ProcedureScenario.build(config, Mode.FORCE_DOB, motion, (), SEED)
        out = procedure_kernel.procedure_outputs(max_steps)
        start = time.perf_counter()
        scenario.run(max_steps, settle_steps, out)
        return time.perf_counter() - start, int(out.summary[procedure_kernel.SUMMARY.steps])

    _, steps = once()  # compile, or load the cached machine code
    return Rate.from_times([once()[0] for _ in range(repeats)], steps)


def time_peer(
    run: Callable[[int, NDArray[np.float64]], Trajectory],
    n_steps: int,
    noise: NDArray[np.float64],
    repeats: int,
) -> tuple[Rate, Trajectory]:
    """A peer's run over ``n_steps``, repeated; returns the rate and the last trajectory."""
    seconds = []
    trajectory = None
    for _ in range(repeats):
        start = time.perf_counter()
        trajectory = run(n_steps, noise)
        seconds.append(time.perf_counter() - start)
    assert trajectory is not None
    return Rate.from_times(seconds, n_steps), trajectory


def time_dlsim(loop: DlsimLoop, n_steps: int, repeats: int) -> Rate:
    """``scipy.signal.dlsim`` on the linear loop; the input table is built before timing."""
    inputs = loop.inputs(n_steps)
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        loop.run(inputs)
        seconds.append(time.perf_counter() - start)
    return Rate.from_times(seconds, n_steps)


def time_controller_call(
    config: Config, spec: LoopSpec, readings: Trajectory, batches: int, calls: int
) -> float:
    """Median over batches of the mean ``CascadeController.step`` time, µs."""
    controller = CascadeController(
        config, Mode.FORCE_DOB, position=spec.measured_position0_mm, force=spec.measured_force0_n
    )
    step = controller.step
    positions = readings.position_mm[:calls].tolist()
    forces = readings.force_measured_n[:calls].tolist()
    means = []
    for batch in range(batches + 1):
        start = time.perf_counter_ns()
        for position, force in zip(positions, forces, strict=True):
            step(position, force)
        if batch > 0:  # the first batch warms up
            means.append((time.perf_counter_ns() - start) / len(positions))
    return statistics.median(means) / 1000.0


def versions() -> dict[str, str | None]:
    """Versions of the packages measured."""
    names = {"numpy": "numpy", "numba": "numba", "scipy": "scipy", PYTHON_CONTROL: "control"}
    found: dict[str, str | None] = {label: version(name) for label, name in names.items()}
    found[BDSIM] = bdsim_loop.version()
    return found


def measure(settings: Settings) -> dict[str, Any]:
    """Everything, in one run; the harness's results as plain data."""
    started = time.perf_counter()
    ideal_checks = check_ideal_preset(settings.check_duration_s)

    config = load_config(preset="paper")
    arrays = build_scenario(config, Mode.FORCE_DOB, HEAD_MOTION, SEED)
    spec = LoopSpec.from_scenario(config, arrays)
    peer_steps = control_steps(config, settings.peer_duration_s)
    noise = noise_table(arrays.seed, peer_steps)
    reference = kernel_trajectory(arrays, max(peer_steps, settings.controller_batch_calls))
    kernel_rms = Trajectory(
        reference.position_mm[:peer_steps], reference.force_measured_n[:peer_steps]
    ).force_error_rms_n(spec.desired_force_n)

    peer_rates: dict[str, Rate | None] = {}
    rms_checks = []
    peers: dict[str, Callable[[], Any]] = {PYTHON_CONTROL: lambda: PythonControlLoop(spec)}
    if bdsim_loop.available():
        peers[BDSIM] = lambda: bdsim_loop.BdsimLoop(spec)
    else:
        peer_rates[BDSIM] = None
    for name, build in peers.items():
        rate, trajectory = time_peer(build().run, peer_steps, noise, settings.slow_repeats)
        peer_rates[name] = rate
        rms_checks.append(
            RmsCheck(
                name,
                trajectory.force_error_rms_n(spec.desired_force_n),
                kernel_rms,
                max_deviation(trajectory.force_measured_n, reference.force_measured_n[:peer_steps]),
            )
        )

    n_steps, window = window_steps(
        config, settings.kernel_duration_s, config.experiment.window_start_s
    )
    single = time_kernel_single(arrays, n_steps, window, settings.fast_repeats)
    batch_steps, batch_window = window_steps(
        config, settings.batch_duration_s, config.experiment.window_start_s
    )
    batch = time_kernel_batch(
        config, settings.batch_size, batch_steps, batch_window, settings.slow_repeats
    )
    supervised = time_supervised(config, settings.fast_repeats)

    ideal = load_config(preset="ideal")
    linear = DlsimLoop(
        LoopSpec.from_scenario(ideal, build_scenario(ideal, Mode.FORCE_DOB, HEAD_MOTION, SEED))
    )
    peer_rates[DLSIM] = time_dlsim(
        linear, control_steps(ideal, settings.kernel_duration_s), settings.fast_repeats
    )
    controller_us = time_controller_call(
        config, spec, reference, settings.controller_batches, settings.controller_batch_calls
    )
    floor = floor_model.estimate(
        floor_model.Costs.measure(200_000 if settings is QUICK else 2_000_000)
    )
    return {
        "settings": settings,
        "ideal_checks": ideal_checks,
        "rms_checks": rms_checks,
        "single": single,
        "batch": batch,
        "supervised": supervised,
        "peers": peer_rates,
        "peer_steps": peer_steps,
        "controller_us": controller_us,
        "floor": floor,
        "threads": numba.get_num_threads(),
        "seconds": time.perf_counter() - started,
    }


def checks_passed(results: dict[str, Any]) -> bool:
    """Whether every peer reproduced the kernel (ideal trajectory, paper RMS)."""
    checks = [*results["ideal_checks"], *results["rms_checks"]]
    return all(check.passed for check in checks)


def ratios(results: dict[str, Any]) -> dict[str, float | None]:
    """kernel (one scenario) / peer, or None for a missing peer or a failed check."""
    passed = checks_passed(results)
    single = results["single"].steps_per_s
    return {
        name: single / rate.steps_per_s if passed and rate is not None else None
        for name, rate in results["peers"].items()
    }


def summary(results: dict[str, Any]) -> dict[str, Any]:
    """The ``--json`` object."""
    peers = results["peers"]
    ratio = ratios(results)

    def steps_per_s(name: str) -> float | None:
        rate = peers.get(name)
        return None if rate is None else rate.steps_per_s

    return {
        "single_steps_per_s": results["single"].steps_per_s,
        "batch_steps_per_s": results["batch"].steps_per_s,
        "python_control_steps_per_s": steps_per_s(PYTHON_CONTROL),
        "bdsim_steps_per_s": steps_per_s(BDSIM),
        "dlsim_steps_per_s": steps_per_s(DLSIM),
        "ratio_vs_python_control": ratio.get(PYTHON_CONTROL),
        "ratio_vs_bdsim": ratio.get(BDSIM),
        "controller_call_us_median": results["controller_us"],
        "floor_steps_per_s": results["floor"].steps_per_s,
        "supervised_steps_per_s": results["supervised"].steps_per_s,
        "supervised_slowdown": results["single"].steps_per_s / results["supervised"].steps_per_s,
        "batch_per_thread_over_single": results["batch"].steps_per_s
        / results["threads"]
        / results["single"].steps_per_s,
    }


def print_report(results: dict[str, Any], quick: bool) -> None:
    """The human-readable report."""
    settings: Settings = results["settings"]
    found = versions()
    print(
        "headmotion benchmark: force+dob loop, paper preset, 0.1 Hz ±1 mm sine, Ts = 1 ms, "
        "10 plant sub-steps per control step" + (" [--quick: tiny horizons]" if quick else "")
    )
    print("  " + ", ".join(f"{name} {v or 'not installed'}" for name, v in found.items()))
    print(f"  numba threads: {results['threads']}")
    print()
    print(
        f"Same trajectory on the ideal preset ({settings.check_duration_s:g} s from the same "
        f"equilibrium; tolerance {FORCE_TOLERANCE_N:.0e} N, {POSITION_TOLERANCE_MM:.0e} mm)"
    )
    for check in results["ideal_checks"]:
        print(
            f"  {check.peer:<15} max |ΔF| {check.max_force_deviation_n:.1e} N   "
            f"max |Δx| {check.max_position_deviation_mm:.1e} mm   "
            f"{'ok' if check.passed else 'FAILED'}"
        )
    if not bdsim_loop.available():
        print(f"  {BDSIM:<15} not installed (pip install bdsim): not checked, reported as null")
    print()
    print(
        f"Force-error RMS on the paper preset over the peers' {settings.peer_duration_s:g} s "
        f"(same noise draws; tolerance {RMS_TOLERANCE:.0%} of the kernel's)"
    )
    for rms in results["rms_checks"]:
        print(
            f"  {rms.peer:<15} {rms.peer_rms_n * 1e3:.4f} mN vs kernel "
            f"{rms.kernel_rms_n * 1e3:.4f} mN (Δ {rms.relative_deviation:.1e}; "
            f"max |ΔF| {rms.max_force_deviation_n:.1e} N)   {'ok' if rms.passed else 'FAILED'}"
        )
    print()

    def rate_line(label: str, rate: Rate | None, note: str) -> None:
        if rate is None:
            print(f"  {label:<34} {'null':>12}   {note}")
            return
        print(
            f"  {label:<34} {rate.steps_per_s:12.4g}   median of {rate.repeats}, "
            f"spread {rate.spread:.0%}; {note}"
        )

    peers = results["peers"]
    print("Control steps per second (median of repeats; one step = 10 plant sub-steps)")
    rate_line(
        "kernel, one scenario", results["single"], f"{settings.kernel_duration_s:g} s per run"
    )
    rate_line(
        f"kernel, batch of {settings.batch_size} ({results['threads']} thr.)",
        results["batch"],
        f"scenario-steps/s, {settings.batch_duration_s:g} s per scenario",
    )
    speedup = results["batch"].steps_per_s / results["single"].steps_per_s
    per_thread = speedup / results["threads"]
    print(
        f"  {'':<34} {'':>12}   = {speedup:.2f}x one scenario on {results['threads']} threads "
        f"({per_thread:.2f}x per thread)"
    )
    rate_line(
        "supervised: whole procedure",
        results["supervised"],
        "supervisor + procedure + cascade + plant, fault-free",
    )
    slowdown = results["single"].steps_per_s / results["supervised"].steps_per_s
    print(f"  {'':<34} {'':>12}   = {slowdown:.2f}x the cost of an unsupervised step")
    peer_note = (
        f"{settings.peer_duration_s:g} s horizon ({results['peer_steps']} steps), "
        "extrapolated linearly"
    )
    rate_line(PYTHON_CONTROL, peers[PYTHON_CONTROL], peer_note)
    rate_line(BDSIM, peers[BDSIM], peer_note if peers[BDSIM] is not None else "bdsim not installed")
    rate_line(
        f"{DLSIM} (linear, ideal preset)",
        peers[DLSIM],
        f"{settings.kernel_duration_s:g} s per run",
    )
    print()
    ratio = ratios(results)
    if checks_passed(results):
        print("Ratio kernel (one scenario) / peer")
        for name, value in ratio.items():
            print(f"  vs {name:<15} {'null' if value is None else f'{value:,.0f}x'}")
    else:
        print("Ratios withheld: a peer does not reproduce the kernel (see FAILED above)")
    print()
    print(
        f"Runtime path: CascadeController.step from Python, median {results['controller_us']:.2f}"
        f" µs per call ({settings.controller_batches} batches of "
        f"{settings.controller_batch_calls} calls)"
    )
    floor = results["floor"]
    print("Floor of one control step on one core (benchmarks/floor.py, see benchmarks/README.md)")
    for line in floor_model.describe(floor):
        print(line)
    print(
        f"  measured one scenario: {results['single'].steps_per_s / floor.steps_per_s:.0%} of "
        f"the floor; batch: {results['batch'].steps_per_s / floor.steps_per_s:.0%} of one core's "
        f"floor on {results['threads']} threads"
    )
    print(f"\nThis run took {results['seconds']:.0f} s.")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; exit status 1 when the equivalence check fails."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="tiny horizons, batch of 8, no repeats"
    )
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
    if not bdsim_loop.available():
        print(
            "bdsim is not installed: bdsim_steps_per_s and ratio_vs_bdsim are null", file=sys.stderr
        )
    if not checks_passed(results):
        print("equivalence check FAILED: ratios withheld", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
