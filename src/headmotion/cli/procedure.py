"""The procedure and its safety: ``procedure``, ``faults`` and ``success-rate``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from headmotion.cli.app import (
    INTEGER,
    ConfigOption,
    JsonOption,
    PresetOption,
    app,
    first_run,
    noted,
    progress_bar,
    stdout_console,
    working,
)
from headmotion.config import FAULT_KINDS, Config, load_config
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.plant.head import HEAD_MOTION_HELP

PROCEDURE_MODES = tuple(m.label for m in Mode if m != Mode.NONE)
WithOption = Annotated[
    str | None,
    typer.Option(
        "--with",
        help="Hardware measures fitted, comma-separated: second-sensor (a second, diverse "
        "force channel, cross-checked), breakaway (a passive mount that slides at "
        "safety.breakaway_force_n). Default: none, as on the paper's mock-up.",
    ),
]


BEST = "best"
"""``--mode best``: the configured ``procedure.recommended_mode``."""


def compensation_mode(text: str, allow_none: bool = False, with_best: bool = False) -> Mode:
    """``--mode``: a mode that holds a contact force (or any mode, with ``allow_none``);
    ``with_best`` lists ``best`` among the allowed where the command resolves it."""
    allowed = tuple(m.label for m in Mode) if allow_none else PROCEDURE_MODES
    if text not in allowed:
        need = "unknown mode " if allow_none else "the procedure needs a compensation mode "
        listed = (*allowed, BEST) if with_best else allowed
        raise UserError(f"--mode {text!r}: {need}(allowed: {', '.join(listed)})")
    return Mode.parse(text)


def resolve_mode(text: str, settings: Config, allow_none: bool = False) -> Mode:
    """``--mode``, with ``best`` resolved to the configured recommended mode.

    Parameters
    ----------
    text
        The option's value: a mode's label or ``best``.
    settings
        The configuration (``procedure.recommended_mode``).
    allow_none
        Whether ``none`` is allowed.

    Returns
    -------
    Mode
        The mode.

    Raises
    ------
    UserError
        For an unknown mode, or a recommended mode that is none of the procedure's.
    """
    if text != BEST:
        return compensation_mode(text, allow_none, with_best=True)
    recommended = settings.procedure.recommended_mode
    if recommended not in PROCEDURE_MODES:
        raise UserError(
            f"config: procedure.recommended_mode = {recommended!r} is not a compensation mode "
            f"(allowed: {', '.join(PROCEDURE_MODES)})"
        )
    return Mode.parse(recommended)


def check_mode_text(text: str, allow_none: bool = False) -> None:
    """Reject a bad ``--mode`` before any config is read (``best`` is resolved later)."""
    if text != BEST:
        compensation_mode(text, allow_none, with_best=True)


def count_option(option: str, text: str, low: int = 1) -> int:
    """A whole number of at least ``low``."""
    try:
        value = int(text)
    except ValueError:
        raise UserError(f"{option} {text!r}: not a whole number") from None
    if value < low:
        raise UserError(f"{option} {value}: must be at least {low}")
    return value


ModeOption = Annotated[
    str,
    typer.Option(
        "--mode",
        help="Compensation from the touch on: "
        + ", ".join(PROCEDURE_MODES)
        + ", or best (procedure.recommended_mode).",
    ),
]
HeadMotionOption = Annotated[
    str | None,
    typer.Option(
        "--head-motion",
        help=HEAD_MOTION_HELP + " (default: procedure.head_motion).",
    ),
]


def procedure_document(result: Any, mode: str) -> dict[str, Any]:
    """The procedure's summary with the mode it ran in (``--mode best`` resolved)."""
    return {"mode": mode, **result.summary()}


def _procedure_outputs(
    settings: Config, result: Any, mode: str, title: str, out: Path
) -> list[Path]:
    from headmotion.io import write_text, write_timeseries
    from headmotion.report.figures import save_figure
    from headmotion.report.procedure import procedure_figure
    from headmotion.sim.procedure import RECORD_COLUMNS

    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "procedure.json", out / "procedure.png", out / "timeseries.parquet"]
    write_text(paths[0], json.dumps(procedure_document(result, mode), indent=2) + "\n")
    save_figure(procedure_figure(result, settings, title), paths[1])
    write_timeseries(paths[2], RECORD_COLUMNS, result.timeseries)
    return paths


