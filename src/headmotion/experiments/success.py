"""How often the whole procedure succeeds, in every compensation mode, across the envelope.

Cases (:func:`default_cases`): the paper's six sine head motions, sines beyond them
(``BEYOND``), the physiological presets ``calm``, ``deep`` and ``swallow``, and the default
head motion with a startle drawn while the tube is on the membrane; any head-motion spec (a
CSV file included) adds a case. Each case runs ``runs`` procedures per mode. The runs of one
case share their random phases of the head motion and their noise seeds across the modes
(common random numbers: the modes meet the same patients), drawn from a stream keyed by the
study's seed and the case's name, so a case's numbers do not depend on which other cases or
modes are selected. The startle is drawn per mode and run, as in the fault campaign, inside
the steps that mode's own baseline run spent in contact. The success rate comes with a 95%
Wilson interval (:func:`headmotion.statistics.wilson`).

A case's **best mode** is the one with the most successes, then the highest Wilson lower
bound. The **recommended mode** (:func:`recommended_mode`) is, among the modes robustly stable
for a membrane from 0.5 to 2 times P_fn (:func:`headmotion.experiments.compare.robust_stability`,
when given), the mode never below the paper's force+DOB beyond its 95% interval in any case,
with the most successes over all cases.
"""

from __future__ import annotations

import math
import zlib
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.experiments.faults import draw_fault, fault_window
from headmotion.plant.faults import Fault
from headmotion.plant.head import HeadMotion, parse_head_motion, sine, with_phase
from headmotion.procedure.outcome import state_spans
from headmotion.sim.procedure import ProcedureScenario, run_procedures
from headmotion.statistics import wilson

BEYOND = ((0.3, 1.0), (0.3, 2.0), (0.4, 1.0), (0.5, 1.0), (0.5, 2.0))
"""Sines beyond the paper's range: (frequency Hz, amplitude mm)."""
PHYSIOLOGICAL = ("physio:calm", "physio:deep", "physio:swallow")
"""The physiological head-motion presets of :mod:`headmotion.plant.head`."""
MODES = tuple(m for m in Mode if m != Mode.NONE)
"""Every mode that holds a contact force: the study's default."""
REFERENCE_MODE = Mode.FORCE_DOB
"""The paper's scheme, the reference of :func:`recommended_mode`."""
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


def default_cases(config: Config) -> list[tuple[str, HeadMotion]]:
    """Every default case: the sines, the physiological presets and the startle.

    Parameters
    ----------
    config
        The configuration (the paper's sine cases and ``procedure.head_motion``, the
        startle case's motion).

    Returns
    -------
    list
        ``(name, head motion)`` pairs, the startle last.
    """
    cases = study_cases(config)
    cases += [(spec, parse_head_motion(spec)) for spec in PHYSIOLOGICAL]
    cases.append((STARTLE_CASE, parse_head_motion(config.procedure.head_motion)))
    return cases


def select_cases(
    config: Config, names: Sequence[str] | None = None, extra_specs: Sequence[str] = ()
) -> list[tuple[str, HeadMotion]]:
    """The study's cases: ``names`` of the default ones (all when ``None``), then one case per
    head-motion spec of ``extra_specs``, named by its spec.

    Parameters
    ----------
    config
        The configuration.
    names
        Default cases to keep, by name; ``None`` keeps all of them and ``[]`` none.
    extra_specs
        Head-motion specs (``--head-motion``), CSV files included.

    Returns
    -------
    list
        ``(name, head motion)`` pairs.

    Raises
    ------
    UserError
        For an unknown case name, a repeated one, or a bad head-motion spec.
    """
    defaults = default_cases(config)
    by_name = dict(defaults)
    if names is None:
        selected = defaults
    else:
        unknown = [name for name in names if name not in by_name]
        if unknown:
            raise UserError(f"--cases {unknown[0]!r}: unknown case (allowed: {', '.join(by_name)})")
        selected = [(name, by_name[name]) for name in dict.fromkeys(names)]
    taken = {name for name, _ in selected}
    for spec in extra_specs:
        if spec in taken:
            raise UserError(f"--head-motion {spec!r}: this case is already in the study")
        selected.append((spec, parse_head_motion(spec)))
        taken.add(spec)
    return selected


def _case_stream(seed: int, case: str, *keys: int) -> np.random.Generator:
    """A random stream for one case (and mode), independent of the other cases selected."""
    return np.random.default_rng([seed, zlib.crc32(case.encode()), *keys])


def success_study(
    config: Config,
    runs: int,
    seed: int = 1,
    on_progress: Callable[[int, int], None] | None = None,
    modes: Sequence[Mode] = MODES,
    cases: Sequence[tuple[str, HeadMotion]] | None = None,
) -> list[CaseResult]:
    """Run every case in every mode, ``runs`` procedures each.

    Parameters
    ----------
    config
        The configuration.
    runs
        Procedures per case and mode.
    seed
        The study's seed.
    on_progress
        Called with (procedures done, procedures in all) after each case and mode.
    modes
        The modes to compare.
    cases
        ``(name, head motion)`` pairs (:func:`select_cases`); the default cases when ``None``.
        A case named :data:`STARTLE_CASE` gets a startle in contact in every run.

    Returns
    -------
    list of CaseResult
        One per case and mode, case by case.
    """
    chosen = default_cases(config) if cases is None else list(cases)
    total = len(chosen) * len(modes) * runs
    done = 0
    results = []
    for name, motion in chosen:
        shared = _case_stream(seed, name)
        seeds = shared.integers(1, 2**31 - 1, size=runs)
        phases = shared.uniform(0.0, 2.0 * math.pi, size=runs)
        motions = [with_phase(motion, float(p)) for p in phases]
        for mode in modes:
            fault_lists: list[list[Fault]] = [[] for _ in range(runs)]
            if name == STARTLE_CASE:
                fault_lists = _startles(config, mode, motions, seeds, seed, name)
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


