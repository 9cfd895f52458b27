"""Lock-step: ``headmotion run --lockstep`` against ``headmotion device-sim --lockstep`` over UDP
on 127.0.0.1 is the batch simulator, bit for bit, whatever the host's timing.

Nothing here depends on a deadline: each command is answered whenever it comes, and every wait
is bounded by the config's ``runtime.answer_timeout_s`` (or the start-up timeout of the
device-sim fixture).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from headmotion.config import Config, load_config
from headmotion.control.cascade import Mode
from headmotion.plant.faults import parse_fault
from headmotion.plant.head import parse_head_motion
from headmotion.runtime.device import DeviceError, UdpDevice
from headmotion.runtime.logs import ROW, read_events
from headmotion.runtime.loop import run_loop
from headmotion.sim.procedure import ProcedureResult, simulate_procedure
from tests.runtime.conftest import write_config

FAULTS = ["spike@3.1:0.05", "dropout@3.4:20", "overrun@3.7:30"]  # N, samples, ms
RUN_TIMEOUT_S = 300.0  # a subprocess that may compile the controller on a cold cache


def batch(config: Config, faults: list[str]) -> ProcedureResult:
    motion = parse_head_motion(config.procedure.head_motion)
    fault_list = [parse_fault(spec, config) for spec in faults]
    return simulate_procedure(config, Mode.FORCE_DOB, motion, fault_list, record=True)


def lockstep_run(port: int, config: Config) -> tuple[Any, list[float]]:
    """A whole procedure in lock-step; the result and the device time of every sample."""
    times: list[float] = []
    link = UdpDevice(("127.0.0.1", port), config.simulation.control_period_s, lockstep=True)
    link.open()
    try:
        result = run_loop(
            link,
            config,
            Mode.FORCE_DOB,
            False,
            None,
            on_sample=lambda row: times.append(float(row[ROW.t_s])),
            keep_commands=True,
            lockstep=True,
        )
    finally:
        link.close()
    return result, times


@pytest.mark.parametrize("faults", [[], FAULTS], ids=["clean", "faults"])
def test_lockstep_over_udp_is_the_batch_simulator(device_sim, faults: list[str]) -> None:
    config = load_config()
    expected = batch(config, faults)
    ts = config.simulation.control_period_s
    fault_args = [arg for spec in faults for arg in ("--fault", spec)]
    with device_sim("--lockstep", *fault_args) as sim:
        # two sessions against one device-sim: each starts from a fresh rig and clock
        runs = [lockstep_run(sim.port, config) for _ in range(2)]
        device = sim.stop()
    steps = expected.timeseries.shape[0]
    for result, times in runs:
        # the samples the controller saw are the simulator's steps, less those an overrun
        # held back (the drive kept the command through them, in both)
        k = np.rint(np.array(times) / ts).astype(int)
        assert k[0] == 0 and k[-1] == steps - 1 and np.all(np.diff(k) >= 1)
        assert len(k) == steps - (30 if faults else 0)
        np.testing.assert_array_equal(result.commands, expected.column("u_v")[k])
        assert result.success == expected.success and result.final_state == expected.final_state
        # the same states at the same samples
        states = [(round(e["t_s"] / ts), e["state"]) for e in result.events if e["kind"] == "state"]
        assert states == _state_changes(expected, ts)
        assert result.missed == 0 and result.overruns == 0
        assert result.packets["used"] == len(k) - 1  # every answer to a command, once
        assert result.packets["rejected"] == result.packets["lost"] == result.packets["late"] == 0
    assert device["sessions"] == 2 and device["lockstep"] and not device["watchdog_tripped"]
    assert device["periods"] == steps  # the second session's rig, from k = 0


def _state_changes(expected: ProcedureResult, ts: float) -> list[tuple[int, str]]:
    """The states the simulated procedure went through, with the step each began at."""
    changes: list[tuple[int, str]] = []
    for event in expected.events:
        if not changes or changes[-1][1] != event.state:
            changes.append((round(event.t_s / ts), event.state))
    return changes


@pytest.mark.parametrize("device_lockstep", [True, False], ids=["device-lockstep", "device-rt"])
def test_a_device_in_the_other_mode_is_refused_and_stays_free(
    device_sim, device_lockstep: bool
) -> None:
    config = load_config()
    args = ["--lockstep"] if device_lockstep else []
    with device_sim(*args) as sim:
        other = UdpDevice(
            ("127.0.0.1", sim.port),
            config.simulation.control_period_s,
            lockstep=not device_lockstep,
        )
        with pytest.raises(DeviceError, match="--lockstep") as refused:
            other.open()
        other.close()
        assert "\n" not in str(refused.value)
        # not paired with the refused one: a controller in its mode pairs at once
        same = UdpDevice(
            ("127.0.0.1", sim.port), config.simulation.control_period_s, lockstep=device_lockstep
        )
        same.open()
        same.close()
        device = sim.stop()
    assert device["refused_pairings"] >= 1 and device["sessions"] == 1


def test_run_lockstep_from_the_command_line(device_sim, tmp_path: Path) -> None:
    """``headmotion run --lockstep --procedure``: the procedure succeeds, the log's run/end
    event has the last sample's time, and the JSON summary has no NaN."""
    # a loaded host may take longer than the default 2 s to answer the pairing
    config_file = write_config(tmp_path / "slow.toml", "[runtime]\nanswer_timeout_s = 30.0\n")
    config = load_config(path=config_file)
    expected = batch(config, [])
    log = tmp_path / "run"
    with device_sim("--lockstep", "--config", str(config_file)) as sim:
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "headmotion",
                "run",
                "--lockstep",
                "--procedure",
                "--device",
                sim.url,
                "--log",
                str(log),
                "--no-telemetry",
                "--no-commands",
                "--json",
                "--config",
                str(config_file),
            ],
            capture_output=True,
            text=True,
            timeout=RUN_TIMEOUT_S,
        )
        sim.stop()
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout, parse_constant=lambda name: pytest.fail(f"{name} in JSON"))
    assert summary["success"] and summary["final_state"] == "DONE"
    assert summary["samples"] == expected.timeseries.shape[0]
    assert summary["jitter_us"] == {"p50": None, "p99": None, "max": None}
    assert summary["realtime"]["scheduler"] == "not requested (lock-step)"
    assert all(repr(e["t_s"]) == repr(round(e["t_s"], 3)) for e in summary["events"])
    _, events, _ = read_events(log)
    end = [e for e in events if e[1] == "run" and e[2] == "end"]
    last_t = (expected.timeseries.shape[0] - 1) * config.simulation.control_period_s
    assert len(end) == 1 and end[0][0] == pytest.approx(last_t, abs=1e-9)


def test_a_device_in_lockstep_sleeps_in_its_socket_even_when_asked_to_spin() -> None:
    """``--spin`` keeps a core busy to answer within µs of a deadline; lock-step has none, and
    a spinning lock-step device only took a core from the controller it waits for."""
    from headmotion.runtime.devicesim import DeviceSim

    config = load_config()
    motion = parse_head_motion(config.procedure.head_motion)
    for lockstep, spins in ((False, True), (True, False)):
        device = DeviceSim(config, motion, spin=True, lockstep=lockstep)
        try:
            assert device.spin is spins
        finally:
            device.socket.close()
