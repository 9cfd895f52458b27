"""The real-time loop: the same commands as the batch simulator, requests, a full disk.

The tests of the loop's logic run it in lock-step (``lockstep=True``): no sleeping to deadlines
and time counted by the device's clock, so they hold on a loaded host. Two run the real-time
schedule against devices in process, which answer at once: they assert what holds however late
the host wakes (counts, the shape of the timing figures), never a time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.plant.head import parse_head_motion
from headmotion.procedure import supervisor as sup
from headmotion.runtime.devicesim import ReplayDevice, SimDevice
from headmotion.runtime.logs import ROW, RunLog, read_events, read_samples, reserved_events
from headmotion.runtime.loop import RequestSource, WarmUpRule, run_loop
from headmotion.sim.procedure import simulate_procedure


def test_commands_equal_the_batch_simulator_on_recorded_inputs() -> None:
    """The simulator's sensor readings, replayed through the loop in lock-step, give its
    commands exactly, and the loop ends on the simulator's last step."""
    config = load_config()
    motion = parse_head_motion(config.procedure.head_motion)
    batch = simulate_procedure(config, Mode.FORCE_DOB, motion, record=True)
    assert batch.success
    n = 1 + int(np.count_nonzero(batch.column("t_s")))  # the rows the procedure ran
    force = batch.column("force_measured_n")[:n]
    device = ReplayDevice(
        config.simulation.control_period_s,
        batch.column("t_s")[:n],
        batch.column("encoder_mm")[:n],
        np.nan_to_num(force),
        np.isfinite(force).astype(float),
        batch.column("cutter_mm")[:n],
    )
    result = run_loop(device, config, Mode.FORCE_DOB, False, None, lockstep=True)
    # both stop 0.5 s of device time after DONE
    m = result.samples
    assert m == n
    assert result.final_state == "DONE" and result.success
    sent = m - 1  # the last sample's command is not sent: the run has ended
    np.testing.assert_array_equal(device.commands[:sent], batch.column("u_v")[:sent])
    assert np.count_nonzero(device.commands[:sent]) > 0.9 * sent


def test_hold_force_against_the_in_process_rig() -> None:
    config = load_config()
    device = SimDevice(config, parse_head_motion(config.procedure.head_motion))
    result = run_loop(device, config, Mode.FORCE_DOB, True, 4.5, lockstep=True)
    assert result.success, result.reason
    assert result.reason == "held the contact force to the end"
    states = [event["state"] for event in result.events if event["kind"] == "state"]
    assert "SETTLE" in states and states[-1] == "RETRACT"  # the end retracts from contact
    assert result.packets["lost"] == 0 and result.missed == 0


def test_operator_requests_reach_the_supervisor() -> None:
    requests = RequestSource()
    assert not requests.submit(99)  # not a safety request: refused
    assert requests.take() == sup.REQUEST_NONE
    config = load_config()
    device = SimDevice(config, parse_head_motion(config.procedure.head_motion))
    seen: list[float] = []

    def on_sample(row: np.ndarray) -> None:
        seen.append(row[0])
        if len(seen) == 1500:
            assert requests.submit(sup.REQUEST_HOLD)

    result = run_loop(
        device,
        config,
        Mode.FORCE_DOB,
        True,
        2.5,
        requests=requests,
        on_sample=on_sample,
        lockstep=True,
    )
    assert "HOLD" in [event["state"] for event in result.events]
    assert not result.success  # held by the operator, so not held to the end


def test_full_disk_raises_an_alarm_and_the_events_reach_the_reserve(tmp_path: Path) -> None:
    config = load_config()
    runtime = config.runtime
    log = RunLog(
        tmp_path,
        config,
        runtime.log_ring_samples,
        0.02,
        runtime.log_reserve_bytes,
        disk_budget_bytes=200_000,  # a few hundred samples, then ENOSPC
    )
    device = SimDevice(config, parse_head_motion(config.procedure.head_motion))
    result = run_loop(device, config, Mode.FORCE_DOB, False, None, log=log, lockstep=True)
    log.close()
    assert result.log_disk_full
    assert result.success, result.reason  # the procedure itself is not stopped by the log
    assert any(event["alarm"] == "log-disk-full" for event in result.events)
    reserved = list(reserved_events(tmp_path))
    assert reserved[0]["alarm"] == "log-disk-full" and "No space" in reserved[0]["detail"]
    states = [event["state"] for event in reserved if event["kind"] == "state"]
    assert "DONE" in states  # the safety events after the disk filled are in the reserve
    recovered = read_samples(tmp_path / "timeseries.mcap")
    # the time series stops at the full disk; a chunk is closed every flush period of the
    # samples' own time however fast the lock-step run goes, so the chunks closed before the
    # budget ran out are whole on disk, whatever the host's speed
    flush_rows = round(0.02 / config.simulation.control_period_s)
    assert flush_rows <= len(recovered.rows) < result.samples
    _, events, flushes = read_events(tmp_path)
    assert flushes and flushes[-1][0] <= len(recovered.rows)
    assert events[0][1] == "state"


