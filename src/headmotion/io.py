"""Files written by headmotion: always complete or absent, never half-written.

Every writer goes through :func:`atomic_path`, which hands out a temporary file beside the target
and renames it over the target only once it has been written and flushed to disk.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from headmotion.errors import UserError

TIMESERIES_FORMATS = (".csv", ".parquet")


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path; on success it replaces ``target`` atomically.

    On an exception the temporary file is removed and ``target`` is left untouched.
    """
    target = Path(target)
    directory = target.parent if str(target.parent) else Path(".")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        handle, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise UserError(f"cannot write {target}: {exc.strerror}") from None
    os.close(handle)
    temporary = Path(name)
    # mkstemp creates the file private (0600); an output file gets the user's usual mode
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o666 & ~umask)
    try:
        yield temporary
        with open(temporary, "rb+") as flushed:
            os.fsync(flushed.fileno())
        os.replace(temporary, target)
    finally:
        temporary.unlink(missing_ok=True)


def write_text(target: str | Path, text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as temporary:
        temporary.write_text(text, encoding="utf-8")


def read_time_series_csv(
    path: str | Path, header: tuple[str, str], what: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Read a two-column CSV ``time, value`` with the given header.

    ``what`` names the file in messages ("head motion file", "command file").

    Raises
    ------
    UserError
        Naming the line and value for a missing file, a wrong header, a value that is not a
        finite number, time that is not strictly increasing, or fewer than two samples.
    """
    path = Path(path)
    try:
        handle = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{what} {path}: cannot read it ({exc.strerror})") from None
    times: list[float] = []
    values: list[float] = []
    with handle:
        reader = csv.reader(handle)
        found = next(reader, None)
        if found is None or tuple(h.strip() for h in found) != header:
            raise UserError(
                f"{what} {path} line 1: header is {found!r}, expected '{','.join(header)}'"
            )
        for row in reader:
            line = reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != 2:
                raise UserError(f"{what} {path} line {line}: expected 2 columns, got {len(row)}")
            parsed = []
            for name, cell in zip(header, row, strict=True):
                try:
                    value = float(cell)
                except ValueError:
                    raise UserError(
                        f"{what} {path} line {line}: {name} = {cell.strip()!r} is not a number"
                    ) from None
                if not math.isfinite(value):
                    raise UserError(
                        f"{what} {path} line {line}: {name} = {cell.strip()} is not finite"
                    )
                parsed.append(value)
            if times and parsed[0] <= times[-1]:
                raise UserError(
                    f"{what} {path} line {line}: {header[0]} = {parsed[0]:g} does not increase "
                    f"(previous {times[-1]:g}); time must be strictly increasing"
                )
            times.append(parsed[0])
            values.append(parsed[1])
    if len(times) < 2:
        raise UserError(f"{what} {path}: needs at least 2 samples, found {len(times)}")
    return np.array(times), np.array(values)


def check_timeseries_path(path: str | Path) -> Path:
    """Validate an output path for a time series: ``.csv`` or ``.parquet``."""
    path = Path(path)
    if path.suffix.lower() not in TIMESERIES_FORMATS:
        raise UserError(
            f"--out {path}: unknown extension '{path.suffix}' (allowed: "
            f"{', '.join(TIMESERIES_FORMATS)})"
        )
    return path


def write_timeseries(path: str | Path, columns: Sequence[str], data: NDArray[np.float64]) -> None:
    """Write a table of floats as CSV or Parquet, chosen by the file extension."""
    path = check_timeseries_path(path)
    with atomic_path(path) as temporary:
        if path.suffix.lower() == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.table({name: data[:, i] for i, name in enumerate(columns)})
            pq.write_table(table, temporary)
        else:
            with temporary.open("w", newline="", encoding="utf-8") as handle:
                writer = csv.writer(handle)
                writer.writerow(columns)
                writer.writerows(np.char.mod("%.9g", data).tolist())
