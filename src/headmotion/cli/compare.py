"""``headmotion compare``: every compensation mode on the same cases."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from headmotion.cli.app import (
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
from headmotion.cli.procedure import compensation_mode
from headmotion.config import load_config
from headmotion.errors import UserError


@app.command()
def compare(
    preset: PresetOption = None,
    config: ConfigOption = None,
    mode: Annotated[
        list[str] | None,
        typer.Option("--mode", help="A mode to compare (repeat; default: every mode)."),
    ] = None,
    case: Annotated[
        list[str] | None,
        typer.Option(
            "--case",
            help="A head motion to run (repeat; any --head-motion spec; default: the paper's "
            "sines, 0.3 Hz ±2 mm, 0.5 Hz ±1 mm and four physiological motions).",
        ),
    ] = None,
    procedures: Annotated[
        bool,
        typer.Option("--procedures/--no-procedures", help="Also run the whole procedure."),
    ] = True,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)] = Path(
        "compare-out"
    ),
    json_output: JsonOption = False,
) -> None:
    """Run every compensation mode on the same cases, sensors and noise; pick the best."""
    with working("loading the simulator…"):
        from headmotion.experiments.compare import (
            check_targets,
            default_cases,
            run_comparison,
        )
        from headmotion.io import write_text
        from headmotion.plant.head import parse_head_motion
        from headmotion.report.compare import (
            comparison_bars,
            comparison_table,
            disturbance_response_figure,
            hardest_case_figure,
            targets_table,
        )
        from headmotion.report.figures import save_figure
        from headmotion.sim.kernel import run_scenario
        from headmotion.sim.procedure import run_procedure

    settings = load_config(preset=preset, path=config)
    modes = [compensation_mode(text, allow_none=True) for text in mode] if mode else None
    cases = list(case) if case else default_cases(settings)
    for spec in cases:  # every spec is checked before any work starts
        parse_head_motion(spec)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    from headmotion.control.cascade import Mode

    n_modes = len(set(modes or list(Mode)) | {Mode.FORCE_DOB})
    kernels = [run_scenario, run_procedure] if procedures else [run_scenario]
    with first_run(kernels, "compare") as note, progress_bar() as progress:
        task = progress.add_task(noted("comparing", note), total=len(cases) * n_modes)
        progress.refresh()

        def advance(description: str) -> None:
            progress.update(task, advance=1, description=f"comparing: {description}")

        comparison = run_comparison(settings, modes, cases, procedures, on_run=advance)
        progress.update(task, description="writing figures")
        out.mkdir(parents=True, exist_ok=True)
        document = comparison.as_dict()
        targets = check_targets(comparison)
        document["targets"] = [t.__dict__ for t in targets]
        write_text(out / "compare.json", json.dumps(document, indent=2) + "\n")
        save_figure(comparison_bars(comparison), out / "compare.png")
        save_figure(hardest_case_figure(comparison), out / "hardest-case.png")
        save_figure(
            disturbance_response_figure(settings, [m for m in comparison.modes if m != Mode.NONE]),
            out / "disturbance-response.png",
        )
    if json_output:
        typer.echo(json.dumps(document, indent=2))
        return
    console = stdout_console()
    console.print(comparison_table(comparison))
    if targets:
        console.print(targets_table(targets))
    unstable = [label for label, ok in comparison.robust.items() if not ok]
    if unstable:
        console.print(
            "Not robustly stable for a membrane stiffness from ×0.5 to ×2 (so never the best): "
            + ", ".join(unstable)
        )
    console.print(f"Best mode: [bold]{comparison.best_mode}[/bold].")
    console.print(
        f"Wrote {out / 'compare.json'}, {out / 'compare.png'}, {out / 'hardest-case.png'} and "
        f"{out / 'disturbance-response.png'}."
    )
