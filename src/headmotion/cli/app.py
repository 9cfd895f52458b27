"""The ``headmotion`` application object, the options every command shares, and ``main``.

Bad input (a config value, a CSV line, an option) is reported as one line on stderr with exit
code 2; no traceback is shown for it. Command groups live in sibling modules and register
themselves on :data:`app` when :mod:`headmotion.cli` imports them.

Output conventions: results go to stdout (tables on a terminal, ``--json`` or a config fragment
otherwise), progress to stderr. A table never cuts a cell short (an identifier ending in "…"
reads as another one): a cell too long for its column folds onto the next line. A step that can
take more than about 2 s shows a spinner (:func:`working`); one that compiles numba kernels on
a cold cache says so, and how long that took here last time (:func:`compiling`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.measure import Measurement
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from typer.core import TyperOption

from headmotion.errors import UserError


def _flag_has_no_type(self: TyperOption, ctx: Any) -> str | None:
    """A flag (``--json``, ``--help``) takes no value: its help shows no type, not ``<bool>``."""
    if self.is_flag and self.metavar is None:
        return None
    return _typer_display_type(self, ctx)


_typer_display_type = TyperOption.display_type_rich
TyperOption.display_type_rich = _flag_has_no_type  # type: ignore[method-assign]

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
SECONDS = "SECONDS"
INTEGER = "INTEGER"
"""``metavar``s of the options parsed from text (so that a bad value is one line, not a usage
error): what the help shows as their type."""

stderr = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        from headmotion import __version__

        typer.echo(f"headmotion {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Head-motion compensation by force control with a disturbance observer (DOB)."""


NAME_WIDTH = 10
"""The narrowest a column of names is folded to before the numbers' headers fold instead."""


def never_cut(table: Table, console: Console | None = None) -> Table:
    """Let no cell of ``table`` end in an ellipsis.

    Every cell folds onto the next line rather than being cut. When the table is wider than
    ``console``, its right-justified columns (the numbers) keep the width of their widest
    value and the others (names, identifiers) fold into the width that is left, so a number is
    never split and a name is never cut.
    """
    for column in table.columns:
        column.overflow = "fold"
    if console is None:
        return table
    unbounded = console.options.update_width(1_000_000)
    if Measurement.get(console, unbounded, table).maximum <= console.width:
        return table
    numbers = [c for c in table.columns if c.justify == "right" and c.width is None]
    names = [c for c in table.columns if c not in numbers]
    padding = sum(table._get_padding_width(i) for i in range(len(table.columns)))
    overhead = len(table.columns) + 1 + padding  # the borders and the padding

    def widest(column: Any) -> int:
        cells = [Measurement.get(console, unbounded, cell).maximum for cell in column.cells]
        return max(cells, default=1)

    # the numbers keep their widest value; what the names leave goes to the numbers' headers,
    # one column at a time to the header that folds most, up to its longest word
    widths = {id(column): widest(column) for column in numbers}
    wanted = {id(c): max([len(w) for w in str(c.header).split()], default=1) for c in numbers}
    names_need = sum(min(widest(column), NAME_WIDTH) for column in names)
    slack = console.width - overhead - sum(widths.values()) - names_need
    while slack > 0:
        short = max(numbers, key=lambda c: wanted[id(c)] - widths[id(c)], default=None)
        if short is None or wanted[id(short)] <= widths[id(short)]:
            break
        widths[id(short)] += 1
        slack -= 1
    for column in numbers:
        column.width = widths[id(column)]
    return table


class ResultConsole(Console):
    """The console for results: the tables it prints never cut a cell (:func:`never_cut`)."""

    def print(self, *objects: Any, **kwargs: Any) -> None:
        """Print as :meth:`rich.console.Console.print`, tables folded, never cut."""
        for item in objects:
            if isinstance(item, Table):
                never_cut(item, self)
        super().print(*objects, **kwargs)


def stdout_is_terminal() -> bool:
    """Whether stdout is a terminal (tables) or a file or pipe (machine-readable output)."""
    return sys.stdout.isatty()


def stdout_console() -> Console:
    """The console for results on stdout."""
    console = ResultConsole()
    # tables are wide; when piped, do not wrap them at the default 80 columns
    return console if console.is_terminal else ResultConsole(width=160)


