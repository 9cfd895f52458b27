"""``headmotion compare``: every compensation mode on the same cases, sensors and noise.

The cases are the paper's six sines, sines beyond its range and physiological motions
(:mod:`headmotion.plant.head`). Each case runs every selected mode with the same config (so
the same sensors, noise streams and calibration), for ``experiment.duration_s`` with the
metrics over the window from ``experiment.window_start_s``; each mode also runs the whole
procedure on the case's motion.

The best mode is, among the modes that stay stable, by the linear analysis, for every membrane
stiffness from 0.5 to 2 times the nominal P_fn, the one whose whole procedure succeeds in the
most cases, and among equals the one with the lowest geometric mean, over the cases, of its RMS
true-force error relative to ``force+dob``: a mode that is better on average but can go
unstable for another patient is not the best, and neither is one that holds the force tightly
but ends more procedures.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from headmotion.analysis.loops import LoopModels
from headmotion.analysis.robustness import stiffness_robustness
from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.plant.head import HeadMotion, parse_head_motion, sine
from headmotion.sim.procedure import simulate_procedure
from headmotion.sim.scenario import SimulationResult, simulate

EXTRA_SINES = ((0.3, 2.0), (0.5, 1.0))
PHYSIOLOGICAL_CASES = ("physio:calm", "physio:deep", "physio:startle", "physio:swallow")
REFERENCE_MODE = Mode.FORCE_DOB
RECORD_EVERY = 10


def case_name(spec: str) -> str:
    """``sine:0.2:1`` -> ``sine-0.2Hz-1.0mm``; ``physio:calm`` -> ``physio-calm``."""
    if spec.startswith("sine:"):
        _, frequency, amplitude = spec.split(":")
        return f"sine-{float(frequency):g}Hz-{float(amplitude):.1f}mm"
    return spec.replace(":", "-").replace(",", "-").replace("=", "")


def default_cases(config: Config) -> list[str]:
    """The paper's sines, the sines beyond them, and the physiological motions (as specs)."""
    sines = [(f, a) for f, a in config.experiment.sine_cases] + list(EXTRA_SINES)
    return [f"sine:{f:g}:{a:g}" for f, a in sines] + list(PHYSIOLOGICAL_CASES)


@dataclass
class ModeOutcome:
    """One mode on one case."""

    rms_n: float
    rms_true_n: float
    max_n: float
    max_true_n: float
    est_rms_um: float
    contact_lost_s: float
    procedure_success: bool | None
    predicted_rms_true_n: float | None

    def as_dict(self) -> dict[str, Any]:
        """The JSON cell."""
        return dict(self.__dict__)


@dataclass
class CaseOutcome:
    """Every mode on one case."""

    name: str
    spec: str
    label: str
    modes: dict[str, ModeOutcome]
    results: dict[str, SimulationResult] = field(default_factory=dict)


@dataclass
class Comparison:
    """The whole comparison."""

    preset: str
    window_s: tuple[float, float]
    modes: list[Mode]
    cases: list[CaseOutcome]
    robust: dict[str, bool]
    best_mode: str | None
    ratios: dict[str, dict[str, float]]

    def as_dict(self) -> dict[str, Any]:
        """The ``--json`` document."""
        return {
            "preset": self.preset,
            "window_s": list(self.window_s),
            "reference_mode": REFERENCE_MODE.label,
            "cases": [
                {
                    "name": case.name,
                    "head_motion": case.spec,
                    "modes": {label: cell.as_dict() for label, cell in case.modes.items()},
                }
                for case in self.cases
            ],
            "robust_stability": self.robust,
            "ratios_to_reference": self.ratios,
            "best_mode": self.best_mode,
        }


def robust_stability(config: Config, modes: Sequence[Mode]) -> dict[str, bool]:
    """Whether each mode is stable for a membrane stiffness from ×0.5 to ×2 (the linear
    analysis of :func:`~headmotion.analysis.robustness.stiffness_robustness`)."""
    force_modes = [mode for mode in modes if mode != Mode.NONE]
    checked = stiffness_robustness(config, force_modes)
    return {mode.label: mode == Mode.NONE or checked[mode.label]["stable"] for mode in modes}


def run_comparison(
    config: Config,
    modes: Sequence[Mode] | None = None,
    cases: Sequence[str] | None = None,
    procedures: bool = True,
    on_run: Callable[[str], None] | None = None,
) -> Comparison:
    """Run every mode on every case.

    Parameters
    ----------
    config
        The configuration: the same sensors, noise and calibration for every mode.
    modes
        The modes (default: all of :class:`Mode`); ``force+dob`` is always run, as the reference.
    cases
        Head-motion specs (default :func:`default_cases`).
    procedures
        Also run the whole procedure on each case (not for mode ``none``).
    on_run
        Called after each run with a short description (progress).
    """
    selected = list(Mode) if not modes else list(dict.fromkeys(modes))
    if REFERENCE_MODE not in selected:
        selected.append(REFERENCE_MODE)
    specs = list(cases) if cases else default_cases(config)
    models = LoopModels.from_config(config)
    outcomes: list[CaseOutcome] = []
    window = (0.0, 0.0)
    for spec in specs:
        motion: HeadMotion = parse_head_motion(spec)
        frequency_amplitude = _sine_of(spec)
        cells: dict[str, ModeOutcome] = {}
        results: dict[str, SimulationResult] = {}
        for mode in selected:
            result = simulate(config, mode, motion, record=True, record_every=RECORD_EVERY)
            metrics = result.metrics
            window = metrics.window_s
            success: bool | None = None
            if procedures and mode != Mode.NONE:
                success = simulate_procedure(config, mode, motion).success
            predicted = (
                models.sine_rms(mode, *frequency_amplitude)
                if frequency_amplitude is not None
                else None
            )
            cells[mode.label] = ModeOutcome(
                rms_n=metrics.rms_force_error_n,
                rms_true_n=metrics.rms_true_force_error_n,
                max_n=metrics.max_force_error_n,
                max_true_n=metrics.max_true_force_error_n,
                est_rms_um=metrics.rms_estimation_error_um,
                contact_lost_s=metrics.contact_lost_s,
                procedure_success=success,
                predicted_rms_true_n=predicted,
            )
            results[mode.label] = result
            if on_run is not None:
                on_run(f"{case_name(spec)}, {mode.label}")
        outcomes.append(CaseOutcome(case_name(spec), spec, motion.label, cells, results))
    robust = robust_stability(config, selected)
    ratios = {
        mode.label: {
            case.name: case.modes[mode.label].rms_true_n
            / max(case.modes[REFERENCE_MODE.label].rms_true_n, 1e-12)
            for case in outcomes
        }
        for mode in selected
    }
    best = _best_mode(selected, ratios, robust, outcomes)
    return Comparison(config.preset, window, selected, outcomes, robust, best, ratios)