@app.command()
def procedure(
    mode: ModeOption = "force+dob",
    head_motion: HeadMotionOption = None,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            "--fault",
            help="KIND@TIME_S[:MAGNITUDE], repeatable (faults combine). KIND: "
            + ", ".join(FAULT_KINDS)
            + ".",
        ),
    ] = None,
    measures: WithOption = None,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)] = Path(
        "procedure-out"
    ),
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """Simulate the whole procedure (a)-(e) under the safety supervisor, with faults."""
    with working("loading the simulator…"):
        from headmotion.plant.faults import parse_fault
        from headmotion.plant.head import parse_head_motion
        from headmotion.procedure.controller import check_procedure_config
        from headmotion.report.procedure import timeline_table
        from headmotion.sim.procedure import run_procedure, simulate_procedure

    from headmotion.experiments.faults import parse_measures, with_measures

    check_mode_text(mode)
    settings = with_measures(load_config(preset=preset, path=config), parse_measures(measures))
    selected = resolve_mode(mode, settings)
    check_procedure_config(settings)
    motion = parse_head_motion(head_motion or settings.procedure.head_motion)
    faults = [parse_fault(spec, settings, settings.procedure.timeout_s) for spec in fault or []]
    with first_run([run_procedure], "procedure") as note, progress_bar() as progress:
        progress.add_task(noted(f"procedure, {selected.label}, {motion.label}", note), total=None)
        progress.refresh()  # on the screen before the compilation holds the interpreter
        result = simulate_procedure(settings, selected, motion, faults, record=True)
    title = f"Procedure, {selected.label}, {motion.label}"
    if faults:
        title += ", faults " + " ".join(f.label for f in faults)
    paths = _procedure_outputs(settings, result, selected.label, title, out)
    if json_output:
        typer.echo(json.dumps(procedure_document(result, selected.label)))
        return
    console = stdout_console()
    if mode == BEST:
        console.print(f"--mode best: {selected.label} (procedure.recommended_mode)")
    console.print(timeline_table(result))
    for detection in result.detections:
        seen = (
            "never showed"
            if not detection.observable
            else (
                f"detected at {detection.detected_s:.3f} s ({detection.latency_samples} samples)"
                if detection.detected_s is not None
                else "NOT DETECTED"
            )
        )
        console.print(f"fault {detection.fault.label}: injected {detection.injected_s:g} s, {seen}")
    verdict = "[green]SUCCESS[/green]" if result.success else "[red]FAILED[/red]"
    console.print(
        f"{verdict}: {result.reason}. Final state {result.final_state}; largest true force "
        f"{result.max_true_force_n:.3f} N (limit {settings.supervisor.force_limit_n} N)."
    )
    console.print(f"Wrote {', '.join(str(p) for p in paths)}.")


@app.command()
def faults(
    runs: Annotated[
        str, typer.Option("--runs", help="Number of procedures, one fault each.", metavar=INTEGER)
    ],
    seed: Annotated[str, typer.Option("--seed", help="Campaign seed.", metavar=INTEGER)] = "1",
    mode: ModeOption = "force+dob",
    head_motion: HeadMotionOption = None,
    envelope: Annotated[
        str,
        typer.Option(
            "--envelope",
            help="full: head motions, membranes, sensors, magnitudes and pairs over the "
            "specified envelope; nominal: one fault at [faults] magnitudes on the default head "
            "motion (the campaign of issue 7).",
        ),
    ] = "full",
    measures: WithOption = None,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)] = Path(
        "faults-out"
    ),
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """The fault campaign: random faults in random steps, all cores, one row per fault."""
    from headmotion.experiments.faults import ENVELOPES, parse_measures, run_campaign
    from headmotion.io import atomic_path, write_text
    from headmotion.plant.head import parse_head_motion
    from headmotion.procedure.controller import check_procedure_config
    from headmotion.report.figures import save_figure
    from headmotion.report.procedure import campaign_figure, campaign_markdown, campaign_table

    n_runs = count_option("--runs", runs)
    campaign_seed = count_option("--seed", seed, low=0)
    check_mode_text(mode)
    if envelope not in ENVELOPES:
        raise UserError(f"--envelope {envelope!r}: allowed: {', '.join(ENVELOPES)}")
    fitted = parse_measures(measures)
    settings = load_config(preset=preset, path=config)
    selected = resolve_mode(mode, settings)
    check_procedure_config(settings)
    motion = parse_head_motion(head_motion) if head_motion else None
    if envelope == "nominal" and motion is None:
        motion = parse_head_motion(settings.procedure.head_motion)
    from headmotion.sim.procedure import run_procedure_batch

    with first_run([run_procedure_batch], "faults") as note, progress_bar() as progress:
        task = progress.add_task(noted("fault campaign", note), total=2 * n_runs)
        progress.refresh()

        def advance(phase: str, done: int, total: int) -> None:
            offset = {"baseline": 0, "faults": total}.get(phase, 2 * total)
            progress.update(task, completed=offset + done, description=f"fault campaign: {phase}")

        result = run_campaign(
            settings, n_runs, campaign_seed, selected, motion, advance, envelope, fitted
        )
    summary = result.summary()
    out.mkdir(parents=True, exist_ok=True)
    import pyarrow as pa
    import pyarrow.parquet as pq

    with atomic_path(out / "runs.parquet") as temporary:
        pq.write_table(pa.table(result.rows()), temporary)
    write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    write_text(out / "summary.md", campaign_markdown(summary))
    save_figure(campaign_figure(summary, result.rows()), out / "faults.png")
    if json_output:
        typer.echo(json.dumps(summary))
        return
    console = stdout_console()
    if mode == BEST:
        console.print(f"--mode best: {selected.label} (procedure.recommended_mode)")
    console.print(campaign_table(summary))
    console.print(
        f"non-finite commands in {summary['non_finite_commands']} runs, out-of-range in "
        f"{summary['out_of_range_commands']}; the baseline (no fault) succeeded in "
        f"{summary['baseline_successes']} of {summary['runs']} runs."
    )
    console.print(
        f"Wrote {out / 'runs.parquet'}, {out / 'summary.json'}, {out / 'summary.md'} and "
        f"{out / 'faults.png'}."
    )


