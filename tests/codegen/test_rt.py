"""hm_rt, the C real-time loop, against ``headmotion device-sim`` on loopback: it pairs, its
commands are all taken by the device (none rejected: well formed, fresh, signed with the
session key), and its errors are one line, exit 2. Nothing here depends on the host keeping
deadlines: how well the loop keeps them is measured in benchmarks/runtime.py --engine c."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from headmotion.codegen.export import generate, write_export
from headmotion.codegen.verify import make
from headmotion.config import Config, with_overrides
from headmotion.control.cascade import Mode
from headmotion.procedure import outcome, steps
from headmotion.procedure.controller import STATE
from tests.cli.test_paper import assert_user_error
from tests.runtime.conftest import DeviceSimProcess

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make"
)


@pytest.fixture(scope="module")
def hm_rt(tmp_path_factory: pytest.TempPathFactory, paper_config: Config) -> Path:
    folder = tmp_path_factory.mktemp("rt")
    write_export(generate(paper_config, (Mode.FORCE_DOB,)), folder, paper_config)
    make(folder, "hm_rt")
    return folder / "hm_rt"


def run_rt(binary: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(binary), *args], capture_output=True, text=True, timeout=60, check=False
    )


@pytest.mark.parametrize("keyed", [False, True], ids=["plain", "keyed"])
def test_pairs_and_every_command_is_taken(hm_rt: Path, tmp_path: Path, keyed: bool) -> None:
    key_args: list[str] = []
    if keyed:
        key = tmp_path / "key"
        key.write_text("0123456789abcdef0123456789abcdef\n")
        key_args = ["--key-file", str(key)]
    sim = DeviceSimProcess(key_args)
    try:
        state = tmp_path / "state.txt"
        done = run_rt(
            hm_rt,
            "--device",
            sim.url,
            "--hold-force",
            "--duration",
            "1",
            "--state",
            str(state),
            *key_args,
        )
        summary = sim.stop()
    finally:
        if sim.process.poll() is None:
            sim.process.kill()
            sim.process.wait()
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["engine"] == "c"
    assert result["samples"] > 0
    assert set(result["packets"]) == {"lost", "late", "duplicate", "bad_checksum", "rejected"}
    # no sample was corrupted on the way (the rest of hm_rt's counts depend on the host's
    # timing: a watchdog trip under load sends samples that answer nothing new)
    assert result["packets"]["bad_checksum"] == 0
    packets = summary["packets"]
    assert summary["sessions"] == 1
    assert packets["used"] > 50  # the warm-up's 50 exchanges at least
    for reason in ("malformed", "bad_key", "bad_checksum", "replayed", "invalid"):
        assert packets[reason] == 0, (reason, packets)
    # the final state is a controller state the outcome function reads
    verdict = outcome.device_verdict(np.loadtxt(state), True)
    assert verdict.final_state


def test_a_hold_longer_than_the_procedure_limit_is_not_a_timeout(
    tmp_path: Path, paper_config: Config
) -> None:
    """As the Python loop's ``held_config``: with ``--hold-force`` the whole-run limit covers
    the hold and its retract. Exported with a 0.5 s ``procedure.timeout_s``, a 1.5 s hold
    never fails on it (a host that misses deadlines may end it otherwise, never so)."""
    short = with_overrides(paper_config, {"procedure": {"timeout_s": 0.5}})
    folder = tmp_path / "c"
    write_export(generate(short, (Mode.FORCE_DOB,)), folder, short)
    make(folder, "hm_rt")
    sim = DeviceSimProcess([])
    try:
        state = tmp_path / "state.txt"
        done = run_rt(
            folder / "hm_rt",
            "--device",
            sim.url,
            "--hold-force",
            "--duration",
            "1.5",
            "--state",
            str(state),
        )
        sim.stop()
    finally:
        if sim.process.poll() is None:
            sim.process.kill()
            sim.process.wait()
    assert done.returncode == 0, done.stderr
    procedure = np.loadtxt(state)[STATE.procedure : STATE.procedure + steps.N_STATE]
    assert int(procedure[steps.STATE.reason]) != steps.REASON_TIMEOUT


def test_a_refused_pairing_is_one_line(hm_rt: Path) -> None:
    sim = DeviceSimProcess(["--lockstep"])
    try:
        done = run_rt(hm_rt, "--device", sim.url, "--hold-force", "--duration", "1")
    finally:
        sim.process.kill()
        sim.process.wait()
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "refused the pairing" in lines[0], done.stderr
    assert "lock-step on" in lines[0]


def test_usage_errors_are_one_line(hm_rt: Path) -> None:
    for args, fragment in (
        ([], "usage"),
        (["--device", "udp://localhost:9"], "IPv4"),
        (["--device", "udp://127.0.0.1:9", "--duration", "-1"], "--duration"),
        (["--device", "udp://127.0.0.1:9", "--mode", "0"], "--mode"),
    ):
        done = run_rt(hm_rt, *args)
        assert done.returncode == 2
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], (args, done.stderr)


RUN_ARGS = ["run", "--device", "udp://127.0.0.1:9"]


def test_run_engine_c_refuses_what_it_lacks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert_user_error(
        [*RUN_ARGS, "--hold-force", "--duration", "1", "--engine", "c", "--log", str(tmp_path)],
        capsys,
        "--log: not available with --engine c",
    )
    assert_user_error(
        [*RUN_ARGS, "--procedure", "--engine", "rust"],
        capsys,
        "--engine 'rust'",
    )
