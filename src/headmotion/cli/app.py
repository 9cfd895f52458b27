"""The ``headmotion`` application object, the options every command shares, and ``main``.

Bad input (a config value, a CSV line, an option) is reported as one line on stderr with exit
code 2; no traceback is shown for it. Command groups live in sibling modules and register
themselves on :data:`app` when :mod:`headmotion.cli` imports them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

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


def stdout_console() -> Console:
    """The console for results on stdout."""
    console = Console()
    # tables are wide; when piped, do not wrap them at the default 80 columns
    return console if console.is_terminal else Console(width=160)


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
