"""``headmotion design``: loops in frequency, Remarks 1-2, robustness, Q-filter and PID tuning."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from headmotion.cli.app import (
    ConfigOption,
    JsonOption,
    PresetOption,
    app,
    first_run,
    noted,
    positive_number,
    progress_bar,
    stdout_console,
    stdout_is_terminal,
)
from headmotion.config import Config, load_config
from headmotion.errors import UserError

design_app = typer.Typer(
    help="Loop analysis of the configured design: margins, Remarks 1-2, robustness map.",
)
app.add_typer(design_app, name="design")

OutOption = Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)]


def run_design(config: Config) -> dict[str, Any]:
    """Summary, robustness map and simulator cross-check, with progress on stderr."""
    with progress_bar() as progress:
        task = progress.add_task("loading the analysis…", total=None)
        progress.refresh()
        from headmotion.analysis.design import FORCE_MODES, design_summary
        from headmotion.analysis.robustness import robustness_map, stiffness_robustness
        from headmotion.experiments.robustness import cross_check
        from headmotion.sim.kernel import run_scenario

        design = config.design
        progress.update(task, description="loop analysis of every mode")
        summary = design_summary(config)
        points = design.stiffness_points * design.damping_points
        progress.update(task, description="robustness map", total=points, completed=0)
        robustness = robustness_map(config, on_point=lambda: progress.advance(task))
        with first_run([run_scenario], "design") as note:
            progress.update(
                task,
                description=noted("simulator cross-check", note),
                total=len(design.cross_check_points),
                completed=0,
            )
            progress.refresh()
            checks = cross_check(config, on_point=lambda: progress.advance(task))
        progress.update(task, description="stiffness robustness of every mode")
        per_mode = stiffness_robustness(config, FORCE_MODES)
    return {
        **summary,
        "robustness": {**robustness, "cross_check": checks},
        "stiffness_robustness": per_mode,
    }


def _write_design_outputs(config: Config, result: dict[str, Any], out: Path) -> list[Path]:
    from headmotion.analysis.design import frequency_grid
    from headmotion.analysis.loops import LoopModels
    from headmotion.io import write_text
    from headmotion.report import design as figures
    from headmotion.report.figures import save_figure

    models = LoopModels.from_config(config)
    grid = frequency_grid(config)
    robustness = result["robustness"]
    outputs = {
        "inner_loop.png": figures.inner_loop_figure(models, grid, result),
        "q_filter.png": figures.q_filter_figure(config, models, grid, result),
        "outer_loop.png": figures.outer_loop_figure(models, grid, result),
        "disturbance_to_force.png": figures.disturbance_figure(
            result, config.experiment.frequencies_hz
        ),
        "robustness.png": figures.robustness_figure(robustness, robustness["cross_check"]),
    }
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, figure in outputs.items():
        save_figure(figure, out / name)
        written.append(out / name)
    write_text(out / "design.json", json.dumps(result, indent=2) + "\n")
    write_text(
        out / "design.md",
        figures.design_markdown(result, robustness, robustness["cross_check"]),
    )
    return [*written, out / "design.json", out / "design.md"]


def _print_summary(result: dict[str, Any]) -> None:
    console = stdout_console()
    table = Table(title="Design check", title_justify="left", show_header=False)
    table.add_column("item")
    table.add_column("value")
    inner = result["inner_loop"]
    table.add_row(
        "inner loop C_m P_m",
        f"crossover {inner['crossover_hz']:.2f} Hz, PM {inner['phase_margin_deg']:.1f}°, "
        f"G_m bandwidth {inner['bandwidth_hz']:.2f} Hz",
    )
    table.add_row("f_gmc (Remark 2)", f"{result['f_gmc_hz']:.2f} Hz = {result['f_gmc_definition']}")
    q = result["q_filter"]
    table.add_row("Q-filter", f"f_n {q['fn_hz']:g} Hz, q {q['q']:g}, f_c {q['cutoff_hz']:.3f} Hz")
    for key, text in (("remark1", "f_c > disturbance bandwidth"), ("remark2", "f_c < f_gmc")):
        remark = result[key]
        verdict = "[green]pass[/]" if remark["pass"] else "[red]FAIL[/]"
        table.add_row(f"{key} ({text})", f"{verdict}, ratio {remark['ratio']:.2f}")
    for mode, m in result["outer_loop"].items():
        pm = m["phase_margin_deg"]
        state = "stable" if m["stable"] else "[red]UNSTABLE[/]"
        crossover = "-" if m["crossover_hz"] is None else f"{m['crossover_hz']:.2f} Hz"
        table.add_row(
            f"outer loop, {mode}",
            f"crossover {crossover}, PM {'-' if pm is None else f'{pm:.1f}°'}, {state}",
        )
    noise = result["noise_gain"]
    table.add_row(
        "noise to x_ref",
        f"{noise['x_ref_rms_um_force+dob']:.2f} µm RMS with DOB "
        f"({noise['x_ref_rms_um_force']:.2f} µm without); "
        + ", ".join(
            f"{mode} {noise[f'x_ref_rms_um_{mode}']:.2f}"
            for mode in result["outer_loop"]
            if mode not in ("force", "force+dob")
        ),
    )
    robustness = result["robustness"]
    agree = sum(p["predicted_stable"] == p["simulated_stable"] for p in robustness["cross_check"])
    table.add_row(
        "robustness (force+dob)",
        f"stable on {100 * robustness['stable_fraction']:.0f}% of the membrane grid; simulator "
        f"agrees at {agree}/{len(robustness['cross_check'])} points",
    )
    for mode, entry in result["stiffness_robustness"].items():
        low, high = entry["stiffness_range"]
        verdict = "stable" if entry["stable"] else "[red]UNSTABLE[/]"
        table.add_row(
            f"P_f = k P_fn, k {low:g}-{high:g}, {mode}",
            f"{verdict} (rightmost pole {entry['rightmost_pole_real']:.3f} 1/s)",
        )
    console.print(table)


@design_app.callback(invoke_without_command=True)
def design(
    ctx: typer.Context,
    preset: PresetOption = None,
    config: ConfigOption = None,
    out: OutOption = Path("design-out"),
    json_output: JsonOption = False,
) -> None:
    """Analyse the configured design; subcommands propose a Q-filter or tune the PID."""
    if ctx.invoked_subcommand is not None:
        return
    settings = load_config(preset=preset, path=config)
    result = run_design(settings)
    written = _write_design_outputs(settings, result, out)
    if json_output:
        typer.echo(json.dumps(result, indent=2))
        return
    _print_summary(result)
    stdout_console().print("Wrote " + ", ".join(str(p) for p in written) + ".")


@design_app.command("q-filter")
def q_filter(
    disturbance_bandwidth: Annotated[
        str,
        typer.Option("--disturbance-bandwidth", help="Head-motion bandwidth in Hz.", metavar="HZ"),
    ],
    preset: PresetOption = None,
    config: ConfigOption = None,
    out: OutOption = Path("design-out"),
    json_output: JsonOption = False,
) -> None:
    """Propose f_n and q meeting Remarks 1-2, with the lag/noise trade-off, as a config fragment."""
    from headmotion.analysis.design import propose_q_filter
    from headmotion.report.design import q_design_figure
    from headmotion.report.figures import save_figure

    bandwidth = positive_number("--disturbance-bandwidth", disturbance_bandwidth, "Hz")
    settings = load_config(preset=preset, path=config)
    result = propose_q_filter(settings, bandwidth)
    chosen = result["proposal"]
    if chosen is None:
        raise UserError(
            f"--disturbance-bandwidth {bandwidth:g}: no Q-filter with q in "
            f"design.q_candidates = {settings.design.q_candidates} keeps |1 - Q| at "
            f"{bandwidth:g} Hz within design.estimation_error_target = "
            f"{settings.design.estimation_error_target:g} and its cutoff below f_gmc = "
            f"{result['f_gmc_hz']:.2f} Hz"
        )
    fragment = (
        f"# proposed by headmotion design q-filter --disturbance-bandwidth {bandwidth:g}\n"
        f"# f_c = {chosen['cutoff_hz']:.3f} Hz, |1 - Q| at {bandwidth:g} Hz = "
        f"{chosen['estimation_error']:.4f}, noise gain {chosen['noise_gain_mm_per_n']:.4f} mm/N\n"
        "[dob]\n"
        f"natural_frequency_hz = {chosen['fn_hz']:.4g}\n"
        f"quality_factor = {chosen['q']!r}\n"
        f"disturbance_bandwidth_hz = {bandwidth!r}\n"
    )
    out.mkdir(parents=True, exist_ok=True)
    save_figure(q_design_figure(result), out / "q_filter_tradeoff.png")
    if json_output:
        typer.echo(json.dumps({**result, "fragment": fragment}, indent=2))
        return
    if not stdout_is_terminal():  # redirected to a file: the config fragment, as TOML
        typer.echo(fragment, nl=False)
        return
    console = stdout_console()
    table = Table(
        title=f"Least-noise Q-filter per q: Remarks 1-2 met, |1 - Q({bandwidth:g} Hz)| ≤ "
        f"{settings.design.estimation_error_target:g}",
        title_justify="left",
    )
    for name in ("q", "f_n (Hz)", "f_c (Hz)", "|1 - Q| at bandwidth", "noise gain (mm/N)"):
        table.add_column(name, justify="right")
    for q in settings.design.q_candidates:
        rows = [c for c in result["candidates"] if c["q"] == q and c["feasible"]]
        if not rows:
            table.add_row(f"{q:g}", "-", "-", "-", "none feasible")
            continue
        best = min(rows, key=lambda c: c["noise_gain_mm_per_n"])
        table.add_row(
            f"{q:g}",
            f"{best['fn_hz']:.3f}",
            f"{best['cutoff_hz']:.3f}",
            f"{best['estimation_error']:.4f}",
            f"{best['noise_gain_mm_per_n']:.4f}",
        )
    console.print(table)
    console.print("Lower f_n lowers the noise gain but raises the estimation lag |1 - Q|.")
    console.print(fragment, end="", markup=False, highlight=False)
    console.print(f"Wrote {out / 'q_filter_tradeoff.png'}.")


def _weights(text: str) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UserError(
            f"--q {text!r}: expected three numbers separated by commas, e.g. 25600,1529,0.019073"
        ) from None
    if len(values) != 3 or any(not math.isfinite(v) or v < 0.0 for v in values) or values[0] == 0:
        raise UserError(
            f"--q {text!r}: needs three finite weights for [int e, e, de/dt], all >= 0 and the "
            "first > 0"
        )
    return values


@design_app.command("tune-pid")
def tune_pid(
    q: Annotated[
        str | None,
        typer.Option(
            "--q",
            help="LQR state weights for [int e, e, de/dt], comma-separated.",
            metavar="Q1,Q2,Q3",
        ),
    ] = None,
    r: Annotated[
        str | None, typer.Option("--r", help="LQR input weight.", metavar="NUMBER")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Write the config fragment (TOML) to this file.", dir_okay=False
        ),
    ] = None,
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """LQR tuning of the motion PID from the stage model, as a config fragment (TOML).

    On a terminal it prints the gains and the fragment; redirected (``> pid.toml``) it prints
    the fragment alone, as TOML; ``--out FILE`` writes the fragment there.
    """
    from headmotion.analysis.design import Margins
    from headmotion.analysis.loops import LoopModels
    from headmotion.config import with_overrides
    from headmotion.control.tuning import motion_gains

    settings = load_config(preset=preset, path=config)
    motion = settings.motion_controller
    weights = _weights(q) if q is not None else motion.lqr_state_weights
    input_weight = (
        positive_number("--r", r, "(a weight)") if r is not None else motion.lqr_input_weight
    )
    tuned = with_overrides(
        settings,
        {"motion_controller": {"lqr_state_weights": weights, "lqr_input_weight": input_weight}},
    )
    gains = motion_gains(tuned)
    margins = Margins.of(LoopModels.from_config(tuned).inner_open_loop)
    stage = tuned.stage
    fragment = (
        f"# LQR for P_m(s) = {stage.gain_mm_per_v_s2:g}/(s (s + {stage.pole_rad_s:g})) mm/V\n"
        f"# Kpm = {gains.kp:.6g} V/mm, Kim = {gains.ki:.6g} V/(mm s), Kdm = {gains.kd:.6g} V s/mm\n"
        f"# inner loop: crossover {margins.crossover_hz or math.nan:.2f} Hz, phase margin "
        f"{margins.phase_margin_deg or math.nan:.1f} deg\n"
        "[motion_controller]\n"
        f"lqr_state_weights = [{', '.join(repr(float(w)) for w in weights)}]\n"
        f"lqr_input_weight = {float(input_weight)!r}\n"
    )
    if out is not None:
        from headmotion.io import write_text

        write_text(out, fragment)
    if json_output:
        typer.echo(
            json.dumps(
                {
                    "kp_v_per_mm": gains.kp,
                    "ki_v_per_mm_s": gains.ki,
                    "kd_v_s_per_mm": gains.kd,
                    "riccati": gains.riccati.tolist(),
                    "sliding_weights": gains.sliding_weights.tolist(),
                    "inner_loop": margins.as_dict(),
                    "fragment": fragment,
                },
                indent=2,
            )
        )
        return
    if out is None and not stdout_is_terminal():  # redirected to a file: the fragment, as TOML
        typer.echo(fragment, nl=False)
        return
    console = stdout_console()
    table = Table(title="LQR-tuned motion PID", title_justify="left")
    for column in ("gain", "value", "unit"):
        table.add_column(column)
    table.add_row("Kpm", f"{gains.kp:.6g}", "V/mm")
    table.add_row("Kim", f"{gains.ki:.6g}", "V/(mm s)")
    table.add_row("Kdm", f"{gains.kd:.6g}", "V s/mm")
    console.print(table)
    if margins.crossover_hz is not None and margins.phase_margin_deg is not None:
        console.print(
            f"Inner loop: crossover {margins.crossover_hz:.2f} Hz, phase margin "
            f"{margins.phase_margin_deg:.1f}°."
        )
    if out is not None:
        console.print(f"Wrote the config fragment to {out} (use it with --config {out}).")
    else:
        console.print(fragment, end="", markup=False, highlight=False)
