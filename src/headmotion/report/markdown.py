"""``report.md``: where the simulation and the paper differ, cell by cell, and why.

Every explanation is computed from numbers: the linear loop analysis of
:mod:`headmotion.analysis.loops` (|F/D|(j w), 1 - Q(j w), the outer-loop margins), the
calibrated nuisance parameters of the config, and the simulated metrics. Nothing here is typed
in by hand per cell, so the text stays true when the config changes.
"""

from __future__ import annotations

import math
from typing import Any

from headmotion.analysis.design import Margins, gm_bandwidth_hz
from headmotion.analysis.loops import LoopModels
from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.control.dob import QFilter
from headmotion.experiments.paper import PaperRun
from headmotion.report.tables import Cell, cells

FACTOR = 1.5


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "-"
    if unit == "um":
        return f"{value:.1f} µm"
    return f"{value:.4f} N"


def _ratio(cell: Cell) -> str:
    return "-" if cell.ratio is None else f"{cell.ratio:.2f}"


class _Context:
    """Numbers shared by the explanations."""

    def __init__(self, config: Config, run: PaperRun) -> None:
        self.config = config
        self.run = run
        self.loops = LoopModels.from_config(config)
        self.q = QFilter(config.dob.natural_frequency_hz, config.dob.quality_factor)
        self.ki = config.force_controller.ki_mm_per_n_s
        self.noise = config.force_sensor.noise_std_n
        resolution = config.force_sensor.resolution_n
        self.sensor_floor = math.sqrt(self.noise**2 + resolution**2 / 12.0)
        k_nominal = config.membrane.nominal_dc_stiffness_n_per_mm
        k_true = k_nominal * config.membrane.stiffness_ratio
        preload = config.force_controller.desired_force_n - config.force_sensor.bias_n
        # d_hat = x - F/P_fn(0) while the true indentation is F/P_f(0): a constant offset.
        self.estimate_bias_um = 1000.0 * (
            preload / k_true - config.force_controller.desired_force_n / k_nominal
        )

    def gain(self, mode: Mode, frequency: float) -> float:
        return float(abs(self.loops.disturbance_to_force(mode, frequency)[0]))

    def metrics(self, frequency: float, amplitude: float, mode: str) -> Any:
        return self.run.metrics[(frequency, amplitude, mode)]


def _explain_force_only(ctx: _Context, cell: Cell) -> str:
    f, a = cell.frequency_hz, cell.amplitude_mm
    gain = ctx.gain(Mode.FORCE, f)
    amplitude_n = gain * a
    linear = amplitude_n / math.sqrt(2.0) if cell.metric == "rms" else amplitude_n
    metrics = ctx.metrics(f, a, "force")
    parts = [
        f"The published PIDF gives |F/D| = {gain:.4f} N/mm at {f:g} Hz, so even a perfectly "
        f"linear loop has a force-error {cell.metric.upper()} of {linear:.4f} N for ±{a:g} mm "
        f"({linear / cell.paper:.2f}x the paper's {cell.paper:.4f} N)."
        if cell.paper
        else ""
    ]
    if cell.paper and linear > FACTOR * cell.paper:
        needed_gain = cell.paper * (math.sqrt(2.0) if cell.metric == "rms" else 1.0) / a
        omega = 2.0 * math.pi * f
        parts.append(
            f"Below the outer-loop crossover |F/D| ≈ ω/K_if, so the paper's value needs "
            f"|F/D| ≈ {needed_gain:.4f} N/mm, i.e. an integral gain near "
            f"{omega / needed_gain:.1f} mm/(N s) instead of the published K_if = {ctx.ki:g}: "
            "the published gains cannot produce this cell, and no plausible friction or noise "
            "level reduces a linear disturbance response."
        )
    if metrics.contact_lost_s > 0.0:
        parts.append(
            f"The linear force swing (±{amplitude_n:.4f} N) exceeds the "
            f"{ctx.config.force_controller.desired_force_n:g} N preload, so the tube leaves the "
            f"membrane for {metrics.contact_lost_s:.1f} s of the window; one-sided contact clips "
            "the negative error at -F_desired, which is why the simulated value sits below the "
            "linear one."
        )
    return " ".join(p for p in parts if p)


