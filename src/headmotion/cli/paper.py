"""Commands for the paper's system: ``config show``, ``reproduce`` and ``simulate``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from headmotion.cli.app import (
    SECONDS,
    ConfigOption,
    JsonOption,
    PresetOption,
    app,
    config_app,
    first_run,
    noted,
    positive_number,
    progress_bar,
    stdout_console,
    working,
)
from headmotion.cli.procedure import BEST, resolve_mode
from headmotion.config import load_config, to_toml
from headmotion.control.cascade import MODE_LABELS
from headmotion.errors import UserError
from headmotion.plant.head import HEAD_MOTION_HELP


@config_app.command("show")
def config_show(preset: PresetOption = None, config: ConfigOption = None) -> None:
    """Print the full configuration as TOML, with units and sources as comments."""
    typer.echo(to_toml(load_config(preset=preset, path=config)), nl=False)


@app.command()
def reproduce(
    preset: PresetOption = None,
    config: ConfigOption = None,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)] = Path(
        "reproduce-out"
    ),
    json_output: JsonOption = False,
) -> None:
    """Run the paper's six sine cases in every mode: Tables 1-2, Fig. 5 and report.md."""
    with working("loading the simulator…"):
        from headmotion.experiments.paper import run_paper_experiment
        from headmotion.io import write_text
        from headmotion.report.figures import fig5, save_figure
        from headmotion.report.markdown import paper_report
        from headmotion.report.tables import render_tables, tables_csv
        from headmotion.sim.kernel import run_scenario

    settings = load_config(preset=preset, path=config)
    total = 3 * len(settings.experiment.sine_cases)
    fig5_case = (settings.experiment.fig5_frequency_hz, settings.experiment.fig5_amplitude_mm)
    if fig5_case not in settings.experiment.sine_cases:
        total += 3
    with first_run([run_scenario], "reproduce") as note, progress_bar() as progress:
        task = progress.add_task(noted(f"reproducing ({settings.preset})", note), total=total)
        progress.refresh()

        def advance(description: str) -> None:
            progress.update(task, advance=1, description=f"reproducing: {description}")

        run = run_paper_experiment(settings, on_run=advance)
        progress.update(task, description="writing figures and report")
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "tables.json", json.dumps(run.tables, indent=2) + "\n")
        write_text(out / "tables.csv", tables_csv(run.tables))
        save_figure(fig5(run.fig5, *fig5_case), out / "fig5.png")
        write_text(out / "report.md", paper_report(settings, run))
    if json_output:
        typer.echo(json.dumps(run.tables, indent=2))
        return
    console = stdout_console()
    render_tables(console, run.tables)
    console.print(
        f"Wrote {out / 'tables.json'}, {out / 'tables.csv'}, {out / 'fig5.png'} and "
        f"{out / 'report.md'}."
    )


@app.command()
def simulate(
    mode: Annotated[
        str,
        typer.Option(
            "--mode",
            help=", ".join(MODE_LABELS.values()) + ", or best (procedure.recommended_mode).",
        ),
    ],
    head_motion: Annotated[
        str,
        typer.Option(
            "--head-motion",
            help=HEAD_MOTION_HELP + ".",
        ),
    ],
    duration: Annotated[
        str | None,
        typer.Option(
            "--duration",
            help="Simulated seconds (default: experiment.duration_s, or the record's length).",
            metavar=SECONDS,
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Time series file: .csv or .parquet.")
    ] = None,
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """Run one closed-loop simulation, print its metrics and optionally write the time series."""
    from headmotion.control.cascade import MODE_LABELS, Mode
    from headmotion.io import check_timeseries_path, write_timeseries
    from headmotion.plant.head import parse_head_motion
    from headmotion.sim.kernel import RECORD_COLUMNS
    from headmotion.sim.scenario import simulate as run_simulation

    if mode != BEST:
        try:
            Mode.parse(mode)
        except ValueError:
            raise UserError(
                f"--mode {mode!r}: unknown mode (allowed: {', '.join(MODE_LABELS.values())}, best)"
            ) from None
    if out is not None:
        check_timeseries_path(out)
    settings = load_config(preset=preset, path=config)
    selected = resolve_mode(mode, settings, allow_none=True)
    motion = parse_head_motion(head_motion)
    record_length = motion.natural_duration_s
    if duration is None:
        seconds = record_length if record_length is not None else settings.experiment.duration_s
    else:
        seconds = positive_number("--duration", duration)
    if record_length is not None and seconds > record_length + 1e-9:
        raise UserError(
            f"--duration {seconds:g}: longer than the head-motion record ({record_length:g} s)"
        )
    if seconds < settings.simulation.control_period_s:
        raise UserError(f"--duration {seconds:g}: shorter than one control period")
    window_start = settings.experiment.window_start_s
    if window_start >= seconds:
        window_start = 0.0
    from headmotion.sim.kernel import run_scenario

    with first_run([run_scenario], "simulate") as note, progress_bar() as progress:
        progress.add_task(
            noted(f"simulating {motion.label}, mode {selected.label}", note), total=None
        )
        progress.refresh()
        result = run_simulation(
            settings, selected, motion, seconds, window_start, record=out is not None
        )
    if out is not None:
        write_timeseries(out, RECORD_COLUMNS, result.timeseries)
    summary: dict[str, Any] = {"mode": selected.label, **result.metrics.summary()}
    if json_output:
        typer.echo(json.dumps(summary))
        return
    start, end = result.metrics.window_s
    console = stdout_console()
    console.print(f"{motion.label}, mode {selected.label}, metrics over {start:g}-{end:g} s")
    m = result.metrics
    console.print(
        f"  force error (measured): RMS {m.rms_force_error_n:.5f} N, "
        f"max {m.max_force_error_n:.5f} N"
    )
    console.print(
        f"  force error (true):     RMS {m.rms_true_force_error_n:.5f} N, "
        f"max {m.max_true_force_error_n:.5f} N"
    )
    console.print(
        f"  estimation error d_hat - d: RMS {m.rms_estimation_error_um:.2f} µm, "
        f"max {m.max_estimation_error_um:.2f} µm"
    )
    console.print(f"  contact lost: {m.contact_lost_s:.3f} s")
    if out is not None:
        console.print(f"Wrote {out}.")
