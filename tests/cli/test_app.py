"""The ``headmotion`` command itself: bare groups, ``--version``, honest help, tables that never
cut an identifier, and progress before the kernels compile."""

from __future__ import annotations

import importlib
import re
from typing import Any

import click
import pytest
import typer
from numba import njit
from rich.console import Console
from rich.table import Table

import headmotion
from headmotion.cli import app
from headmotion.control.cascade import MODE_LABELS
from tests.cli.test_paper import run

# the module, not the Typer object the package exports under the same name
cli_app_module = importlib.import_module("headmotion.cli.app")

NUMERIC_OPTIONS = {
    # options read as text (so that a bad value is one line), and what the help calls them
    ("faults", "--runs"): "INTEGER",
    ("faults", "--seed"): "INTEGER",
    ("success-rate", "--runs"): "INTEGER",
    ("success-rate", "--seed"): "INTEGER",
    ("device-sim", "--port"): "INTEGER",
    ("device-sim", "--duration"): "SECONDS",
    ("run", "--duration"): "SECONDS",
    ("simulate", "--duration"): "SECONDS",
    ("identify", "--start"): "SECONDS",
    ("identify", "--end"): "SECONDS",
    ("sweep", "--workers"): "INTEGER",
    ("sweep", "--chunk-size"): "INTEGER",
    ("design q-filter", "--disturbance-bandwidth"): "HZ",
    ("design tune-pid", "--r"): "NUMBER",
}


def commands() -> dict[str, click.Command]:
    """Every command, by its path (``design tune-pid``), groups included."""
    found: dict[str, click.Command] = {}

    def walk(command: click.Command, path: str) -> None:
        found[path] = command
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, f"{path} {name}".strip())

    walk(typer.main.get_command(app), "")
    return found


@pytest.mark.parametrize("argv", [[], ["log"], ["design", "q-filter", "--help"]])
def test_bare_groups_print_the_help_without_an_empty_error(argv: list[str], capsys) -> None:
    code, out, err = run(argv, capsys)
    assert "Usage: headmotion" in out
    assert "error" not in err and err.strip() == ""
    assert code == (0 if "--help" in argv else 2)


def test_version(capsys) -> None:
    code, out, _ = run(["--version"], capsys)
    assert code == 0 and out.strip() == f"headmotion {headmotion.__version__}"


def test_help_shows_no_type_for_flags_and_names_numbers() -> None:
    shown: dict[tuple[str, str], Any] = {}
    for path, command in commands().items():
        context = click.Context(command)
        for param in command.get_params(context):
            for opt in param.opts:
                shown[(path, opt)] = param.display_type_rich(context)  # type: ignore[attr-defined]
            if getattr(param, "is_flag", False):
                assert shown[(path, param.opts[0])] is None, (path, param.opts)
    for key, metavar in NUMERIC_OPTIONS.items():
        assert shown[key] == metavar, key
    assert shown[("", "--help")] is None and shown[("run", "--help")] is None


def test_simulate_help_lists_every_mode(capsys) -> None:
    code, out, _ = run(["simulate", "--help"], capsys)
    assert code == 0
    text = " ".join(out.replace("│", " ").split())
    assert ", ".join(MODE_LABELS.values()) + ", or best (procedure.recommended_mode)." in text


def _column(lines: list[str], index: int) -> str:
    """The text of column ``index`` of a rendered rich table, all its lines joined."""
    parts = []
    for line in lines:
        cells = re.split(r"[│┃]", line)
        if len(cells) > index + 1:
            parts.append(cells[index + 1].strip())
    return "".join(parts)


def test_tables_never_cut_an_identifier_at_80_columns() -> None:
    """The comparison's table, 80 columns wide: every case and mode name is there whole (folded
    onto the next line if need be), none ends in an ellipsis."""
    from headmotion.experiments.compare import CaseOutcome, Comparison, ModeOutcome
    from headmotion.report.compare import comparison_table

    cases = ["sine-0.05Hz-0.5mm", "physio-swallow", "multisine:0.1:0.5,0.23:0.25"]
    cell = ModeOutcome(
        rms_n=1e-3, rms_true_n=1e-3, max_n=5e-3, max_true_n=5e-3, est_rms_um=5.3,
        contact_lost_s=0.0, procedure_success=True, predicted_rms_true_n=1e-3,
    )  # fmt: skip
    labels = list(MODE_LABELS.values())
    comparison = Comparison(
        preset="paper",
        window_s=(20.0, 60.0),
        modes=[],
        cases=[CaseOutcome(name, name, name, dict.fromkeys(labels, cell)) for name in cases],
        robust=dict.fromkeys(labels, True),
        best_mode="force+dob3+lead+afc",
        ratios={m: dict.fromkeys(cases, 0.5) for m in labels},
    )
    console = cli_app_module.ResultConsole(width=80, record=True, color_system=None)
    console.print(comparison_table(comparison))
    text = console.export_text()
    lines = text.splitlines()
    assert all(len(line) <= 80 for line in lines)
    assert "…" not in text
    names, modes = _column(lines, 0), _column(lines, 1)
    for name in cases:
        assert name in names, (name, names)
    assert "".join(labels) * len(cases) in modes


def test_never_cut_applies_to_every_table_on_stdout() -> None:
    table = Table("identifier")
    table.add_row("force+dob3+lead+afc")
    console = cli_app_module.ResultConsole(width=12, record=True, color_system=None)
    console.print(table)
    assert "…" not in console.export_text()
    plain = Console(width=12, record=True, color_system=None)
    cut = Table("identifier")
    cut.add_row("force+dob3+lead+afc")
    plain.print(cut)
    assert "…" in plain.export_text()  # what rich does by itself


@njit(cache=True)
def _fresh_kernel(x: float) -> float:  # compiled in the test's own cache
    return x + 1.0


def test_the_compile_spinner_comes_before_the_compilation(
    monkeypatch: pytest.MonkeyPatch, tmp_path
) -> None:
    """On a cold cache the message names the compilation and comes before the first call
    compiles; once compiled, the kernel counts as cached and the warm message shows."""
    import numba

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    kernel = njit(cache=True)(_fresh_kernel.py_func)
    monkeypatch.setenv("HEADMOTION_CACHE_DIR", str(tmp_path))
    shown: list[str] = []
    compiled_when_shown: list[bool] = []

    class Status:
        def __init__(self, message: str, **_: Any) -> None:
            shown.append(message)
            compiled_when_shown.append(bool(kernel.signatures))

        def __enter__(self) -> Status:
            return self

        def update(self, message: str) -> None:
            assert message == shown[-1]

        def __exit__(self, *_: Any) -> None:
            pass

    monkeypatch.setattr(cli_app_module.stderr, "status", Status)
    assert not cli_app_module.kernels_cached([kernel])
    with cli_app_module.compiling([kernel], "procedure", "simulating") as cold:
        kernel(1.0)
    assert cold and shown[0].startswith("compiling the kernels (first run only, about ")
    assert compiled_when_shown == [False]
    assert cli_app_module.kernels_cached([kernel])
    with cli_app_module.compiling([kernel], "procedure", "simulating") as cold:
        kernel(2.0)
    assert not cold and shown[1] == "simulating"
    assert (tmp_path / "first-run-times.json").exists()  # the next estimate is this machine's
