"""What a sweep can collect per scenario: the metric names, their types and their meaning.

Simulation scenarios report the steady-state metrics of :class:`headmotion.sim.scenario.Metrics`
(taken from its fields, so a metric added there is collectable here). Procedure scenarios
report the outcome of :func:`headmotion.sim.procedure.simulate_procedure`. Either kind may add
the linear stability of its loop (:func:`headmotion.analysis.design.is_stable`, the test behind
the robustness map of :mod:`headmotion.analysis.robustness`).
"""

from __future__ import annotations

import dataclasses

from headmotion.sim.scenario import Metrics

SIMULATION = "simulation"
PROCEDURE = "procedure"
KINDS = (SIMULATION, PROCEDURE)

FLOAT = "float64"
INT = "int64"
BOOL = "bool"
STRING = "string"
NUMERIC = (FLOAT, INT)

SIMULATION_METRICS: dict[str, str] = {
    f.name: FLOAT for f in dataclasses.fields(Metrics) if f.type in ("float", float)
}
"""``rms_force_error_n``, ``max_force_error_n``, ... : the fields of ``Metrics``."""

PROCEDURE_METRICS: dict[str, str] = {
    "reason": STRING,
    "final_state": STRING,
    "max_true_force_n": FLOAT,
    "engaged_max_force_n": FLOAT,
    "engaged_min_force_n": FLOAT,
    "engaged_max_relative_mm": FLOAT,
    "engaged_rms_force_error_n": FLOAT,
    "duration_s": FLOAT,
    "non_finite_commands": INT,
    "out_of_range_commands": INT,
}
"""The outcome of one procedure; ``success`` is always collected, as the row's success."""

ANALYSIS_METRICS: dict[str, str] = {"stable": BOOL, "rightmost_pole_real": FLOAT}
"""The linear loop of the scenario's config and mode: asymptotically stable, and the real part
of its rightmost closed-loop pole (1/s). Computed once per distinct config and mode."""


def available(kind: str) -> dict[str, str]:
    """Every metric a sweep of ``kind`` can collect, with its column type."""
    own = SIMULATION_METRICS if kind == SIMULATION else PROCEDURE_METRICS
    return {**own, **ANALYSIS_METRICS}


def default_metrics(kind: str) -> list[str]:
    """What a spec without ``sweep.metrics`` collects: the kind's own metrics."""
    return list(SIMULATION_METRICS if kind == SIMULATION else PROCEDURE_METRICS)


def headline(kind: str) -> str:
    """The metric that orders the worst cases by default."""
    return "rms_force_error_n" if kind == SIMULATION else "engaged_max_relative_mm"
