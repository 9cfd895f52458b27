"""Running a sweep: the executors, the chunk files, resume, and the assembled results.

Three executors run the same chunks (:func:`headmotion.sweep.chunk.run_chunk`):

* :class:`InProcess`: chunk after chunk in this process, each one batch on all cores;
* :func:`local_cluster`: a Dask ``LocalCluster`` started here, one worker process per core,
  one single-threaded batch per task;
* :func:`connect`: chunks submitted to an existing Dask scheduler.

Whatever the executor, this process writes every finished chunk, atomically, to
``DIR/chunks/chunk-NNNNN.parquet`` (so the workers need no shared file system), and once all
are there, their concatenation in scenario order to ``DIR/results.parquet``. ``DIR/spec.json``
records the spec's hash and the chunk size: a rerun with ``resume`` skips every chunk already
on disk, and a different spec in the same directory is refused. A chunk is written once, when
its first result arrives, and the assembled results are checked to hold every scenario exactly
once.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import pyarrow as pa
import pyarrow.parquet as pq

from headmotion.errors import UserError
from headmotion.io import atomic_path, write_text
from headmotion.sweep.chunk import (
    METADATA_KEY,
    chunk_indices,
    code_version,
    n_chunks,
    run_chunk,
)
from headmotion.sweep.plan import SweepPlan

CHUNKS = "chunks"
MANIFEST = "spec.json"
RESULTS = "results.parquet"
SCHEDULER_ADDRESS = re.compile(r"^(tcp|tls|ucx|ws|wss|inproc)://\S+$")
CONNECT_TIMEOUT_S = 10


class SweepFailed(RuntimeError):
    """A chunk could not be computed (it raised, or killed its workers too often).

    Finished chunks stay on disk; ``--resume`` continues from them.
    """


class Executor(Protocol):
    """Runs chunks and yields ``(chunk, rows)`` as each finishes, in any order."""

    description: str

    def run(
        self, plan: SweepPlan, chunks: list[int], chunk_size: int
    ) -> Iterator[tuple[int, pa.Table]]:
        """Run ``chunks``; closing the iterator early cancels what has not finished."""
        ...


class InProcess:
    """Chunks one after another in this process, each a batch on all cores (numba threads)."""

    def __init__(self, threads: int | None = None) -> None:
        import numba

        self.threads = threads
        self.description = f"in-process, {threads or numba.get_num_threads()} threads"

    def run(
        self, plan: SweepPlan, chunks: list[int], chunk_size: int
    ) -> Iterator[tuple[int, pa.Table]]:
        """Run each chunk in turn."""
        for chunk in chunks:
            yield chunk, run_chunk(plan, chunk, chunk_size, self.threads)


def chunk_task(plan: SweepPlan, chunk: int, chunk_size: int) -> tuple[int, pa.Table, str]:
    """What a Dask worker runs: one chunk on one thread, and the code version that ran it."""
    # one batch per Dask thread: a worker's threads already fill its cores
    return chunk, run_chunk(plan, chunk, chunk_size, threads=1), code_version()


class DaskExecutor:
    """Chunks as tasks on a Dask cluster, through ``client``."""

    def __init__(self, client: Any, description: str) -> None:
        self.client = client
        self.description = description

    def run(
        self, plan: SweepPlan, chunks: list[int], chunk_size: int
    ) -> Iterator[tuple[int, pa.Table]]:
        """Submit every chunk, then yield them as they complete.

        A worker that dies mid-chunk loses only its task: the scheduler runs it again
        elsewhere (up to ``distributed.scheduler.allowed-failures`` times).
        """
        from distributed import as_completed

        prefix = f"headmotion-sweep-{plan.spec_hash[:16]}-{chunk_size}"
        futures = {
            self.client.submit(
                chunk_task, plan, chunk, chunk_size, key=f"{prefix}-{chunk:06d}", pure=False
            ): chunk
            for chunk in chunks
        }
        ours = code_version()
        pending = set(futures)
        try:
            for future in as_completed(list(futures)):
                pending.discard(future)
                chunk = futures[future]
                try:
                    _, table, theirs = future.result()
                except Exception as exc:
                    raise SweepFailed(
                        f"chunk {chunk} failed on the cluster: {type(exc).__name__}: {exc}"
                    ) from exc
                if theirs != ours:
                    raise SweepFailed(
                        f"chunk {chunk} ran on a worker with other headmotion code (source "
                        f"{theirs}, here {ours}): install the same version everywhere"
                    )
                future.release()
                yield chunk, table
        finally:
            if pending:
                self.client.cancel(list(pending))


@contextlib.contextmanager
def local_cluster(n_workers: int) -> Iterator[DaskExecutor]:
    """A Dask LocalCluster of ``n_workers`` single-threaded worker processes on loopback."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    try:
        with Client(cluster) as client:
            yield DaskExecutor(client, f"Dask LocalCluster, {n_workers} workers")
    finally:
        cluster.close()