@app.command("success-rate")
def success_rate(
    runs: Annotated[
        str, typer.Option("--runs", help="Procedures per case and mode.", metavar=INTEGER)
    ] = "20",
    seed: Annotated[str, typer.Option("--seed", help="Study seed.", metavar=INTEGER)] = "1",
    modes: Annotated[
        str | None,
        typer.Option(
            "--modes",
            help="Comma-separated modes to compare (default: every mode but none).",
            metavar="M1,M2,...",
        ),
    ] = None,
    cases: Annotated[
        str | None,
        typer.Option(
            "--cases",
            help="Comma-separated default cases to run (default: all; '' for none).",
            metavar="NAME,...",
        ),
    ] = None,
    head_motion: Annotated[
        list[str] | None,
        typer.Option(
            "--head-motion",
            help="An extra case, repeatable: " + HEAD_MOTION_HELP + ".",
        ),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)] = Path(
        "success-out"
    ),
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """Procedure success rate of every mode across the envelope: sines, physiological motion,
    a startle."""
    from headmotion.experiments.success import (
        MODES,
        select_cases,
        study_document,
        study_markdown,
        success_study,
    )
    from headmotion.io import write_text
    from headmotion.procedure.controller import check_procedure_config
    from headmotion.report.figures import save_figure
    from headmotion.report.success import success_figure

    n_runs = count_option("--runs", runs)
    study_seed = count_option("--seed", seed, low=0)
    selected_modes: list[Mode] = list(MODES)
    if modes is not None:
        labels = [label.strip() for label in modes.split(",") if label.strip()]
        if not labels:
            raise UserError(f"--modes {modes!r}: name at least one mode")
        wrong = [label for label in labels if label not in PROCEDURE_MODES]
        if wrong:
            raise UserError(
                f"--modes {wrong[0]!r}: not a compensation mode (allowed: "
                f"{', '.join(PROCEDURE_MODES)})"
            )
        selected_modes = list(dict.fromkeys(Mode.parse(label) for label in labels))
    names = None if cases is None else [n.strip() for n in cases.split(",") if n.strip()]
    settings = load_config(preset=preset, path=config)
    check_procedure_config(settings)
    study_cases = select_cases(settings, names, head_motion or [])
    if not study_cases:
        raise UserError("--cases '': no case left to run (give --head-motion or other cases)")
    total = len(study_cases) * len(selected_modes) * n_runs
    from headmotion.sim.procedure import run_procedure_batch

    with first_run([run_procedure_batch], "success-rate") as note, progress_bar() as progress:
        task = progress.add_task(noted("success-rate study", note), total=total)
        progress.refresh()
        results = success_study(
            settings,
            n_runs,
            study_seed,
            lambda done, _: progress.update(task, completed=done),
            modes=selected_modes,
            cases=study_cases,
        )
    from headmotion.experiments.compare import robust_stability

    robust = robust_stability(settings, selected_modes)
    document = study_document(results, n_runs, study_seed, robust)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "success.json", json.dumps(document, indent=2) + "\n")
    write_text(out / "success.md", study_markdown(results))
    title = f"Procedure success, {n_runs} runs per case and mode (seed {study_seed})"
    save_figure(success_figure(results, title), out / "success.png")
    if json_output:
        typer.echo(json.dumps(document))
        return
    table = Table(title=f"Procedure success rate, {n_runs} runs per case", title_justify="left")
    for column in ("case", "mode", "success", "95% CI", "most common failure"):
        table.add_column(column)
    best = document["best_mode"]
    for r in results:
        failure = next(iter(r.reasons), "-")
        table.add_row(
            r.case,
            r.mode + (" (best)" if best[r.case] == r.mode else ""),
            f"{r.successes}/{r.runs}",
            f"{100 * r.low:.0f}-{100 * r.high:.0f}%",
            failure,
        )
    console = stdout_console()
    console.print(table)
    recommended = document["recommended_mode"]
    if recommended is not None:
        console.print(
            "Robustly stable, never below force+dob beyond its 95% interval, most successes: "
            f"{recommended} "
            f"(configured procedure.recommended_mode: {settings.procedure.recommended_mode})."
        )
    console.print(f"Wrote {out / 'success.json'}, {out / 'success.md'} and {out / 'success.png'}.")
