"""The ``headmotion`` command.

Bad input (a config value, a CSV line, an option) is reported as one line on stderr with exit
code 2; no traceback is shown for it.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from headmotion.config import Config, load_config, to_toml
from headmotion.errors import UserError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Head-motion compensation by force control with a disturbance observer (DOB).",
)
config_app = typer.Typer(no_args_is_help=True, help="Inspect the configuration.")
app.add_typer(config_app, name="config")

PresetOption = Annotated[
    str | None,
    typer.Option("--preset", help="Base preset: 'paper' (default) or 'ideal'."),
]
ConfigOption = Annotated[
    Path | None,
    typer.Option("--config", help="Partial TOML applied over the preset.", dir_okay=False),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON to stdout instead of tables.")]

stderr = Console(stderr=True)


def _load(preset: str | None, config_path: Path | None) -> Config:
    return load_config(preset=preset, path=config_path)


def _stdout() -> Console:
    console = Console()
    # tables are wide; when piped, do not wrap them at the default 80 columns
    return console if console.is_terminal else Console(width=160)


def _positive_seconds(option: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"{option} {text!r}: not a number (a positive number of seconds)") from None
    if not math.isfinite(value) or value <= 0.0:
        raise UserError(f"{option} {text}: must be a positive number of seconds")
    return value


def _progress() -> Progress:
    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=stderr,
        transient=True,
    )


@config_app.command("show")
def config_show(preset: PresetOption = None, config: ConfigOption = None) -> None:
    """Print the full configuration as TOML, with units and sources as comments."""
    typer.echo(to_toml(_load(preset, config)), nl=False)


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
    from headmotion.experiments.paper import cases, run_paper_experiment
    from headmotion.io import write_text
    from headmotion.report.figures import fig5, save_figure
    from headmotion.report.markdown import paper_report
    from headmotion.report.tables import render_tables, tables_csv

    settings = _load(preset, config)
    total = 3 * len(cases(settings))
    fig5_case = (settings.experiment.fig5_frequency_hz, settings.experiment.fig5_amplitude_mm)
    if fig5_case not in cases(settings):
        total += 3
    with _progress() as progress:
        task = progress.add_task(f"reproducing ({settings.preset})", total=total)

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
    console = _stdout()
    render_tables(console, run.tables)
    console.print(
        f"Wrote {out / 'tables.json'}, {out / 'tables.csv'}, {out / 'fig5.png'} and "
        f"{out / 'report.md'}."
    )


@app.command()
def simulate(
    mode: Annotated[str, typer.Option("--mode", help="none, force or force+dob.")],
    head_motion: Annotated[
        str,
        typer.Option(
            "--head-motion",
            help="sine:FREQ_HZ:AMP_MM, or a CSV file with header time_s,displacement_mm.",
        ),
    ],
    duration: Annotated[
        str | None,
        typer.Option(
            "--duration",
            help="Simulated seconds (default: experiment.duration_s, or the record's length).",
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

    try:
        selected = Mode.parse(mode)
    except ValueError:
        raise UserError(
            f"--mode {mode!r}: unknown mode (allowed: {', '.join(MODE_LABELS.values())})"
        ) from None
    if out is not None:
        check_timeseries_path(out)
    settings = _load(preset, config)
    motion = parse_head_motion(head_motion)
    record_length = motion.natural_duration_s
    if duration is None:
        seconds = record_length if record_length is not None else settings.experiment.duration_s
    else:
        seconds = _positive_seconds("--duration", duration)
    if record_length is not None and seconds > record_length + 1e-9:
        raise UserError(
            f"--duration {seconds:g}: longer than the head-motion record ({record_length:g} s)"
        )
    if seconds < settings.simulation.control_period_s:
        raise UserError(f"--duration {seconds:g}: shorter than one control period")
    window_start = settings.experiment.window_start_s
    if window_start >= seconds:
        window_start = 0.0
    with _progress() as progress:
        progress.add_task(f"simulating {motion.label}, mode {selected.label}", total=None)
        result = run_simulation(
            settings, selected, motion, seconds, window_start, record=out is not None
        )
    if out is not None:
        write_timeseries(out, RECORD_COLUMNS, result.timeseries)
    summary: dict[str, Any] = result.metrics.summary()
    if json_output:
        typer.echo(json.dumps(summary))
        return
    start, end = result.metrics.window_s
    console = _stdout()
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


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app, turning user errors into one line and exit code 2."""
    command = typer.main.get_command(app)
    try:
        code = command.main(args=argv, prog_name="headmotion", standalone_mode=False)
    except UserError as exc:
        print(f"headmotion: error: {_one_line(str(exc))}", file=sys.stderr)
        sys.exit(2)
    except typer.Abort:
        print("headmotion: aborted", file=sys.stderr)
        sys.exit(130)
    except typer.TyperException as exc:  # usage errors: bad option, missing value, ...
        print(f"headmotion: error: {_one_line(exc.format_message())}", file=sys.stderr)
        sys.exit(exc.exit_code)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