def test_a_device_that_falls_silent_is_lost_within_the_missing_budget() -> None:
    """The samples stop: the supervisor sees them missing, and disables the drive after
    ``max_missing_samples``; the loop then ends by itself."""
    config = load_config()
    ts = config.simulation.control_period_s
    n = 400
    t = np.arange(n) * ts
    force = np.random.default_rng(1).normal(0.0, 1e-3, n)  # a live sensor at rest
    device = ReplayDevice(
        ts,
        t,
        np.zeros(n),
        force,
        np.ones(n),
        np.zeros(n),
        lead=WarmUpRule.from_config(config).window,
    )
    modes: list[float] = []
    result = run_loop(
        device,
        config,
        Mode.FORCE_DOB,
        False,
        None,
        on_sample=lambda row: modes.append(row[ROW.supervisor_state]),
        realtime=False,
    )
    assert result.samples == n
    assert 0 < result.missed < config.runtime.silence_timeout_s / ts
    assert result.final_state == "DISABLE" and "position-lost" in result.reason
    assert sup.ARMED in modes[:n]
    first_disabled = modes.index(sup.DISABLE)
    assert first_disabled - n + 1 == config.supervisor.max_missing_samples + 1
    assert math.isfinite(result.jitter_us["p99"])


def test_a_stop_request_ends_the_run_as_its_duration_would() -> None:
    """``stop`` (SIGINT or SIGTERM in ``headmotion run``) with the tube in contact: a RETRACT,
    then the run ends, long before its duration."""
    config = load_config()
    device = SimDevice(config, parse_head_motion(config.procedure.head_motion))
    seen: list[float] = []
    result = run_loop(
        device,
        config,
        Mode.FORCE_DOB,
        True,
        60.0,
        on_sample=lambda row: seen.append(row[ROW.procedure_state]),
        lockstep=True,
        stop=lambda: len(seen) > 3000,  # in SETTLE, holding the force
    )
    states = [event["state"] for event in result.events if event["kind"] == "state"]
    assert "SETTLE" in states and states[-1] == "RETRACT"
    assert result.final_state == "RETRACT"
    ts = config.simulation.control_period_s
    assert 3000 < result.samples < 3000 + config.runtime.end_timeout_s / ts + 2


def test_the_real_time_schedule_accounts_for_every_period() -> None:
    """The real-time path (synchronisation, sleeping to deadlines, the timing figures) against
    the in-process rig: each period is one sample, every sample after the first answers a
    command, and the figures are well formed. A late host runs fewer periods, never more."""
    config = load_config()
    device = SimDevice(config, parse_head_motion(config.procedure.head_motion))
    duration_s = 2.0
    result = run_loop(device, config, Mode.FORCE_DOB, True, duration_s, realtime=False)
    ts = config.simulation.control_period_s
    assert result.missed == 0 and result.packets["used"] == result.samples - 1
    assert 0 < result.samples <= (duration_s + config.runtime.end_timeout_s) / ts + 2
    jitter = result.summary()["jitter_us"]
    assert all(math.isfinite(value) and value >= 0.0 for value in jitter.values())
    assert jitter["p50"] <= jitter["p99"] <= jitter["max"]
    assert 0 <= result.overruns <= result.samples
    assert 0.0 < result.compute_us["p50"] <= result.compute_us["p99"] <= result.compute_us["max"]
    assert result.realtime.scheduler == "not requested"


def test_a_hold_longer_than_the_procedures_limit_is_judged_held() -> None:
    """``run --hold-force --duration D`` with D beyond ``procedure.timeout_s``: a hold that
    lasted the duration is held, not a procedure "not finished within procedure.timeout_s"
    (the whole-run limit of a hold is its duration; the steps before it keep theirs)."""
    from headmotion.config import with_overrides
    from headmotion.procedure import steps

    config = with_overrides(load_config(), {"procedure": {"timeout_s": 4.0}})
    device = SimDevice(config, parse_head_motion(config.procedure.head_motion))
    duration_s = 6.0
    result = run_loop(device, config, Mode.FORCE_DOB, True, duration_s, lockstep=True)
    assert result.reason != steps.REASONS[steps.REASON_TIMEOUT]
    assert result.success and result.reason == "held the contact force to the end"
    assert result.end_t_s >= duration_s  # it held to the end of the duration, past 4 s