def _startles(
    config: Config,
    mode: Mode,
    motions: list[HeadMotion],
    seeds: np.ndarray,
    study_seed: int,
    name: str,
) -> list[list[Fault]]:
    """One startle per run, in a step (b)-(d) that the run's own baseline spent in contact."""
    rng = _case_stream(study_seed, name, int(mode))
    baseline = run_procedures(
        config,
        [
            ProcedureScenario.build(config, mode, m, (), int(s))
            for m, s in zip(motions, seeds, strict=True)
        ],
    )
    fault_lists: list[list[Fault]] = []
    for result in baseline:
        spans = state_spans(result.events, result.duration_s)
        windows = [fault_window(spans, "startle", step) for step in ("b", "c", "d")]
        present = [w for w in windows if w is not None]
        if present:
            window = present[int(rng.integers(len(present)))]
            fault_lists.append([draw_fault(config, rng, "startle", window)])
        else:
            fault_lists.append([])
    return fault_lists


def _by_case(results: Sequence[CaseResult]) -> dict[str, dict[str, CaseResult]]:
    by_case: dict[str, dict[str, CaseResult]] = {}
    for result in results:
        by_case.setdefault(result.case, {})[result.mode] = result
    return by_case


def best_modes(results: Sequence[CaseResult]) -> dict[str, str]:
    """Each case's best mode: the most successes, then the highest Wilson lower bound.

    Parameters
    ----------
    results
        :func:`success_study`.

    Returns
    -------
    dict
        Case name to mode label (the first of equals, in the study's order of modes).
    """
    best = {}
    for case, modes in _by_case(results).items():
        best[case] = max(modes.values(), key=lambda r: (r.rate, r.low)).mode
    return best


def recommended_mode(
    results: Sequence[CaseResult], robust: dict[str, bool] | None = None
) -> str | None:
    """The mode never below the paper's force+DOB beyond its 95% interval in any case, and
    among those the one with the most successes over all cases.

    Parameters
    ----------
    results
        :func:`success_study` (force+DOB must be among its modes).
    robust
        Mode label to whether it stays stable for every membrane of the robustness range; a
        mode marked False is never recommended (a patient's stiffness is not known).

    Returns
    -------
    str or None
        The mode's label; ``None`` when force+DOB was not run.
    """
    by_case = _by_case(results)
    reference = REFERENCE_MODE.label
    if not by_case or any(reference not in modes for modes in by_case.values()):
        return None
    labels = [
        label for label in next(iter(by_case.values())) if robust is None or robust.get(label, True)
    ]
    eligible = [
        label
        for label in labels
        if all(
            label in modes and modes[label].rate >= modes[reference].low
            for modes in by_case.values()
        )
    ]
    return max(
        eligible,
        key=lambda label: sum(modes[label].successes for modes in by_case.values()),
    )


def study_document(
    results: Sequence[CaseResult], runs: int, seed: int, robust: dict[str, bool] | None = None
) -> dict[str, Any]:
    """The study as ``headmotion success-rate --json`` prints it.

    Parameters
    ----------
    results
        :func:`success_study`.
    runs, seed
        The study's runs per case and mode, and its seed.
    robust
        The modes' robust stability (:func:`recommended_mode`), reported beside.

    Returns
    -------
    dict
        ``runs_per_case``, ``seed``, ``modes``, ``cases`` (one row per case and mode),
        ``best_mode`` (per case) and ``recommended_mode``.
    """
    return {
        "runs_per_case": runs,
        "seed": seed,
        "modes": list(dict.fromkeys(r.mode for r in results)),
        "cases": [r.as_dict() for r in results],
        "best_mode": best_modes(results),
        "recommended_mode": recommended_mode(results, robust),
        "robust_stability": robust,
        "max_true_force_n": max((r.max_true_force_n for r in results), default=math.nan),
    }


def study_markdown(results: Sequence[CaseResult]) -> str:
    """The study as a Markdown table: one row per case, the modes side by side, then the
    case's best mode and its most common failure."""
    by_case = _by_case(results)
    modes = list(dict.fromkeys(r.mode for r in results))
    best = best_modes(results)
    header = " | ".join(modes)
    lines = [
        f"| case | {header} | best mode | 95% CI of the best | most common failure of the best |",
        "|---|" + "---:|" * len(modes) + "---|---|---|",
    ]
    for case, row in by_case.items():
        cells = [f"{row[m].successes}/{row[m].runs}" if m in row else "-" for m in modes]
        top = row[best[case]]
        cells += [
            top.mode,
            f"{100 * top.low:.0f}-{100 * top.high:.0f}%",
            next(iter(top.reasons), "-"),
        ]
        lines.append(f"| {case} | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"
