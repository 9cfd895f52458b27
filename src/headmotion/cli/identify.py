"""Commands for system identification: ``identify``, ``excite`` and ``stage-run``.

``headmotion excite`` writes an excitation (a head motion for the membrane, a stage command for
the stage), ``headmotion stage-run`` plays a stage command on the simulated stage open loop, and
``headmotion identify`` fits P_f or P_m to a log and writes a config fragment and a figure.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from headmotion.cli.app import (
    SECONDS,
    ConfigOption,
    JsonOption,
    PresetOption,
    app,
    stdout_console,
)
from headmotion.errors import UserError

if TYPE_CHECKING:
    from headmotion.analysis.identify import Identification


def warn(message: str) -> None:
    """Print a one-line warning on stderr."""
    typer.echo(f"headmotion: warning: {' '.join(message.split())}", err=True)


def _seconds(option: str, text: str | None) -> float | None:
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"{option} {text!r}: not a number (a time in seconds)") from None
    if not math.isfinite(value) or value < 0.0:
        raise UserError(f"{option} {text}: must be a finite time >= 0 s")
    return value


# --------------------------------------------------------------------------------------------
# identify


def _print_result(result: Identification, written: list[Path]) -> None:
    from rich.table import Table

    console = stdout_console()
    unit = f"{result.output_unit}/{result.input_unit}"
    console.print(
        f"{result.model} of order {result.structure.label}: {result.transfer_function_text()} "
        f"{unit}"
    )
    console.print(
        f"  from {result.source}: {result.n_samples} samples, {result.start_s:g}-"
        f"{result.end_s:g} s at {1.0 / result.sample_period_s:g} Hz"
    )
    table = Table(box=None, pad_edge=False)
    for column in ("parameter", "value", "std. error", "relative"):
        table.add_column(column, justify="left" if column == "parameter" else "right")
    for name, (value, stderr) in result.parameters.items():
        relative = 100.0 * stderr / abs(value) if value else math.inf
        table.add_row(name, f"{value:.6g}", f"{stderr:.3g}", f"{relative:.3g} %")
    console.print(table)
    q = result.quality
    line = (
        f"  fit: {q.nrms_fit_pct:.2f} % normalised RMS fit (estimation data)"
        + (
            f", {q.validation_fit_pct:.2f} % on the validation data"
            if q.validation_fit_pct is not None
            else ""
        )
        + f"; residual RMS {q.residual_rms:.4g} {result.output_unit}; frequency-response error "
        f"{q.frf_error_pct:.2f} %"
    )
    console.print(line)
    if written:
        console.print(f"Wrote {' and '.join(str(p) for p in written)}.")
    fragment = [p for p in written if p.suffix == ".toml"]
    if fragment:
        console.print(f"Use it with: headmotion reproduce --config {fragment[0]}")


@app.command()
def identify(
    data: Annotated[
        Path, typer.Option("--data", help="Log (.csv or .parquet) in the simulate --out format.")
    ],
    model: Annotated[str, typer.Option("--model", help="membrane or stage.")],
    order: Annotated[
        str | None,
        typer.Option(
            "--order",
            help="membrane: N or M/N (default 1/2); stage: poles besides the integrator "
            "(default 1).",
        ),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)] = Path(
        "identify-out"
    ),
    validate: Annotated[
        Path | None,
        typer.Option("--validate", help="A second log on which the fit is also scored."),
    ] = None,
    start: Annotated[
        str | None,
        typer.Option("--start", help="Use only samples from this time (s).", metavar=SECONDS),
    ] = None,
    end: Annotated[
        str | None,
        typer.Option("--end", help="Use only samples up to this time (s).", metavar=SECONDS),
    ] = None,
    detrend: Annotated[
        bool,
        typer.Option(
            "--detrend", help="Also fit a quadratic output drift (sensor drift, stage creep)."
        ),
    ] = False,
    json_output: JsonOption = False,
) -> None:
    """Fit the membrane P_f(s) or the stage P_m(s) to a log; write a config fragment and a PNG."""
    from headmotion.analysis.identify import identify_file, parse_order, write_config_fragment
    from headmotion.report.figures import save_figure
    from headmotion.report.identify import fit_figure

    parse_order(model, order)  # reject a bad --model/--order before reading anything
    result = identify_file(
        data, model, order, _seconds("--start", start), _seconds("--end", end), validate, detrend
    )
    written: list[Path] = []
    out.mkdir(parents=True, exist_ok=True)
    if result.has_config_fragment:
        fragment = out / f"identified-{result.model}.toml"
        write_config_fragment(fragment, result)
        written.append(fragment)
    figure_path = out / f"identified-{result.model}.png"
    save_figure(fit_figure(result), figure_path)
    written.append(figure_path)
    for message in result.warnings:
        warn(message)
    if not result.has_config_fragment:
        warn(
            f"no config fragment: the config's stage model is b/(s(s+a)) (order 1), not order "
            f"{result.structure.label}"
        )
    if json_output:
        summary: dict[str, Any] = result.summary()
        summary["files"] = [str(p) for p in written]
        typer.echo(json.dumps(summary))
        return
    _print_result(result, written)


# --------------------------------------------------------------------------------------------
# excite


@app.command()
def excite(
    amplitude: Annotated[
        float,
        typer.Option(
            "--amplitude", help="Peak of the signal: mm (membrane head motion) or V (stage)."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="CSV file to write.", dir_okay=False)],
    target: Annotated[
        str, typer.Option("--target", help="membrane (head motion) or stage (command).")
    ] = "membrane",
    kind: Annotated[str, typer.Option("--kind", help="chirp or multisine.")] = "chirp",
    f_min: Annotated[
        float | None,
        typer.Option("--f-min", help="Lowest frequency, Hz (membrane 0.05, stage 1)."),
    ] = None,
    f_max: Annotated[
        float | None,
        typer.Option("--f-max", help="Highest frequency, Hz (membrane 10, stage 200)."),
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Seconds (membrane 60, stage 20).")
    ] = None,
    sample_rate: Annotated[
        float | None,
        typer.Option("--sample-rate", help="Samples per second (default: the control rate)."),
    ] = None,
    sweep: Annotated[str, typer.Option("--sweep", help="Chirp sweep: log or linear.")] = "log",
    resolution: Annotated[
        float | None,
        typer.Option("--resolution", help="Multisine line spacing, Hz (default: --f-min)."),
    ] = None,
    fade: Annotated[float, typer.Option("--fade", help="Raised-cosine fade in and out, s.")] = 0.0,
    margin: Annotated[
        float,
        typer.Option(
            "--margin", help="Membrane: warn when the force falls below this share of the preload."
        ),
    ] = 0.25,
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """Write an identification excitation: a head motion (membrane) or a stage command (stage)."""
    from headmotion.config import load_config
    from headmotion.experiments import excitation as ex

    if target not in ex.TARGETS:
        raise UserError(f"--target {target!r}: unknown target (allowed: {', '.join(ex.TARGETS)})")
    if kind not in ex.KINDS:
        raise UserError(f"--kind {kind!r}: unknown kind (allowed: {', '.join(ex.KINDS)})")
    if out.suffix.lower() != ".csv":
        raise UserError(f"--out {out}: unknown extension '{out.suffix}' (allowed: .csv)")
    settings = load_config(preset=preset, path=config)
    defaults = ex.DEFAULTS[target]
    low = defaults.f_min_hz if f_min is None else f_min
    high = defaults.f_max_hz if f_max is None else f_max
    seconds = defaults.duration_s if duration is None else duration
    rate = settings.control_rate_hz if sample_rate is None else sample_rate
    if kind == "chirp":
        signal = ex.chirp(amplitude, low, high, seconds, rate, sweep, fade)
    else:
        step = low if resolution is None else resolution
        signal = ex.multisine(amplitude, low, high, step, seconds, rate, fade)
    summary: dict[str, Any] = {
        "target": target,
        "kind": signal.kind,
        "description": signal.description,
        "samples": int(signal.times_s.size),
        "duration_s": signal.duration_s,
        "sample_rate_hz": signal.sample_rate_hz,
        "peak": signal.peak,
        "rms": signal.rms,
        "crest_factor": signal.crest_factor,
        "file": str(out),
    }
    if target == "membrane":
        prediction, warnings = ex.check_membrane_excitation(signal, settings, margin)
        summary.update(
            preload_n=prediction.preload_n,
            preload_indentation_mm=prediction.indentation_mm,
            min_force_n=prediction.min_force_n,
            max_amplitude_mm=prediction.max_amplitude_mm,
        )
        ex.write_head_motion_csv(out, signal)
        lines = [
            f"  predicted force >= {prediction.min_force_n:.4g} N (preload {prediction.preload_n:g}"
            f" N, {1000 * prediction.indentation_mm:.3g} um indentation); contact is kept up to "
            f"--amplitude {prediction.max_amplitude_mm:.3g} mm",
            f"Next: headmotion simulate --mode none --head-motion {out} --out log.csv",
        ]
    else:
        excursion, warnings = ex.check_stage_excitation(signal, settings)
        summary.update(predicted_excursion_mm=excursion.peak_mm)
        ex.write_command_csv(out, signal)
        lines = [
            f"  open loop the stage moves up to {excursion.peak_mm:.3g} mm (travel "
            f"±{excursion.half_travel_mm:g} mm)",
            f"Next: headmotion stage-run --command {out} --out stage-log.csv (simulator), or play "
            "it open loop on the rig and log t_s, u_v, x_mm",
        ]
    for message in warnings:
        warn(message)
    summary["warnings"] = warnings
    if json_output:
        typer.echo(json.dumps(summary))
        return
    console = stdout_console()
    console.print(f"{signal.description} ({target}), crest factor {signal.crest_factor:.3g}")
    for line in lines[:-1]:
        console.print(line)
    console.print(f"Wrote {out}.")
    console.print(lines[-1])


# --------------------------------------------------------------------------------------------
# stage-run


@app.command("stage-run")
def stage_run(
    command: Annotated[
        Path, typer.Option("--command", help="Command CSV with header time_s,command_v.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Log file: .csv or .parquet.")],
    seed: Annotated[
        int | None, typer.Option("--seed", help="Encoder-noise seed (default: simulation.seed).")
    ] = None,
    friction: Annotated[
        bool, typer.Option("--friction", help="Keep the config's stage friction, as on a rig.")
    ] = False,
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """Drive the simulated stage open loop (friction off by default) with a command; write a log."""
    import numpy as np

    from headmotion.config import load_config
    from headmotion.experiments.excitation import read_command_csv, stage_open_loop_log
    from headmotion.io import check_timeseries_path, write_timeseries
    from headmotion.sim.kernel import RECORD, RECORD_COLUMNS

    check_timeseries_path(out)
    if seed is not None and seed < 0:
        raise UserError(f"--seed {seed}: must be >= 0")
    settings = load_config(preset=preset, path=config)
    times, values = read_command_csv(command)
    record = stage_open_loop_log(
        settings, times, values, seed, f"command file {command}", friction=friction
    )
    write_timeseries(out, RECORD_COLUMNS, record)
    excursion = float(np.ptp(record[:, RECORD.x_mm]))
    if json_output:
        typer.echo(
            json.dumps(
                {"samples": int(record.shape[0]), "excursion_mm": excursion, "file": str(out)}
            )
        )
        return
    console = stdout_console()
    console.print(
        f"stage driven open loop (friction {'on' if friction else 'off'}) for "
        f"{record.shape[0]} control periods; x spans {excursion:.4g} mm"
    )
    console.print(f"Wrote {out}.")
    console.print(f"Next: headmotion identify --data {out} --model stage")
