"""The paper's experiment: six sine head motions, each with no control, force control only, and
force control with the DOB; Tables 1 and 2 and the Fig. 5 time series.

The result is the ``tables.json`` structure that other tools read::

    {"preset", "window_s": [start, end],
     "table1": [{"frequency_hz", "amplitude_mm", "max_um", "rms_um", "paper_max_um",
                 "paper_rms_um", "predicted_rms_um"}],
     "table2": [{"frequency_hz", "amplitude_mm",
                 "force_only" | "with_dob" | "no_control":
                     {"max_n", "rms_n", "rms_true_n", "max_true_n", "contact_lost_s",
                      "predicted_rms_n"},
                 "paper": {"force_only": {"max_n", "rms_n"}, "with_dob": {"max_n", "rms_n"}},
                 "rms_reduction_pct", "paper_rms_reduction_pct"}]}

``rms_reduction_pct`` compares with_dob with force_only on the measured force, as the paper does.
``predicted_*`` is the linear frequency-domain value ``|T(j w)| A / sqrt(2)`` from
:mod:`headmotion.analysis.loops`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from headmotion.analysis.loops import LoopModels
from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.plant.head import sine
from headmotion.sim.scenario import Metrics, SimulationResult, simulate

MODE_KEYS = {Mode.FORCE: "force_only", Mode.FORCE_DOB: "with_dob", Mode.NONE: "no_control"}
FIG5_RECORD_EVERY = 2


def paper_reference() -> dict[str, Any]:
    """The paper's Tables 1 and 2 (a packaged copy of ``shared/reference/paper_tables.json``)."""
    text = (
        resources.files("headmotion.experiments").joinpath("paper_tables.json").read_text("utf-8")
    )
    data: dict[str, Any] = json.loads(text)
    return data


def _reference_cell(
    rows: list[dict[str, Any]], frequency: float, amplitude: float
) -> dict[str, Any] | None:
    for row in rows:
        if (
            abs(row["frequency_hz"] - frequency) < 1e-9
            and abs(row["amplitude_mm"] - amplitude) < 1e-9
        ):
            return row
    return None


@dataclass
class PaperRun:
    """Everything ``headmotion reproduce`` produces before writing files."""

    tables: dict[str, Any]
    fig5: dict[str, SimulationResult] = field(default_factory=dict)
    metrics: dict[tuple[float, float, str], Metrics] = field(default_factory=dict)


def _force_cell(metrics: Metrics, predicted: float) -> dict[str, float]:
    return {
        "max_n": metrics.max_force_error_n,
        "rms_n": metrics.rms_force_error_n,
        "rms_true_n": metrics.rms_true_force_error_n,
        "max_true_n": metrics.max_true_force_error_n,
        "contact_lost_s": metrics.contact_lost_s,
        "predicted_rms_n": predicted,
    }


def run_paper_experiment(config: Config, on_run: Callable[[str], None] | None = None) -> PaperRun:
    """Run every case in every mode and assemble Tables 1 and 2.

    Parameters
    ----------
    config
        The configuration (preset and overrides).
    on_run
        Called after each simulation with a short description, for progress display.
    """
    reference = paper_reference()
    loops = LoopModels.from_config(config)
    fig5_case = (config.experiment.fig5_frequency_hz, config.experiment.fig5_amplitude_mm)
    run = PaperRun(tables={})
    table1: list[dict[str, Any]] = []
    table2: list[dict[str, Any]] = []
    window: tuple[float, float] = (0.0, 0.0)
    all_cases = config.experiment.sine_cases
    if fig5_case not in all_cases:
        all_cases.append(fig5_case)
    for frequency, amplitude in all_cases:
        motion = sine(frequency, amplitude)
        results: dict[Mode, SimulationResult] = {}
        for mode in (Mode.NONE, Mode.FORCE, Mode.FORCE_DOB):
            is_fig5 = (frequency, amplitude) == fig5_case
            results[mode] = simulate(
                config, mode, motion, record=is_fig5, record_every=FIG5_RECORD_EVERY
            )
            run.metrics[(frequency, amplitude, mode.label)] = results[mode].metrics
            if is_fig5:
                run.fig5[mode.label] = results[mode]
            if on_run is not None:
                on_run(f"{frequency:g} Hz ±{amplitude:g} mm, {mode.label}")
        window = results[Mode.FORCE_DOB].metrics.window_s
        if (frequency, amplitude) not in config.experiment.sine_cases:
            continue
        dob = results[Mode.FORCE_DOB].metrics
        ref1 = _reference_cell(reference["table1_dob_estimation_error"], frequency, amplitude)
        table1.append(
            {
                "frequency_hz": frequency,
                "amplitude_mm": amplitude,
                "max_um": dob.max_estimation_error_um,
                "rms_um": dob.rms_estimation_error_um,
                "paper_max_um": ref1["max_um"] if ref1 else None,
                "paper_rms_um": ref1["rms_um"] if ref1 else None,
                "predicted_rms_um": loops.estimation_rms_um(frequency, amplitude),
            }
        )
        ref2 = _reference_cell(reference["table2_force_error"], frequency, amplitude)
        row: dict[str, Any] = {"frequency_hz": frequency, "amplitude_mm": amplitude}
        for mode, key in MODE_KEYS.items():
            row[key] = _force_cell(
                results[mode].metrics, loops.sine_rms(mode, frequency, amplitude)
            )
        row["paper"] = (
            {
                "force_only": dict(ref2["force_only"]),
                "with_dob": dict(ref2["with_dob"]),
            }
            if ref2
            else None
        )
        force_only_rms = row["force_only"]["rms_n"]
        row["rms_reduction_pct"] = 100.0 * (1.0 - row["with_dob"]["rms_n"] / force_only_rms)
        row["paper_rms_reduction_pct"] = (
            100.0 * (1.0 - ref2["with_dob"]["rms_n"] / ref2["force_only"]["rms_n"])
            if ref2
            else None
        )
        table2.append(row)
    run.tables = {
        "preset": config.preset,
        "window_s": [window[0], window[1]],
        "table1": table1,
        "table2": table2,
    }
    return run
