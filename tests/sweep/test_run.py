"""Executors and robustness: a real LocalCluster, and an existing cluster reached through
``--scheduler``, give the in-process rows; a worker killed mid-sweep loses and duplicates
nothing; an interrupted sweep resumes to the same rows.

The worker kill runs last: the killed worker restarts in the background.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from headmotion.cli.app import main
from headmotion.errors import UserError
from headmotion.sweep.plan import SweepPlan
from headmotion.sweep.run import CHUNKS, DaskExecutor, InProcess, chunk_path, run_sweep
from tests.sweep.specs import SIMULATION, plan_of, write

# 48 scenarios of 4 s in 16 chunks: several chunks still run when the first one is back
LONGER = (
    SIMULATION.replace("samples = 2", "samples = 4")
    .replace("chunk_size = 5", "chunk_size = 3")
    .replace('"experiment.duration_s" = 2.0', '"experiment.duration_s" = 4.0')
)
CHUNK_COUNT = 16


class Interrupted(Exception):
    pass


def stop_after(count: int):
    seen: list[int] = []

    def on_chunk(chunk: int) -> None:
        seen.append(chunk)
        if len(seen) == count:
            raise Interrupted

    return on_chunk


def results(out: Path):
    return pq.read_table(out / "results.parquet").replace_schema_metadata(None)


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write(tmp_path_factory.mktemp("spec"), LONGER)


@pytest.fixture(scope="module")
def plan(spec_file: Path) -> SweepPlan:
    return plan_of(spec_file.parent, LONGER)


@pytest.fixture(scope="module")
def reference(plan: SweepPlan, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    run = run_sweep(plan, out, InProcess())
    assert run.table.num_rows == plan.n_scenarios == 48 and run.chunks == CHUNK_COUNT
    return out


def test_local_cluster_gives_the_in_process_rows(
    plan: SweepPlan, reference: Path, cluster: DaskExecutor, tmp_path: Path
) -> None:
    workers = cluster.client.scheduler_info()["workers"]
    assert len(workers) == 2
    assert all(address.startswith("tcp://127.0.0.1:") for address in workers)
    # other chunks, and one numba thread per worker instead of all cores here
    run = run_sweep(plan, tmp_path, cluster, chunk_size=7)
    assert run.chunks_run == run.chunks == 7
    assert run.executor == "Dask LocalCluster, 2 workers"
    assert results(tmp_path).equals(results(reference))


def test_an_existing_cluster_through_the_command_line(
    spec_file: Path, reference: Path, cluster: DaskExecutor, tmp_path: Path, capsys
) -> None:
    address = cluster.client.scheduler.address
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        main(["sweep", str(spec_file), "--scheduler", address, "--out", str(out)])
    printed = capsys.readouterr().out
    assert exit_info.value.code in (0, None)
    assert f"Dask cluster at {address}, 2 workers" in printed
    assert results(out).equals(results(reference))


def test_an_interrupted_sweep_resumes_to_the_same_rows(
    plan: SweepPlan, reference: Path, tmp_path: Path
) -> None:
    with pytest.raises(Interrupted):
        run_sweep(plan, tmp_path, InProcess(), on_chunk=stop_after(5))
    assert not (tmp_path / "results.parquet").exists()
    written = sorted((tmp_path / CHUNKS).glob("chunk-*.parquet"))
    assert len(written) == 5
    stamps = {path: path.stat().st_mtime_ns for path in written}
    # a torn chunk file (a crash mid-write of another program) is computed again
    torn = chunk_path(tmp_path, 1, CHUNK_COUNT)
    torn.write_bytes(torn.read_bytes()[:100])
    del stamps[torn]
    run = run_sweep(plan, tmp_path, InProcess(), resume=True)
    assert run.chunks_run == CHUNK_COUNT - 4 and run.scenarios_run == 48 - 12
    assert {path: path.stat().st_mtime_ns for path in stamps} == stamps  # not recomputed
    assert results(tmp_path).equals(results(reference))


def test_the_output_directory_belongs_to_one_sweep(
    plan: SweepPlan, reference: Path, tmp_path: Path
) -> None:
    with pytest.raises(UserError, match="already holds this sweep: pass --resume"):
        run_sweep(plan, reference, InProcess())
    other = plan_of(tmp_path, LONGER.replace("seed = 5", "seed = 6"))
    with pytest.raises(UserError, match="holds another sweep"):
        run_sweep(other, reference, InProcess(), resume=True)
    with pytest.raises(UserError, match="was chunked by 3"):
        run_sweep(plan, reference, InProcess(), chunk_size=4, resume=True)
    # a finished sweep resumes to itself without running anything
    again = run_sweep(plan, reference, InProcess(), resume=True)
    assert again.chunks_run == 0 and again.table.replace_schema_metadata(None).equals(
        results(reference)
    )


def test_a_worker_killed_mid_sweep_loses_and_duplicates_nothing(
    plan: SweepPlan, reference: Path, cluster: DaskExecutor, tmp_path: Path
) -> None:
    client = cluster.client
    pids = client.run(os.getpid)
    killed: list[tuple[str, int]] = []

    def kill_one_busy_worker(chunk: int) -> None:
        if killed:
            return
        busy = [address for address, keys in client.processing().items() if keys]
        assert busy, "no chunk in flight: the kill would prove nothing"
        victim = busy[0]
        killed.append((victim, len(client.processing()[victim])))
        os.kill(pids[victim], signal.SIGKILL)

    run = run_sweep(plan, tmp_path, cluster, on_chunk=kill_one_busy_worker)
    assert killed and killed[0][1] >= 1
    assert run.chunks_run == run.chunks == CHUNK_COUNT
    table = results(tmp_path)
    assert table.column("scenario").to_pylist() == list(range(plan.n_scenarios))  # once each
    assert table.equals(results(reference))
    assert len(list((tmp_path / CHUNKS).glob("chunk-*.parquet"))) == CHUNK_COUNT