@contextlib.contextmanager
def connect(address: str) -> Iterator[DaskExecutor]:
    """An existing Dask cluster, by its scheduler's address.

    Raises
    ------
    UserError
        For an address that is not ``PROTOCOL://HOST:PORT`` or a scheduler that does not answer.
    """
    if not SCHEDULER_ADDRESS.match(address):
        raise UserError(f"--scheduler {address!r}: expected an address such as tcp://HOST:8786")
    from distributed import Client

    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as exc:
        raise UserError(
            f"--scheduler {address}: no Dask scheduler answered within {CONNECT_TIMEOUT_S} s "
            f"({type(exc).__name__})"
        ) from None
    with client:
        workers = len(client.scheduler_info().get("workers", {}))
        yield DaskExecutor(client, f"Dask cluster at {address}, {workers} workers")


@dataclass
class SweepRun:
    """What one call of :func:`run_sweep` did."""

    plan: SweepPlan
    out: Path
    chunk_size: int
    chunks: int
    chunks_run: int
    scenarios_run: int
    wall_s: float
    executor: str
    table: pa.Table
    warnings: list[str] = field(default_factory=list)

    @property
    def scenarios_per_s(self) -> float:
        """Scenarios computed per second of wall time in this call."""
        return self.scenarios_run / self.wall_s if self.wall_s > 0 else float("nan")


def chunk_path(out: Path, chunk: int, total: int) -> Path:
    """``DIR/chunks/chunk-00012.parquet``."""
    width = max(5, len(str(max(total - 1, 0))))
    return out / CHUNKS / f"chunk-{chunk:0{width}d}.parquet"


def _chunk_on_disk(path: Path, plan: SweepPlan, chunk: int, rows: int) -> dict[str, Any] | None:
    """The metadata of a complete chunk file of this sweep, or None."""
    try:
        meta = pq.read_metadata(path)
        info = json.loads((meta.metadata or {}).get(METADATA_KEY, b"{}"))
    except (OSError, ValueError, pa.ArrowException):
        return None
    if info.get("spec_hash") != plan.spec_hash or info.get("chunk") != chunk:
        return None
    if meta.num_rows != rows:
        return None
    return dict(info)


def _manifest(plan: SweepPlan, chunk_size: int) -> dict[str, Any]:
    return {
        "spec_hash": plan.spec_hash,
        "chunk_size": chunk_size,
        "chunks": n_chunks(plan.n_scenarios, chunk_size),
        "spec_file": plan.origin.removeprefix("sweep spec "),
        "spec": plan.described(),
        "report": plan.spec.report.model_dump(),
    }


def prepare(
    plan: SweepPlan, out: Path, chunk_size: int | None, resume: bool
) -> tuple[int, list[int], list[str]]:
    """Check ``out`` against the plan, record the manifest, and find the chunks to run.

    Returns the chunk size, the chunks still to run, and warnings (:func:`check_out_dir`
    raises for a directory that cannot take the sweep).
    """
    chunk_size = check_out_dir(plan, out, chunk_size, resume)
    total = n_chunks(plan.n_scenarios, chunk_size)
    # the manifest goes first: chunk files never exist without one naming their sweep
    write_text(out / MANIFEST, json.dumps(_manifest(plan, chunk_size), indent=2) + "\n")
    warnings: list[str] = []
    pending = []
    ours = code_version()
    others = set()
    for chunk in range(total):
        rows = len(chunk_indices(plan, chunk, chunk_size))
        info = _chunk_on_disk(chunk_path(out, chunk, total), plan, chunk, rows) if resume else None
        if info is None:
            pending.append(chunk)
        elif info.get("code") != ours:
            others.add(str(info.get("code")))
    if others:
        warnings.append(
            f"{total - len(pending)} chunks on disk were computed by other headmotion code "
            f"(source {', '.join(sorted(others))}; here {ours}); they are kept"
        )
    return chunk_size, pending, warnings


