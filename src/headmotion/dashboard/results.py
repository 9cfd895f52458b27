"""The Results tab's file side, without Panel: find output folders and read their files.

A folder is recognised by the files the commands write (see each command's ``--out``):

========================  =====================================================================
kind                      marker file, and what else it holds
========================  =====================================================================
``reproduce``             ``tables.json``; ``tables.csv``, ``fig5.png``, ``report.md``
``compare``               ``compare.json``; ``compare.png``, ``hardest-case.png``,
                          ``disturbance-response.png``
``sweep``                 ``results.parquet``; ``summary.json``, ``spec.json``, figures
``faults``                ``runs.parquet``; ``summary.json``, ``summary.md``, ``faults.png``
``success-rate``          ``success.json``; ``success.md``
``procedure``             ``procedure.json``; ``procedure.png``, ``timeseries.parquet``
``design``                ``design.json``; ``design.md``, Bode figures
``run log``               ``events.sqlite`` (``headmotion run --log``); its events are shown
========================  =====================================================================

Any other folder holding tables or figures is shown as ``outputs``, after those the commands
wrote, so that the entry shown first is a command's output and not, say, a loose ``run.csv``
beside them. Only files under the chosen root are read, tables are cut to their first
:data:`MAX_ROWS` rows, and a sweep's ``chunks/`` (its partial results) are not listed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MARKERS: tuple[tuple[str, str], ...] = (
    ("tables.json", "reproduce"),
    ("compare.json", "compare"),
    ("results.parquet", "sweep"),
    ("runs.parquet", "faults"),
    ("success.json", "success-rate"),
    ("procedure.json", "procedure"),
    ("design.json", "design"),
    ("events.sqlite", "run log"),
)
OTHER = "outputs"
"""The kind of a folder without a marker that holds files to show."""
SHOWN = (".md", ".png", ".csv", ".parquet", ".json", ".sqlite")
SKIP_DIRS = {
    ".git",
    ".venv",
    "venv",
    "node_modules",
    "__pycache__",
    "site-packages",
    "src",
    "chunks",  # a sweep's partial results; its results.parquet is beside them
}
MAX_DEPTH = 3
MAX_FOLDERS = 200
MAX_ROWS = 200
"""Rows of a table shown."""
MAX_TEXT_BYTES = 2_000_000
"""Markdown and JSON files larger than this are not shown."""


@dataclass(frozen=True)
class ResultFolder:
    """One output folder."""

    path: Path
    kind: str

    def label(self, root: Path) -> str:
        """``relative/path (kind)``, as the Outputs list shows it."""
        relative = self.path.relative_to(root) if self.path != root else Path(".")
        return f"{relative} ({self.kind})"


def folder_kind(path: Path) -> str | None:
    """What wrote ``path``, or ``None`` when it holds nothing to show."""
    names = {child.name for child in path.iterdir() if child.is_file()}
    for marker, kind in MARKERS:
        if marker in names:
            return kind
    if any(name.endswith(SHOWN) for name in names):
        return OTHER
    return None


def scan(root: str | Path) -> list[ResultFolder]:
    """Output folders under ``root`` (itself included), at most 200: those a command wrote
    (found by their marker), then the other folders holding files to show, each depth-first.

    Raises
    ------
    NotADirectoryError
        When ``root`` is not a folder.
    """
    base = Path(root).expanduser().resolve()
    if not base.is_dir():
        raise NotADirectoryError(f"{root}: not a folder")
    found: list[ResultFolder] = []

    def visit(path: Path, depth: int) -> None:
        if len(found) >= MAX_FOLDERS:
            return
        try:
            kind = folder_kind(path)
            children = sorted(p for p in path.iterdir() if p.is_dir() and not p.is_symlink())
        except OSError:
            return
        if kind is not None:
            found.append(ResultFolder(path, kind))
        if depth < MAX_DEPTH:
            for child in children:
                if child.name not in SKIP_DIRS and not child.name.startswith("."):
                    visit(child, depth + 1)

    visit(base, 0)
    return sorted(found, key=lambda folder: folder.kind == OTHER)  # stable: depth-first kept


def inside(root: Path, path: Path) -> bool:
    """Whether ``path`` (resolved) lies under ``root``."""
    try:
        path.resolve().relative_to(root.resolve())
    except ValueError:
        return False
    return True


def files_of(folder: Path) -> list[Path]:
    """The files of ``folder`` the tab shows: Markdown, figures, tables, JSON, event logs."""
    return sorted(
        (p for p in folder.iterdir() if p.is_file() and p.suffix in SHOWN and not p.is_symlink()),
        key=lambda p: (SHOWN.index(p.suffix), p.name),
    )


def read_table(path: Path) -> Any:
    """The first rows of a CSV or Parquet file, or a run log's events, as a DataFrame."""
    import pandas as pd

    if path.suffix == ".csv":
        return pd.read_csv(path, nrows=MAX_ROWS)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        handle = pq.ParquetFile(path)
        batch = next(handle.iter_batches(batch_size=MAX_ROWS), None)
        return batch.to_pandas() if batch is not None else pd.DataFrame()
    if path.suffix == ".sqlite":
        from headmotion.runtime.logs import read_events

        _, events, _ = read_events(path.parent)
        return pd.DataFrame(events[:MAX_ROWS], columns=["t_s", "kind", "state", "alarm", "detail"])
    raise ValueError(f"{path}: not a table")


def read_text(path: Path) -> str | None:
    """A Markdown file's text, ``None`` when it is too large."""
    if path.stat().st_size > MAX_TEXT_BYTES:
        return None
    return path.read_text(encoding="utf-8", errors="replace")


def read_json(path: Path) -> Any:
    """A JSON file, ``None`` when it is too large."""
    if path.stat().st_size > MAX_TEXT_BYTES:
        return None
    return json.loads(path.read_text(encoding="utf-8"))
