"""The robustness map checked in time: chosen membrane points re-run in the simulator.

The linear map of :mod:`headmotion.analysis.robustness` predicts stability and the RMS force
error; here the same points run in the simulator of the *linearised* config (every
nonlinearity and noise source off, :func:`headmotion.config.linearized`), where the two must
agree: stable where the map says stable, and the same RMS.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from headmotion.analysis.design import is_stable
from headmotion.analysis.loops import LoopModels
from headmotion.analysis.robustness import with_membrane
from headmotion.config import Config, linearized
from headmotion.control.cascade import Mode
from headmotion.plant.head import sine
from headmotion.sim.scenario import simulate

GROWTH_FACTOR = 1.5
"""A simulated run counts as unstable when its last 10 s have this much more RMS force error
than the first 10 s of the window (a decaying or steady response never grows)."""


def simulated_growth(
    config: Config, frequency_hz: float, amplitude_mm: float
) -> tuple[float, float]:
    """RMS force error over the metrics window of the linearised simulation, and its growth
    (last 10 s over first 10 s of the window)."""
    result = simulate(config, Mode.FORCE_DOB, sine(frequency_hz, amplitude_mm), record=True)
    t = result.column("t_s")
    error = result.column("force_true_n") - result.column("force_reference_n")
    start, end = result.metrics.window_s
    first = error[(t >= start) & (t < start + 10.0)]
    last = error[t >= end - 10.0]
    growth = math.sqrt(np.mean(last**2)) / max(math.sqrt(np.mean(first**2)), 1e-300)
    return result.metrics.rms_true_force_error_n, growth


def cross_check(config: Config, on_point: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Re-run the map's points in the simulator of the linearised config.

    For each (k, damping) of ``design.cross_check_points``: predicted stability against a growing
    simulated response, and, where stable, the predicted RMS at the Fig. 5 case against the
    simulated one.
    """
    linear = linearized(config)
    f, a = config.experiment.fig5_frequency_hz, config.experiment.fig5_amplitude_mm
    rows = []
    for k, z in config.design.cross_check_points:
        point = with_membrane(linear, k, z)
        models = LoopModels.from_config(point)
        stable, rightmost = is_stable(models, Mode.FORCE_DOB)
        simulated_rms, growth = simulated_growth(point, f, a)
        predicted = models.sine_rms(Mode.FORCE_DOB, f, a) if stable else None
        rows.append(
            {
                "stiffness_ratio": k,
                "damping_scale": z,
                "predicted_stable": stable,
                "rightmost_pole_real": rightmost,
                "simulated_stable": bool(math.isfinite(growth) and growth < GROWTH_FACTOR),
                "predicted_rms_n": predicted,
                "simulated_rms_n": simulated_rms if math.isfinite(simulated_rms) else None,
                "frequency_hz": f,
                "amplitude_mm": a,
            }
        )
        if on_point is not None:
            on_point()
    return rows
