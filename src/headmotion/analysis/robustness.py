"""Robustness of force+DOB to the true membrane: P_f = k P_fn with its damping scaled.

The DOB inverts the nominal P_fn, so a membrane that differs from it changes the loop: with the
loop broken at the position reference the return ratio gains ``G_m Q (P_f/P_fn - 1)``, a
positive-feedback path the force-only loop does not have. The map below scans the stiffness
ratio k and the damping scale of the true membrane, finds where the closed loop stays stable
(rightmost closed-loop pole), and predicts the RMS force error at the Table 2 cases. A few
points are re-run in the time-domain simulator to check the map
(:mod:`headmotion.experiments.robustness`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from headmotion.analysis.design import is_stable
from headmotion.analysis.loops import LoopModels
from headmotion.config import Config, with_overrides
from headmotion.control.cascade import Mode


def with_membrane(config: Config, stiffness_ratio: float, damping_scale: float) -> Config:
    """``config`` with the true membrane's stiffness ratio and damping scale replaced."""
    return with_overrides(
        config, {"membrane": {"stiffness_ratio": stiffness_ratio, "damping_scale": damping_scale}}
    )


def _log_grid(bounds: list[float], points: int) -> list[float]:
    return [float(v) for v in np.logspace(math.log10(bounds[0]), math.log10(bounds[1]), points)]


def robustness_map(config: Config, on_point: Callable[[], None] | None = None) -> dict[str, Any]:
    """Stability and predicted RMS force error of force+dob over the membrane grid."""
    design = config.design
    stiffness = _log_grid(design.stiffness_ratio_range, design.stiffness_points)
    damping = _log_grid(design.damping_scale_range, design.damping_points)
    table_cases = config.experiment.sine_cases
    stable = np.zeros((len(stiffness), len(damping)), dtype=bool)
    rightmost = np.zeros_like(stable, dtype=float)
    rms = np.full((len(stiffness), len(damping), len(table_cases)), np.nan)
    for i, k in enumerate(stiffness):
        for j, z in enumerate(damping):
            models = LoopModels.from_config(with_membrane(config, k, z))
            stable[i, j], rightmost[i, j] = is_stable(models, Mode.FORCE_DOB)
            if stable[i, j]:
                for c, (f, a) in enumerate(table_cases):
                    rms[i, j, c] = models.sine_rms(Mode.FORCE_DOB, f, a)
            if on_point is not None:
                on_point()
    worst = []
    for c, (f, a) in enumerate(table_cases):
        values = np.where(stable, rms[:, :, c], -np.inf)
        row, column = (int(v) for v in np.unravel_index(int(np.argmax(values)), values.shape))
        worst.append(
            {
                "frequency_hz": f,
                "amplitude_mm": a,
                "rms_n": float(rms[row, column, c]),
                "stiffness_ratio": stiffness[row],
                "damping_scale": damping[column],
            }
        )
    return {
        "mode": Mode.FORCE_DOB.label,
        "stiffness_ratios": stiffness,
        "damping_scales": damping,
        "stable": stable.tolist(),
        "rightmost_pole_real": rightmost.tolist(),
        "stable_fraction": float(stable.mean()),
        "rms_n_worst_case_over_cases": np.where(
            stable, np.where(np.isnan(rms), -np.inf, rms).max(axis=2), np.nan
        ).tolist(),
        "worst_case": worst,
    }


ROBUST_STIFFNESS = (0.5, 2.0)
"""The membrane stiffness range, as P_f / P_fn, over which a mode counts as robustly stable."""


def stiffness_robustness(
    config: Config, modes: Sequence[Mode], points: int = 9
) -> dict[str, dict[str, Any]]:
    """Per mode: whether its linear loop is stable for every membrane ``P_f = k P_fn`` with k
    on a log grid over :data:`ROBUST_STIFFNESS` (damping as configured), and the rightmost
    closed-loop pole found."""
    result: dict[str, dict[str, Any]] = {
        mode.label: {"stable": True, "rightmost_pole_real": -math.inf} for mode in modes
    }
    for k in np.geomspace(*ROBUST_STIFFNESS, points):
        models = LoopModels.from_config(
            with_membrane(config, float(k), config.membrane.damping_scale)
        )
        for mode in modes:
            stable, rightmost = is_stable(models, mode)
            entry = result[mode.label]
            entry["stable"] = entry["stable"] and stable
            entry["rightmost_pole_real"] = max(entry["rightmost_pole_real"], rightmost)
    for entry in result.values():
        entry["stiffness_range"] = list(ROBUST_STIFFNESS)
    return result