def _explain_with_dob(ctx: _Context, cell: Cell) -> str:
    f, a = cell.frequency_hz, cell.amplitude_mm
    gain = ctx.gain(Mode.FORCE_DOB, f)
    omega = 2.0 * math.pi * f
    residual = abs(1.0 - ctx.loops.responses(f)["Q"][0])
    linear_rms = gain * a / math.sqrt(2.0)
    expected = math.sqrt(linear_rms**2 + ctx.sensor_floor**2)
    paper = cell.paper or 0.0
    if cell.metric == "rms":
        text = (
            f"With the DOB the linear residual is |F/D| = {gain:.5f} N/mm "
            f"(|1 - Q| = {residual:.4f}; asymptotically ω²/(q ω_n K_if) = "
            f"{omega**2 / (ctx.q.quality_factor * ctx.q.omega_n * ctx.ki):.5f}), i.e. "
            f"{linear_rms:.4f} N RMS; with the {ctx.sensor_floor * 1000:.2f} mN sensor floor "
            f"in quadrature that is {expected:.4f} N."
        )
        if cell.simulated > FACTOR * paper and linear_rms > paper:
            text += (
                f" The linear residual alone exceeds the paper's {paper:.4f} N: with f_n = "
                f"{ctx.q.natural_frequency_hz:g} Hz and K_if = {ctx.ki:g} the published design "
                "cannot reach this cell; the mock-up must have had a faster effective loop "
                "(see the force-only cells, which point the same way)."
            )
        elif cell.simulated < paper / FACTOR:
            text += (
                f" The paper's {paper:.4f} N is above this: the mock-up had error sources the "
                "twin leaves out (membrane nonlinearity, the head-motion stage's own tracking "
                "error and vibration, sensor drift), so the twin is quieter than the rig here."
            )
        return text
    metrics = ctx.metrics(f, a, "force+dob")
    return (
        f"The maximum combines the sine residual (±{gain * a:.4f} N), sensor-noise peaks over the "
        f"{metrics.window_s[1] - metrics.window_s[0]:g} s window (about 4σ = "
        f"{4 * ctx.noise:.4f} N) and the stick-slip spikes at each velocity reversal of the "
        f"stage; the paper's crest factor max/RMS is "
        f"{paper / _paper_rms(ctx, cell):.1f}, the twin's "
        f"{cell.simulated / metrics.rms_force_error_n:.1f}."
    )


def _paper_rms(ctx: _Context, cell: Cell) -> float:
    for row in ctx.run.tables["table2"]:
        if row["frequency_hz"] == cell.frequency_hz and row["amplitude_mm"] == cell.amplitude_mm:
            return float(row["paper"]["with_dob"]["rms_n"])
    return float("nan")


def _explain_table1(ctx: _Context, cell: Cell) -> str:
    f, a = cell.frequency_hz, cell.amplitude_mm
    estimation = abs(ctx.loops.estimation_error(f)[0]) * 1000.0 * a
    bias = ctx.estimate_bias_um
    if cell.metric == "rms":
        expected = math.sqrt((estimation / math.sqrt(2.0)) ** 2 + bias**2)
        text = (
            f"The Q-filter lag gives |d_hat - d| = {estimation:.1f} µm amplitude "
            f"({estimation / math.sqrt(2.0):.1f} µm RMS); the membrane's stiffness ratio "
            f"{ctx.config.membrane.stiffness_ratio:g} to P_fn adds a constant offset of "
            f"{bias:.1f} µm, so about {expected:.1f} µm RMS is expected."
        )
    else:
        text = (
            f"The maximum is the lag amplitude {estimation:.1f} µm plus the {abs(bias):.1f} µm "
            "offset plus noise."
        )
    paper = cell.paper or 0.0
    if cell.simulated < paper / FACTOR:
        text += (
            " The paper's error is larger: its own explanation is 'system uncertainty', i.e. a "
            "membrane model error beyond a pure stiffness ratio (the PE membrane's force-"
            "indentation curve is nonlinear and its relaxation differs from P_fn), plus the "
            "head-motion stage's encoder and mounting. Widening the mismatch to match this cell "
            "would be tuning to one cell, so the twin keeps the documented value."
        )
    elif cell.simulated > FACTOR * paper:
        text += " The twin overestimates this cell; the Q-filter lag alone sets the floor."
    return text


def _explain(ctx: _Context, cell: Cell) -> str:
    if cell.table == "table1":
        return _explain_table1(ctx, cell)
    if cell.mode == "force":
        return _explain_force_only(ctx, cell)
    return _explain_with_dob(ctx, cell)