def _sine_of(spec: str) -> tuple[float, float] | None:
    if not spec.startswith("sine:"):
        return None
    _, frequency, amplitude = spec.split(":")
    return float(frequency), float(amplitude)


def geometric_mean(values: Sequence[float]) -> float:
    """exp(mean(log(values))) of positive values."""
    return math.exp(sum(math.log(max(v, 1e-12)) for v in values) / len(values))


def procedure_successes(outcomes: Sequence[CaseOutcome], label: str) -> int:
    """In how many cases the whole procedure succeeded in mode ``label`` (0 without procedures)."""
    return sum(bool(case.modes[label].procedure_success) for case in outcomes)


def _best_mode(
    modes: Sequence[Mode],
    ratios: dict[str, dict[str, float]],
    robust: dict[str, bool],
    outcomes: Sequence[CaseOutcome] = (),
) -> str | None:
    """The robustly stable compensating mode whose procedure succeeds in the most cases, and
    among equals the lowest geometric mean of the RMS force error relative to force+DOB: a
    mode that holds the force more tightly but ends more procedures is not the best."""
    candidates = [m.label for m in modes if m.compensates and robust.get(m.label, False)]
    if not candidates:
        return None
    return min(
        candidates,
        key=lambda label: (
            -procedure_successes(outcomes, label),
            geometric_mean(list(ratios[label].values())),
        ),
    )


@dataclass
class Target:
    """One of the issue's targets, checked on a comparison."""

    description: str
    measured: str
    passed: bool


def check_targets(comparison: Comparison) -> list[Target]:
    """The targets of docs/compensators.md on ``comparison`` (those whose cases it ran)."""
    best = comparison.best_mode
    if best is None:
        return []
    by_name = {case.name: case for case in comparison.cases}
    reference = REFERENCE_MODE.label
    targets: list[Target] = []
    hardest = by_name.get("sine-0.2Hz-1.0mm")
    if hardest is not None:
        mode, ref = hardest.modes[best], hardest.modes[reference]
        ratio = mode.rms_true_n / ref.rms_true_n
        targets.append(
            Target(
                "0.2 Hz ±1 mm: RMS true-force error at most 1/3 of force+dob",
                f"{1e3 * mode.rms_true_n:.2f} mN vs {1e3 * ref.rms_true_n:.2f} mN "
                f"(ratio {ratio:.3f})",
                ratio <= 1.0 / 3.0,
            )
        )
        targets.append(
            Target(
                "0.2 Hz ±1 mm: RMS estimation error at most 15 µm",
                f"{mode.est_rms_um:.1f} µm",
                mode.est_rms_um <= 15.0,
            )
        )
    beyond = by_name.get("sine-0.3Hz-2.0mm")
    if beyond is not None:
        mode = beyond.modes[best]
        targets.append(
            Target(
                "0.3 Hz ±2 mm: contact kept the whole window, RMS true-force error ≤ 10 mN",
                f"contact lost {mode.contact_lost_s:.2f} s, {1e3 * mode.rms_true_n:.2f} mN",
                mode.contact_lost_s == 0.0 and mode.rms_true_n <= 0.010,
            )
        )
    for case in comparison.cases:
        if not case.spec.startswith("physio:"):
            continue
        ratio = comparison.ratios[best][case.name]
        targets.append(
            Target(
                f"{case.name}: at most 1/2 of force+dob",
                f"ratio {ratio:.3f}",
                ratio <= 0.5,
            )
        )
    worse = [case.name for case in comparison.cases if comparison.ratios[best][case.name] > 1.0]
    targets.append(
        Target(
            "no case worse than force+dob (RMS true-force error)",
            "worse on " + ", ".join(worse) if worse else "none worse",
            not worse,
        )
    )
    targets.append(
        Target(
            "stable for a membrane stiffness from ×0.5 to ×2 (linear analysis)",
            "stable" if comparison.robust[best] else "unstable somewhere",
            comparison.robust[best],
        )
    )
    return targets


def hardest_case(comparison: Comparison) -> CaseOutcome:
    """The case where force+dob does worst (for the time-series figure)."""
    return max(comparison.cases, key=lambda case: case.modes[REFERENCE_MODE.label].rms_true_n)


__all__ = [
    "Comparison",
    "check_targets",
    "default_cases",
    "run_comparison",
    "sine",
]
