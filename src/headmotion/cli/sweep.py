"""Population sweeps: ``headmotion sweep SPEC.toml``, in-process or on a Dask cluster."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from headmotion.cli.app import INTEGER, JsonOption, app, first_run, noted, stderr, stdout_console
from headmotion.errors import UserError


class ScenarioRate(ProgressColumn):
    """Scenarios per second, over the last half minute."""

    def render(self, task: Task) -> Text:
        """The rate, or a dash before the first chunk."""
        speed = task.finished_speed or task.speed
        return Text("- scenarios/s" if speed is None else f"{speed:,.1f} scenarios/s")


def sweep_progress() -> Progress:
    """The sweep's progress bar on stderr: done/total, scenarios per second, time left."""
    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        ScenarioRate(),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=stderr,
        transient=True,
    )


def _workers(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        raise UserError(f"--workers {text!r}: not a whole number") from None
    if value < 1:
        raise UserError(f"--workers {value}: must be at least 1")
    return value


def _chunk_size(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        raise UserError(f"--chunk-size {text!r}: not a whole number") from None
    if value < 1:
        raise UserError(f"--chunk-size {value}: must be at least 1")
    return value


@contextlib.contextmanager
def _executor(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    from headmotion.sweep.run import InProcess, connect, local_cluster

    if workers is not None:
        with local_cluster(workers) as executor:
            yield executor
    elif scheduler is not None:
        with connect(scheduler) as executor:
            yield executor
    else:
        yield InProcess()


def _summary_table(summary: dict[str, Any]) -> Table:
    table = Table(title="Sweep", title_justify="left", show_header=False)
    table.add_column("")
    table.add_column("")
    low, high = summary["ci95"]
    rate = summary["success_rate"]
    table.add_row(
        "success",
        f"{summary['successes']}/{summary['scenarios']}"
        + (
            ""
            if rate is None
            else f" ({100 * rate:.1f}%, 95% CI {100 * low:.1f}-{100 * high:.1f}%)"
        ),
    )
    rms = summary.get("rms_force_error_n")
    if rms and rms.get("count"):
        table.add_row(
            "RMS force error (N)",
            "  ".join(f"{k} {v:.4g}" for k, v in rms.items() if k.startswith("q") or k == "max"),
        )
    for reason, count in list(summary.get("failure_reasons", {}).items())[:3]:
        table.add_row("failure", f"{count}× {reason}")
    return table


def _worst_table(summary: dict[str, Any], swept: list[str]) -> Table | None:
    worst = summary.get("worst") or []
    if not worst:
        return None
    metric = summary.get("worst_by")
    table = Table(title=f"Worst cases (by {metric})", title_justify="left")
    columns = ["scenario", "seed", *swept, *([metric] if metric else []), "success"]
    for column in columns:
        numeric = all(
            isinstance(row.get(column), int | float) and not isinstance(row.get(column), bool)
            for row in worst[:10]
        )
        table.add_column(column, justify="right" if numeric else "left")
    for row in worst[:10]:
        cells = []
        for column in columns:
            value = row.get(column)
            cells.append(f"{value:.4g}" if isinstance(value, float) else str(value))
        table.add_row(*cells)
    return table


@app.command()
def sweep(
    spec: Annotated[Path, typer.Argument(help="The sweep spec (TOML).", dir_okay=False)],
    workers: Annotated[
        str | None,
        typer.Option(
            "--workers", help="Run on a Dask LocalCluster of N worker processes.", metavar=INTEGER
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Submit to an existing Dask cluster: tcp://HOST:PORT."),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", file_okay=False)] = Path(
        "sweep-out"
    ),
    resume: Annotated[
        bool, typer.Option("--resume", help="Keep the chunks already in DIR; run the rest.")
    ] = False,
    chunk_size: Annotated[
        str | None,
        typer.Option(
            "--chunk-size",
            help="Scenarios per chunk (default: sweep.chunk_size).",
            metavar=INTEGER,
        ),
    ] = None,
    json_output: JsonOption = False,
) -> None:
    """Run a population sweep: every scenario of SPEC, one Parquet row each, and a summary."""
    from headmotion.report.sweep import write_figures, write_summary
    from headmotion.sweep.check import load_spec
    from headmotion.sweep.run import SweepFailed, check_out_dir, run_sweep

    n_workers = _workers(workers)
    size = _chunk_size(chunk_size)
    if n_workers is not None and scheduler is not None:
        raise UserError("--workers and --scheduler: give one of them (or neither, to run here)")
    plan = load_spec(spec)  # every spec error is reported here, before any work
    check_out_dir(plan, out, size, resume)
    from headmotion.sim.kernel import run_batch
    from headmotion.sim.procedure import run_procedure_batch

    kernels = [run_procedure_batch if plan.kind == "procedure" else run_batch]
    try:
        with (
            first_run(kernels, "sweep") as note,
            _executor(n_workers, scheduler) as executor,
            sweep_progress() as progress,
        ):
            tasks: list[TaskID] = []
            first: list[int] = []

            def advance(done: int, total: int) -> None:
                # the task starts at the scenarios already on disk, so a resumed sweep's
                # rate and time left count only the scenarios computed now
                label = f"sweep, {executor.description}"
                if not tasks:
                    first.append(done)
                    tasks.append(progress.add_task(noted(label, note), total=total, completed=done))
                    progress.refresh()
                elif done > first[0]:  # a chunk is done: the kernels are compiled
                    progress.update(tasks[0], description=label)
                progress.update(tasks[0], completed=done, total=total)

            outcome = run_sweep(plan, out, executor, size, resume, on_progress=advance)
    except SweepFailed as exc:
        print(
            f"headmotion: sweep failed: {exc}; finished chunks are kept in {out}, "
            "rerun with --resume",
            file=sys.stderr,
        )
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        print(
            f"headmotion: interrupted; finished chunks are kept in {out}, rerun with --resume",
            file=sys.stderr,
        )
        raise typer.Exit(130) from None
    for warning in outcome.warnings:
        print(f"headmotion: warning: {warning}", file=sys.stderr)
    summary = write_summary(plan, outcome.table, out)
    figures = write_figures(plan, outcome.table, out)
    if json_output:
        typer.echo(json.dumps(summary))
        return
    console = stdout_console()
    console.print(_summary_table(summary))
    worst = _worst_table(summary, [p.name for p in plan.swept])
    if worst is not None:
        console.print(worst)
    reused = outcome.chunks - outcome.chunks_run
    console.print(
        f"{outcome.scenarios_run} scenarios in {outcome.wall_s:.1f} s "
        f"({outcome.scenarios_per_s:.1f}/s), {outcome.executor}"
        + (f"; {reused} of {outcome.chunks} chunks were already on disk" if reused else "")
        + "."
    )
    written = [out / "results.parquet", out / "summary.json", *figures]
    console.print(f"Wrote {', '.join(str(p) for p in written)}.")