def _db(gain_margin: float | None) -> str:
    return "∞" if gain_margin is None else f"{gain_margin:.1f} dB"


def _loop_section(ctx: _Context) -> list[str]:
    loops = ctx.loops
    inner = Margins.of(loops.inner_open_loop)
    outer = Margins.of(loops.outer_open_loop)
    lines = [
        "## Loop analysis (linear, from the same config)",
        "",
        f"- Inner loop C_m P_m: crossover {inner.crossover_hz or math.nan:.1f} Hz, phase margin "
        f"{inner.phase_margin_deg or math.nan:.1f}°, gain margin {_db(inner.gain_margin_db)}; "
        f"G_m -3 dB bandwidth {gm_bandwidth_hz(loops):.1f} Hz.",
        f"- Outer loop C_f G_m P_f (force only): crossover {outer.crossover_hz or math.nan:.2f} "
        f"Hz, phase margin {outer.phase_margin_deg or math.nan:.1f}°, gain margin "
        f"{_db(outer.gain_margin_db)}.",
        f"- Q-filter: f_n = {ctx.q.natural_frequency_hz:g} Hz, q = {ctx.q.quality_factor:g}, "
        f"-3 dB cutoff f_c = {ctx.q.cutoff_hz():.3f} Hz.",
        "",
        "| f (Hz) | \\|F/D\\| none (N/mm) | \\|F/D\\| force | \\|F/D\\| force+dob | \\|1 - Q\\| | "
        "ω/K_if | ω²/(q ω_n K_if) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for f in ctx.config.experiment.frequencies_hz:
        omega = 2.0 * math.pi * f
        q = loops.responses(f)["Q"][0]
        lines.append(
            f"| {f:g} | {ctx.gain(Mode.NONE, f):.3f} | {ctx.gain(Mode.FORCE, f):.4f} | "
            f"{ctx.gain(Mode.FORCE_DOB, f):.5f} | {abs(1 - q):.4f} | {omega / ctx.ki:.4f} | "
            f"{omega**2 / (ctx.q.quality_factor * ctx.q.omega_n * ctx.ki):.5f} |"
        )
    lines += [
        "",
        "Below the outer crossover the force-only response is |F/D| ≈ ω/K_if whatever the "
        "membrane, and the DOB multiplies it by about |1 - Q| ≈ ω/(q ω_n). The published "
        "gains therefore fix both columns of Table 2 up to noise and friction; the reductions "
        "they predict are 1 - |1 - G_m Q|, between "
        + ", ".join(
            f"{100 * (1 - ctx.gain(Mode.FORCE_DOB, f) / ctx.gain(Mode.FORCE, f)):.1f}% at {f:g} Hz"
            for f in ctx.config.experiment.frequencies_hz
        )
        + ".",
        "",
    ]
    return lines


def _conclusions(ctx: _Context) -> list[str]:
    tables = ctx.run.tables
    table1_ratios = [row["rms_um"] / row["paper_rms_um"] for row in tables["table1"]]
    within_two = sum(0.5 <= r <= 2.0 for r in table1_ratios)
    dob_close = [
        f"{row['frequency_hz']:g} Hz ±{row['amplitude_mm']:g} mm"
        for row in tables["table2"]
        if 1 / FACTOR <= row["with_dob"]["rms_n"] / row["paper"]["with_dob"]["rms_n"] <= FACTOR
    ]
    linear_ratios = [
        row["force_only"]["predicted_rms_n"] / row["paper"]["force_only"]["rms_n"]
        for row in tables["table2"]
    ]
    lost = [
        f"{row['frequency_hz']:g} Hz ±{row['amplitude_mm']:g} mm"
        for row in tables["table2"]
        if row["force_only"]["contact_lost_s"] > 0.0
    ]
    reductions = [row["rms_reduction_pct"] for row in tables["table2"]]
    lines = [
        f"- DOB estimation accuracy (Table 1) is set by the Q-filter lag |1 - Q| plus the "
        f"membrane-mismatch offset: {within_two} of {len(table1_ratios)} RMS cells lie within a "
        f"factor of 2 of the paper (sim/paper {min(table1_ratios):.2f} to "
        f"{max(table1_ratios):.2f}).",
        f"- With the DOB, the force-error RMS is within a factor of {FACTOR:g} of the paper for "
        f"{len(dob_close)} of {len(tables['table2'])} cases"
        + (f" ({', '.join(dob_close)})" if dob_close else "")
        + f"; the RMS reduction against force control alone is {min(reductions):.1f}% to "
        f"{max(reductions):.1f}% (paper 68% to 83%).",
        f"- Force control alone: the published PIDF predicts {min(linear_ratios):.1f} to "
        f"{max(linear_ratios):.1f} times the paper's RMS errors (|F/D| ≈ ω/K_if with K_if = "
        f"{ctx.ki:g} mm/(N s)); the published gains cannot produce the paper's force-only "
        "column. The mock-up behaved as if its force loop had several times the printed "
        "integral gain, or its head-motion stage delivered less motion than commanded.",
    ]
    if lost:
        lines.append(
            "- With the published gains, force control alone loses contact with the membrane in "
            f"{len(lost)} of {len(tables['table2'])} cases ({', '.join(lost)}): the predicted "
            "force swing exceeds the preload. The paper's force-only maxima (at most "
            f"{max(row['paper']['force_only']['max_n'] for row in tables['table2']):.4f} N) stay "
            "below the preload, so the mock-up kept contact."
        )
    lines.append("")
    return lines


def paper_report(config: Config, run: PaperRun) -> str:
    """The markdown report for one ``headmotion reproduce`` run."""
    ctx = _Context(config, run)
    tables = run.tables
    start, end = tables["window_s"]
    reductions = [row["rms_reduction_pct"] for row in tables["table2"]]
    lines = [
        f"# Reproduction of Liang & Tan, Tables 1-2 and Fig. 5 (preset `{tables['preset']}`)",
        "",
        f"Metrics over the steady-state window {start:g}-{end:g} s of each "
        f"{config.experiment.duration_s:g} s run, at {config.control_rate_hz:g} Hz control rate. "
        "Ratios are sim/paper; cells outside a factor of "
        f"{FACTOR:g} are explained below. The linear prediction is |T(jω)| A/√2 from the loop "
        "analysis of the same config.",
        "",
        f"- RMS force-error reduction by the DOB: {min(reductions):.1f}% to {max(reductions):.1f}% "
        "(paper: 68% to 83%).",
        f"- Sensor floor: force noise σ = {config.force_sensor.noise_std_n * 1000:g} mN, "
        f"resolution {config.force_sensor.resolution_n * 1000:g} mN; encoder resolution "
        f"{config.encoder.resolution_mm * 1000:g} µm; membrane stiffness ratio "
        f"{config.membrane.stiffness_ratio:g} (see docs/assumptions.md).",
        "",
    ]
    lines += _loop_section(ctx)
    all_cells = [c for c in cells(tables) if c.paper is not None]
    for table, title in (
        ("table1", "Table 1: DOB estimation error"),
        ("table2", "Table 2: force error"),
    ):
        lines += [
            f"## {title}",
            "",
            "| case | mode | metric | sim | paper | sim/paper | linear |",
            "|---|---|---|---:|---:|---:|---:|",
        ]
        for cell in all_cells:
            if cell.table != table:
                continue
            lines.append(
                f"| {cell.frequency_hz:g} Hz ±{cell.amplitude_mm:g} mm | {cell.mode} | "
                f"{cell.metric} | {_fmt(cell.simulated, cell.unit)} | "
                f"{_fmt(cell.paper, cell.unit)} | "
                f"{_ratio(cell)} | {_fmt(cell.predicted, cell.unit)} |"
            )
        lines.append("")
    lines += ["## Cells beyond a factor of 1.5, one by one", ""]
    outside = [
        c for c in all_cells if c.ratio is not None and not (1 / FACTOR <= c.ratio <= FACTOR)
    ]
    if not outside:
        lines.append("Every cell is within a factor of 1.5 of the paper.")
    for cell in outside:
        lines.append(
            f"- **{cell.table}, {cell.frequency_hz:g} Hz ±{cell.amplitude_mm:g} mm, {cell.mode}, "
            f"{cell.metric}** (sim {_fmt(cell.simulated, cell.unit)}, paper "
            f"{_fmt(cell.paper, cell.unit)}, ratio {_ratio(cell)}): {_explain(ctx, cell)}"
        )
    lines += [
        "",
        "## What the published gains can and cannot give",
        "",
    ]
    lines += _conclusions(ctx)
    return "\n".join(lines)
