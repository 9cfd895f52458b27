"""How often the whole procedure succeeds, force control only against force control + DOB.

Cases: the paper's six sine head motions, sines beyond them (``BEYOND``), and the default head
motion with a startle drawn while the tube is on the membrane. Each case runs ``runs``
procedures per mode with a random phase of the head motion and its own noise seed (and, for
the startle, its own draw as in the fault campaign). The success rate comes with a 95%
Wilson interval (:func:`headmotion.statistics.wilson`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.experiments.faults import draw_fault, fault_window
from headmotion.plant.faults import Fault
from headmotion.plant.head import HeadMotion, parse_head_motion, sine, with_phase
from headmotion.procedure.outcome import state_spans
from headmotion.sim.procedure import ProcedureScenario, run_procedures
from headmotion.statistics import wilson

BEYOND = ((0.3, 1.0), (0.3, 2.0), (0.4, 1.0), (0.5, 1.0), (0.5, 2.0))
"""Sines beyond the paper's range: (frequency Hz, amplitude mm)."""
MODES = (Mode.FORCE, Mode.FORCE_DOB)
STARTLE_CASE = "startle"


@dataclass(frozen=True)
class CaseResult:
    """One case in one mode."""

    case: str
    mode: str
    runs: int
    successes: int
    low: float
    high: float
    reasons: dict[str, int]
    max_true_force_n: float

    @property
    def rate(self) -> float:
        """The fraction of runs that succeeded."""
        return self.successes / self.runs if self.runs else math.nan

    def as_dict(self) -> dict[str, Any]:
        """The case as ``headmotion success-rate --json`` prints it."""
        return {
            "case": self.case,
            "mode": self.mode,
            "runs": self.runs,
            "successes": self.successes,
            "rate": self.rate,
            "ci95": [self.low, self.high],
            "reasons": self.reasons,
            "max_true_force_n": self.max_true_force_n,
        }


def case_name(frequency_hz: float, amplitude_mm: float) -> str:
    """``sine-0.2Hz-1.0mm``."""
    return f"sine-{frequency_hz:g}Hz-{amplitude_mm:.1f}mm"


def study_cases(config: Config) -> list[tuple[str, HeadMotion]]:
    """The sine cases: the paper's six, then those beyond."""
    cases: list[tuple[str, HeadMotion]] = [
        (case_name(f, a), sine(f, a)) for f, a in config.experiment.sine_cases
    ]
    cases += [(case_name(f, a), sine(f, a)) for f, a in BEYOND]
    return cases


def success_study(
    config: Config,
    runs: int,
    seed: int = 1,
    on_progress: Callable[[int, int], None] | None = None,
) -> list[CaseResult]:
    """Run every case in both modes, ``runs`` procedures each."""
    rng = np.random.default_rng(seed)
    cases = study_cases(config)
    default_motion = parse_head_motion(config.procedure.head_motion)
    total = (len(cases) + 1) * len(MODES) * runs
    done = 0
    results = []
    for mode in MODES:
        for name, motion in [*cases, (STARTLE_CASE, default_motion)]:
            seeds = rng.integers(1, 2**31 - 1, size=runs)
            phases = rng.uniform(0.0, 2.0 * math.pi, size=runs)
            motions = [with_phase(motion, float(p)) for p in phases]
            fault_lists: list[list[Fault]] = [[] for _ in range(runs)]
            if name == STARTLE_CASE:
                baseline = run_procedures(
                    config,
                    [
                        ProcedureScenario.build(config, mode, m, (), int(s))
                        for m, s in zip(motions, seeds, strict=True)
                    ],
                )
                for i, result in enumerate(baseline):
                    spans = state_spans(result.events, result.duration_s)
                    windows = [fault_window(spans, "startle", step) for step in ("b", "c", "d")]
                    present = [w for w in windows if w is not None]
                    if present:
                        window = present[int(rng.integers(len(present)))]
                        fault_lists[i] = [draw_fault(config, rng, "startle", window)]
            scenarios = [
                ProcedureScenario.build(config, mode, motions[i], fault_lists[i], int(seeds[i]))
                for i in range(runs)
            ]
            outcome = run_procedures(config, scenarios)
            successes = sum(r.success for r in outcome)
            low, high = wilson(successes, runs)
            reasons = Counter(r.reason for r in outcome if not r.success)
            results.append(
                CaseResult(
                    case=name,
                    mode=mode.label,
                    runs=runs,
                    successes=successes,
                    low=low,
                    high=high,
                    reasons=dict(reasons.most_common()),
                    max_true_force_n=max(r.max_true_force_n for r in outcome),
                )
            )
            done += runs
            if on_progress is not None:
                on_progress(done, total)
    return results


def study_markdown(results: list[CaseResult]) -> str:
    """The study as a Markdown table: one row per case, both modes side by side."""
    by_case: dict[str, dict[str, CaseResult]] = {}
    for result in results:
        by_case.setdefault(result.case, {})[result.mode] = result
    lines = [
        "| case | force only | 95% CI | force + DOB | 95% CI | most common failure, force only "
        "| most common failure, force + DOB |",
        "|---|---:|---|---:|---|---|---|",
    ]
    for case, modes in by_case.items():
        cells = []
        for mode in ("force", "force+dob"):
            r = modes[mode]
            cells.append(f"{r.successes}/{r.runs} ({100 * r.rate:.0f}%)")
            cells.append(f"{100 * r.low:.0f}-{100 * r.high:.0f}%")
        cells += [next(iter(modes[mode].reasons), "-") for mode in ("force", "force+dob")]
        lines.append(f"| {case} | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"