def positive_number(option: str, text: str, what: str = "seconds") -> float:
    """Parse a positive, finite number given to ``option`` (``what`` names its unit)."""
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"{option} {text!r}: not a number (a positive number of {what})") from None
    if not math.isfinite(value) or value <= 0.0:
        raise UserError(f"{option} {text}: must be a positive number of {what}")
    return value


def progress_bar() -> Progress:
    """A progress display on stderr, so stdout stays clean for ``--json``."""
    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=stderr,
        transient=True,
    )


FIRST_RUN_S = {
    "reproduce": 25.0,
    "simulate": 20.0,
    "design": 30.0,
    "procedure": 85.0,
    "faults": 90.0,
    "success-rate": 90.0,
    "compare": 200.0,
    "sweep": 60.0,
    "rig": 20.0,
    "controller": 40.0,
}
"""How long each command's first run (cold numba cache) took on this project's machine kind
(2 cores, AMD EPYC; CPU seconds, which the wall time equals on a quiet machine), for the
spinner's estimate until this machine has timed one itself (``first-run-times.json`` beside
the cache)."""


@contextmanager
def working(message: str) -> Iterator[None]:
    """A spinner with ``message`` on stderr while the block runs; it leaves no trace, and shows
    nothing when stderr is not a terminal. It is drawn before the block starts (a compilation
    can hold the interpreter for seconds before the spinner's thread runs)."""
    with stderr.status(message, spinner="dots") as status:
        status.update(message)
        if stderr.is_terminal:
            stderr.file.flush()
        yield


def kernels_cached(dispatchers: list[Any]) -> bool:
    """Whether numba has every one of ``dispatchers`` compiled, in this process or in its
    on-disk cache (its index file exists)."""
    for dispatcher in dispatchers:
        if dispatcher.signatures:
            continue
        cache = getattr(dispatcher, "_cache", None)
        index = getattr(getattr(cache, "_cache_file", None), "_index_path", None)
        if index is None or not Path(index).exists():
            return False
    return True


def _first_run_times() -> Path:
    from headmotion._numba_cache import cache_base

    return cache_base() / "first-run-times.json"


def _about_s(group: str) -> float:
    try:
        return float(json.loads(_first_run_times().read_text())[group])
    except (OSError, ValueError, KeyError, TypeError):
        return FIRST_RUN_S[group]


def _remember_s(group: str, seconds: float) -> None:
    path = _first_run_times()
    try:
        times = json.loads(path.read_text()) if path.exists() else {}
        times[group] = round(seconds, 1)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(times, indent=2) + "\n")
    except (OSError, ValueError, TypeError):
        pass  # only an estimate for the next time


@contextmanager
def first_run(dispatchers: list[Any], group: str) -> Iterator[str]:
    """Yields ``""`` when ``dispatchers`` are compiled or cached, else the note "compiling the
    kernels (first run only, about N s)", N from the last cold run of ``group`` here (or
    :data:`FIRST_RUN_S`); the time a cold block took is kept for the next estimate."""
    if kernels_cached(dispatchers):
        yield ""
        return
    start = time.monotonic()
    yield f"compiling the kernels (first run only, about {_about_s(group):.0f} s)"
    _remember_s(group, time.monotonic() - start)


@contextmanager
def compiling(dispatchers: list[Any], group: str, warm_message: str) -> Iterator[bool]:
    """A spinner around the first calls of ``dispatchers``: "compiling the kernels (first run
    only, about N s)… then ``warm_message``" on a cold cache (:func:`first_run`), else
    ``warm_message``. Yields whether the kernels were cold."""
    with first_run(dispatchers, group) as note:
        with working(f"{note}… then {warm_message}" if note else warm_message):
            yield bool(note)


def noted(description: str, note: str) -> str:
    """A progress bar's ``description``, after the first-run ``note`` while there is one (the
    note first: a narrow terminal cuts the end of a description)."""
    return f"{note}… {description}" if note else description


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
        message = _one_line(exc.format_message())
        if message:  # none after the help of a bare command group: the help says it all
            print(f"headmotion: error: {message}", file=sys.stderr)
        sys.exit(exc.exit_code)
    sys.exit(code if isinstance(code, int) else 0)
