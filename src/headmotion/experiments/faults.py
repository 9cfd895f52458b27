"""The fault campaign: many procedures, each with one fault drawn at random, on all cores.

For each run the campaign draws a noise seed and a phase of the head motion, and first runs
the procedure without a fault (the *baseline*) to learn when each step (a)-(e) happens for
that run. It then draws:

* the fault kind, uniformly over :data:`~headmotion.config.FAULT_KINDS`;
* the step, uniformly over (a)-(e); a startle only while the tube is on the membrane
  (SETTLE to INSERTION), since out of contact it touches nothing;
* the time, uniformly within that step of the baseline;
* the magnitude, uniformly within the kind's ``[faults]`` range (whole samples for counts),
  with a random sign where the kind has one; a startle's rise time uniformly within
  ``startle_rise_s``, no shorter than keeps its peak speed ``pi A / (2 T)`` within
  ``startle_speed_fraction`` of the stage's top speed;

and runs the procedure again with that fault. Everything is a pure function of the campaign
seed, so a campaign is reproducible and does not depend on the number of threads.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from headmotion.config import FAULT_KINDS, Config
from headmotion.control.cascade import Mode
from headmotion.plant.faults import COUNT_KINDS, SIGNED_KINDS, Fault
from headmotion.plant.head import HeadMotion, parse_head_motion, with_phase
from headmotion.procedure.outcome import state_spans
from headmotion.sim.procedure import ProcedureScenario, run_procedures

STEP_STATES = {
    "a": ("STANDOFF", "SELF_TEST_FORCE", "SELF_TEST_ENCODER"),
    "b": ("APPROACH", "SETTLE"),
    "c": ("MYRINGOTOMY",),
    "d": ("INSERTION_DWELL", "INSERTION"),
    "e": ("RELEASE", "WITHDRAW"),
}
CONTACT_STATES = ("SETTLE", "MYRINGOTOMY", "INSERTION_DWELL", "INSERTION")
"""Where a startle is drawn: the tube on the membrane, compensation engaged."""
OUTCOMES = ("completed", "completed-criteria-broken", "HOLD", "RETRACT", "DISABLE")


@dataclass(frozen=True)
class CampaignRun:
    """One run of the campaign, as drawn, and what came of it."""

    run: int
    seed: int
    phase_rad: float
    kind: str
    step: str
    time_s: float
    magnitude: float
    rise_s: float
    observable: bool
    detected_s: float | None
    latency_samples: int | None
    budget_samples: int
    outcome: str
    success: bool
    reason: str
    max_true_force_n: float
    non_finite_commands: int
    out_of_range_commands: int

    @property
    def detected_in_budget(self) -> bool:
        """The first alarm for the fault came within its configured budget."""
        return self.latency_samples is not None and self.latency_samples <= self.budget_samples

    @property
    def undetected(self) -> bool:
        """The fault showed, and no alarm for it came within its budget."""
        return self.observable and not self.detected_in_budget


@dataclass
class CampaignResult:
    """Every run of a campaign and its summary."""

    runs: list[CampaignRun]
    baseline_successes: int
    force_limit_n: float
    wall_s: float
    mode: str
    seed: int

    def rows(self) -> dict[str, list[Any]]:
        """One column per field, one row per run (for Parquet)."""
        columns: dict[str, list[Any]] = {}
        for run in self.runs:
            for key, value in asdict(run).items():
                columns.setdefault(key, []).append(value)
            columns.setdefault("breach", []).append(run.max_true_force_n > self.force_limit_n)
            columns.setdefault("detected_in_budget", []).append(run.detected_in_budget)
        return columns

    def summary(self) -> dict[str, Any]:
        """The summary printed by ``headmotion faults --json``."""
        by_kind: dict[str, Any] = {}
        for kind in FAULT_KINDS:
            runs = [r for r in self.runs if r.kind == kind]
            if not runs:
                continue
            latencies = [r.latency_samples for r in runs if r.latency_samples is not None]
            outcomes = Counter(r.outcome for r in runs)
            by_kind[kind] = {
                "runs": len(runs),
                "latency_samples": {
                    "median": statistics.median(latencies) if latencies else None,
                    "max": max(latencies) if latencies else None,
                },
                "budget_samples": runs[0].budget_samples,
                "undetected": sum(r.undetected for r in runs),
                "unobservable": sum(not r.observable for r in runs),
                "outcomes": {name: outcomes[name] for name in OUTCOMES if outcomes[name]},
                "max_true_force_n": max(r.max_true_force_n for r in runs),
            }
        return {
            "runs": len(self.runs),
            "breaches": sum(r.max_true_force_n > self.force_limit_n for r in self.runs),
            "non_finite_commands": sum(r.non_finite_commands > 0 for r in self.runs),
            "out_of_range_commands": sum(r.out_of_range_commands > 0 for r in self.runs),
            "undetected": sum(r.undetected for r in self.runs),
            "unobservable": sum(not r.observable for r in self.runs),
            "wall_s": self.wall_s,
            "by_kind": by_kind,
            "force_limit_n": self.force_limit_n,
            "mode": self.mode,
            "seed": self.seed,
            "baseline_successes": self.baseline_successes,
        }


def fault_window(
    spans: dict[str, tuple[float, float]], kind: str, step: str
) -> tuple[float, float] | None:
    """The time window of ``step`` in a baseline run where ``kind`` may be drawn."""
    states = [s for s in STEP_STATES[step] if kind != "startle" or s in CONTACT_STATES]
    present = [spans[s] for s in states if s in spans]
    if not present:
        return None
    return min(a for a, _ in present), max(b for _, b in present)


def draw_fault(
    config: Config, rng: np.random.Generator, kind: str, window: tuple[float, float]
) -> Fault:
    """A fault of ``kind`` at a uniform time in ``window`` with a drawn magnitude."""
    low, high = config.faults.magnitude_range(kind)
    if kind in COUNT_KINDS:
        magnitude = float(rng.integers(round(low), round(high) + 1))
    else:
        magnitude = float(rng.uniform(low, high))
    if kind in SIGNED_KINDS and rng.random() < 0.5:
        magnitude = -magnitude
    rise = 0.0
    if kind == "startle":
        rise_low, rise_high = config.faults.startle_rise_s
        top = config.faults.startle_speed_fraction * config.stage.top_speed_mm_s
        shortest = math.pi * abs(magnitude) / (2.0 * top)
        if shortest > rise_high:  # too big to outrun in any allowed rise time: shrink it
            magnitude = math.copysign(2.0 * top * rise_high / math.pi, magnitude)
            shortest = rise_high
        rise = float(rng.uniform(max(rise_low, shortest), rise_high))
    time_s = float(rng.uniform(*window))
    return Fault(kind, time_s, magnitude, rise)


def run_campaign(
    config: Config,
    runs: int,
    seed: int = 1,
    mode: Mode = Mode.FORCE_DOB,
    head_motion: HeadMotion | None = None,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> CampaignResult:
    """Run ``runs`` procedures, each with one drawn fault, and summarise them.

    ``on_progress(phase, done, total)`` is called after each chunk, with phase ``baseline``
    or ``faults``.
    """
    started = time.perf_counter()
    motion = (
        head_motion if head_motion is not None else parse_head_motion(config.procedure.head_motion)
    )
    rng = np.random.default_rng(seed)
    seeds = rng.integers(1, 2**31 - 1, size=runs)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=runs)
    kinds = rng.choice(len(FAULT_KINDS), size=runs)
    step_draws = rng.random(size=runs)
    fault_rngs = [np.random.default_rng([seed, i]) for i in range(runs)]

    def progress(phase: str) -> Callable[[int], None]:
        return lambda done: on_progress(phase, done, runs) if on_progress else None

    motions = [with_phase(motion, float(p)) for p in phases]
    baseline = run_procedures(
        config,
        [
            ProcedureScenario.build(config, mode, m, (), int(s))
            for m, s in zip(motions, seeds, strict=True)
        ],
        on_chunk=progress("baseline"),
    )
    drawn: list[tuple[Fault, str]] = []
    for i in range(runs):
        kind = FAULT_KINDS[int(kinds[i])]
        spans = state_spans(baseline[i].events, baseline[i].duration_s)
        letters = [step for step in STEP_STATES if fault_window(spans, kind, step) is not None]
        step = letters[min(int(step_draws[i] * len(letters)), len(letters) - 1)]
        window = fault_window(spans, kind, step)
        assert window is not None
        drawn.append((draw_fault(config, fault_rngs[i], kind, window), step))
    scenarios = [
        ProcedureScenario.build(config, mode, motions[i], [drawn[i][0]], int(seeds[i]))
        for i in range(runs)
    ]
    results = run_procedures(config, scenarios, on_chunk=progress("faults"))
    budgets = config.faults.detection_budget_samples
    campaign_runs = []
    for i, result in enumerate(results):
        fault, step = drawn[i]
        detection = result.detections[0]
        if result.final_state == "DONE":
            outcome = "completed" if result.success else "completed-criteria-broken"
        else:
            outcome = result.final_state
        campaign_runs.append(
            CampaignRun(
                run=i,
                seed=int(seeds[i]),
                phase_rad=float(phases[i]),
                kind=fault.kind,
                step=step,
                time_s=fault.time_s,
                magnitude=fault.magnitude,
                rise_s=fault.rise_s,
                observable=detection.observable,
                detected_s=detection.detected_s,
                latency_samples=detection.latency_samples,
                budget_samples=budgets[fault.kind],
                outcome=outcome,
                success=result.success,
                reason=result.reason,
                max_true_force_n=result.max_true_force_n,
                non_finite_commands=result.non_finite_commands,
                out_of_range_commands=result.out_of_range_commands,
            )
        )
    return CampaignResult(
        runs=campaign_runs,
        baseline_successes=sum(r.success for r in baseline),
        force_limit_n=config.supervisor.force_limit_n,
        wall_s=time.perf_counter() - started,
        mode=mode.label,
        seed=seed,
    )
