"""Files written by headmotion, and the logs read back.

Every writer goes through :func:`atomic_path`, which hands out a temporary file beside the target
and renames it over the target only once it has been written and flushed to disk: a file is
always complete or absent, never half-written. :func:`read_log` reads the named columns of a
CSV or Parquet log (the time series the writers write) for the identification, naming the file,
line and value of any problem.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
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


# logs, read back

TIME_STEP_TOLERANCE = 0.01
"""Largest relative deviation of a time step from the median step."""


@dataclass(frozen=True)
class LogData:
    """Columns read from a log, and where each row came from.

    Parameters
    ----------
    source
        The file name, for messages.
    columns
        The requested columns as float arrays.
    locations
        The file line (CSV) or the 1-based row (Parquet) of every sample.
    location_word
        ``"line"`` or ``"row"``.
    """

    source: str
    columns: dict[str, NDArray[np.float64]]
    locations: NDArray[np.int64]
    location_word: str = "line"

    def where(self, index: int) -> str:
        """``"line 12"`` for sample ``index``."""
        return f"{self.location_word} {int(self.locations[index])}"

    def select(self, keep: NDArray[np.bool_]) -> LogData:
        """The samples where ``keep`` is true."""
        return LogData(
            self.source,
            {name: values[keep] for name, values in self.columns.items()},
            self.locations[keep],
            self.location_word,
        )

    def __len__(self) -> int:
        return int(self.locations.size)


def _missing(source: str, header: Sequence[str], required: Sequence[str], model: str) -> None:
    missing = [name for name in required if name not in header]
    if missing:
        raise UserError(
            f"data {source}: missing column {', '.join(repr(m) for m in missing)}; the {model} "
            f"fit needs the columns {', '.join(required)} (found: {', '.join(header) or 'none'})"
        )


def read_log(
    path: str | Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    model: str = "model",
) -> LogData:
    """Read the named columns of a CSV or Parquet log, and nothing else.

    Parameters
    ----------
    path
        A ``.csv`` file with a header line, or a ``.parquet`` file.
    required
        Columns that must be present.
    optional
        Columns read when present.
    model
        Named in the message for a missing column.

    Raises
    ------
    UserError
        For an unknown extension, an unreadable file, a missing column or a cell that is not a
        number, naming the file, the line and the value.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in TIMESERIES_FORMATS:
        allowed = ", ".join(TIMESERIES_FORMATS)
        raise UserError(f"data {path}: unknown extension '{path.suffix}' (allowed: {allowed})")
    if suffix == ".parquet":
        return _read_parquet(path, required, optional, model)
    return _read_csv(path, required, optional, model)


def _read_csv(path: Path, required: Sequence[str], optional: Sequence[str], model: str) -> LogData:
    try:
        handle = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise UserError(f"data {path}: cannot read it ({exc.strerror})") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader, [])]
        except (csv.Error, UnicodeDecodeError) as exc:
            raise UserError(f"data {path} line 1: not a CSV header ({exc})") from None
        if not header:
            raise UserError(f"data {path}: empty; expected a header with {', '.join(required)}")
        _missing(str(path), header, required, model)
        names = list(required) + [name for name in optional if name in header]
        indices = [header.index(name) for name in names]
        rows: list[list[float]] = []
        lines: list[int] = []
        try:
            for row in reader:
                if not row or all(not cell.strip() for cell in row):
                    continue
                line = reader.line_num
                if len(row) != len(header):
                    raise UserError(
                        f"data {path} line {line}: expected {len(header)} columns, got {len(row)}"
                    )
                values = []
                for name, index in zip(names, indices, strict=True):
                    cell = row[index].strip()
                    try:
                        values.append(float(cell))
                    except ValueError:
                        raise UserError(
                            f"data {path} line {line}: {name} = {cell!r} is not a number"
                        ) from None
                rows.append(values)
                lines.append(line)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise UserError(f"data {path} line {reader.line_num}: not valid CSV ({exc})") from None
    table = np.array(rows, dtype=float).reshape(len(rows), len(names))
    return LogData(
        str(path),
        {name: table[:, i].copy() for i, name in enumerate(names)},
        np.array(lines, dtype=np.int64),
        "line",
    )


def _read_parquet(
    path: Path, required: Sequence[str], optional: Sequence[str], model: str
) -> LogData:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as exc:
        raise UserError(f"data {path}: cannot read it as Parquet ({exc})") from None
    header = list(schema.names)
    _missing(str(path), header, required, model)
    names = list(required) + [name for name in optional if name in header]
    try:
        table = pq.read_table(path, columns=names)
    except (OSError, pa.ArrowException) as exc:
        raise UserError(f"data {path}: cannot read it as Parquet ({exc})") from None
    columns: dict[str, NDArray[np.float64]] = {}
    for name in names:
        column = table.column(name)
        if not (pa.types.is_floating(column.type) or pa.types.is_integer(column.type)):
            raise UserError(f"data {path}: column {name} has type {column.type}, expected numbers")
        values = column.to_numpy(zero_copy_only=False)
        columns[name] = np.asarray(values, dtype=float)
    return LogData(str(path), columns, np.arange(1, table.num_rows + 1, dtype=np.int64), "row")


def check_finite(data: LogData) -> None:
    """Refuse a NaN or infinite value, naming its column and line."""
    for name, values in data.columns.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(bad[0])
            raise UserError(
                f"data {data.source} {data.where(i)}: {name} = {values[i]} is not finite "
                f"({bad.size} non-finite values in {name}); every value must be a finite number"
            )


def sample_period(data: LogData, time_column: str = "t_s") -> float:
    """The uniform sample period of a log, in s.

    Raises
    ------
    UserError
        When time does not strictly increase, or a step differs from the median step by more
        than :data:`TIME_STEP_TOLERANCE`.
    """
    t = data.columns[time_column]
    if t.size < 2:
        raise UserError(f"data {data.source}: {t.size} sample(s); a fit needs many more")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise UserError(
            f"data {data.source} {data.where(i)}: {time_column} = {t[i]:.9g} does not increase "
            f"(previous {t[i - 1]:.9g}); time must be strictly increasing and uniform"
        )
    step = float(np.median(steps))
    deviation = np.abs(steps - step)
    bad = np.flatnonzero(deviation > TIME_STEP_TOLERANCE * step)
    if bad.size:
        i = int(bad[0]) + 1
        raise UserError(
            f"data {data.source} {data.where(i)}: time step {steps[i - 1]:.6g} s (from "
            f"{time_column} = {t[i - 1]:.9g} to {t[i]:.9g}) differs from the median step "
            f"{step:.6g} s by more than {100 * TIME_STEP_TOLERANCE:g} %; time must be uniform "
            "(resample the record first)"
        )
    return step


def window(data: LogData, start_s: float | None, end_s: float | None) -> LogData:
    """The samples with ``start_s <= t_s <= end_s``."""
    t = data.columns["t_s"]
    keep = np.ones(t.size, dtype=bool)
    if start_s is not None:
        keep &= t >= start_s - 1e-9
    if end_s is not None:
        keep &= t <= end_s + 1e-9
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise UserError(f"--end {end_s:g} must be after --start {start_s:g}")
    if not np.any(keep):
        low = "-" if start_s is None else f"{start_s:g}"
        high = "-" if end_s is None else f"{end_s:g}"
        raise UserError(
            f"data {data.source}: no samples between {low} and {high} s (the record spans "
            f"{t[0]:g}-{t[-1]:g} s)"
        )
    return data.select(keep)