def check_out_dir(plan: SweepPlan, out: Path, chunk_size: int | None, resume: bool) -> int:
    """Check that ``out`` can take this sweep; return the chunk size to use.

    Raises
    ------
    UserError
        When ``out`` holds another sweep, was chunked differently, or holds this sweep
        without ``resume``.
    """
    manifest_path = out / MANIFEST
    if manifest_path.exists():
        try:
            recorded = json.loads(manifest_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise UserError(f"--out {out}: {MANIFEST} is unreadable; remove {out}") from None
        theirs = str(recorded.get("spec_hash"))
        if theirs != plan.spec_hash:
            raise UserError(
                f"--out {out} holds another sweep (spec hash {theirs[:12]}, this spec "
                f"{plan.spec_hash[:12]}): choose another --out or remove it"
            )
        if not resume:
            raise UserError(
                f"--out {out} already holds this sweep: pass --resume to finish it, or remove it"
            )
        recorded_size = int(recorded["chunk_size"])
        if chunk_size is not None and chunk_size != recorded_size:
            raise UserError(
                f"--chunk-size {chunk_size}: {out} was chunked by {recorded_size}; "
                "resume with the same chunk size"
            )
        chunk_size = recorded_size
    return chunk_size or plan.spec.sweep.chunk_size


def _check_rows(plan: SweepPlan, chunk: int, chunk_size: int, table: pa.Table) -> None:
    expected = list(chunk_indices(plan, chunk, chunk_size))
    if table.column("scenario").to_pylist() != expected:
        raise SweepFailed(f"chunk {chunk} came back with the wrong scenarios")


def assemble(plan: SweepPlan, out: Path, chunk_size: int) -> pa.Table:
    """Concatenate every chunk, in scenario order, into ``DIR/results.parquet``.

    Raises
    ------
    SweepFailed
        When a chunk is missing or the rows are not every scenario exactly once.
    """
    total = n_chunks(plan.n_scenarios, chunk_size)
    tables = []
    codes = set()
    for chunk in range(total):
        path = chunk_path(out, chunk, total)
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as exc:
            raise SweepFailed(f"chunk file {path} is missing or unreadable: {exc}") from exc
        info = json.loads((table.schema.metadata or {}).get(METADATA_KEY, b"{}"))
        codes.add(str(info.get("code")))
        tables.append(table.replace_schema_metadata(None))
    results = (
        pa.concat_tables(tables) if tables else pa.table({"scenario": pa.array([], pa.int64())})
    )
    if results.column("scenario").to_pylist() != list(range(plan.n_scenarios)):
        raise SweepFailed(f"the chunks in {out / CHUNKS} do not hold every scenario exactly once")
    meta = {"spec_hash": plan.spec_hash, "code": sorted(codes)}
    results = results.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()})
    with atomic_path(out / RESULTS) as temporary:
        pq.write_table(results, temporary)
    return results


def run_sweep(
    plan: SweepPlan,
    out: str | Path,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    resume: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
    on_chunk: Callable[[int], None] | None = None,
) -> SweepRun:
    """Run every chunk not yet on disk, then assemble ``DIR/results.parquet``.

    Parameters
    ----------
    plan
        The checked sweep (:func:`headmotion.sweep.check.load_spec`).
    out
        The output directory.
    executor
        Where chunks run; :class:`InProcess` by default.
    chunk_size
        Scenarios per chunk; default ``sweep.chunk_size`` (or, resuming, the recorded one).
    resume
        Keep the chunks already written for this spec in ``out``.
    on_progress
        Called with (scenarios done, total), once at the start and after each chunk.
    on_chunk
        Called with each chunk's index once it is on disk.
    """
    out = Path(out)
    executor = executor or InProcess()
    chunk_size, pending, warnings = prepare(plan, out, chunk_size, resume)
    total = n_chunks(plan.n_scenarios, chunk_size)
    remaining = sum(len(chunk_indices(plan, c, chunk_size)) for c in pending)
    done = plan.n_scenarios - remaining
    if on_progress is not None:
        on_progress(done, plan.n_scenarios)
    start = time.perf_counter()
    written: set[int] = set()
    results = executor.run(plan, pending, chunk_size)
    try:
        for chunk, table in results:
            if chunk in written:  # a late duplicate never overwrites or adds rows
                continue
            _check_rows(plan, chunk, chunk_size, table)
            with atomic_path(chunk_path(out, chunk, total)) as temporary:
                pq.write_table(table, temporary)
            written.add(chunk)
            done += table.num_rows
            if on_progress is not None:
                on_progress(done, plan.n_scenarios)
            if on_chunk is not None:
                on_chunk(chunk)
    finally:
        close = getattr(results, "close", None)
        if close is not None:
            close()
    wall = time.perf_counter() - start
    table = assemble(plan, out, chunk_size)
    return SweepRun(
        plan=plan,
        out=out,
        chunk_size=chunk_size,
        chunks=total,
        chunks_run=len(written),
        scenarios_run=remaining,
        wall_s=wall,
        executor=executor.description,
        table=table,
        warnings=warnings,
    )
