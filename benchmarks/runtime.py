"""The real-time runtime against ``headmotion device-sim`` on loopback, measured in one run.

Measured:

1. ``headmotion.runtime.loop.run_loop`` in this process, ``--hold-force``, mode force+dob, the
   default configuration (Ts = 1 ms), for ``--duration`` s against ``headmotion device-sim``
   in its own process on 127.0.0.1 (``UdpDevice``, the wire protocol over UDP): period jitter
   (how late the loop woke for its absolute deadlines, p50/p99/max), overruns, packets lost,
   late, duplicate, with a bad checksum or otherwise rejected, samples missed, and the
   controller's CPU time per sample;
2. the baseline in the same run: a plain ``time.sleep``-to-absolute-deadline loop at the same
   rate, no work and no socket, for ``--sleep-duration`` s, its lateness measured as the
   runtime measures its own; then the ratios runtime / plain sleep at p50 and p99.

3. the same loop with the run's log and telemetry as ``headmotion run`` has them, measured in
   the same invocation, first: "log process" is the arrangement that ships (issue 18: the
   log, telemetry and the command channel in a writer process of their own, fed by a ring in
   shared memory, ``headmotion.runtime.writer``); "log thread in process" is the arrangement
   before it (``RunLog``'s writer thread, the telemetry and command threads in the loop's
   process, sharing its GIL), kept for this comparison (``--log-in-process`` measures it, on
   by default; ``--no-log-in-process`` skips it); "loop alone" has no log at all. Each is a
   fresh device-sim and a run of ``--duration`` s.

The run starts against a fresh device-sim up to ``--attempts`` times when the device does not
answer the loop's first commands (``DeviceError``); failed starts are reported.

``--flood RATE`` adds, to the run of the loop alone, a stranger on another local port that
sends RATE valid-looking COMMANDs a second (with a random session id) to device-sim's port for
``--flood-s`` s (default 5), starting 1 s into the run: the on-time answers (used and not late,
of the periods) and device-sim's ``unknown_peer`` count are reported (issue 18: 50 000/s for
5 s, on-time answers ≥ 99 %, no watchdog trip).

``--trials N`` instead runs the acceptance loop of issue 18: ``N`` runs of ``headmotion run``
(``--kind hold-force``: ``--hold-force --duration D``; ``procedure``: ``--procedure``;
``lockstep``: ``--lockstep --procedure`` against ``device-sim --lockstep``, its commands
compared with the batch simulator's) against a fresh ``headmotion device-sim``, each in its own
processes, recording the steal time of every CPU from ``/proc/stat`` every 10 ms across each
run. A failed run that coincides with a steal gap over 20 ms (one CPU's steal growing by more
than 20 ms within one sampling interval) is reported as such, with the gap, and repeated; no
other failure is excused.

``--kill-replay N`` instead runs ``N`` trials of the kill-and-replay acceptance: ``headmotion
run --hold-force`` in real time against device-sim through a recording proxy, ``kill -9`` of
the run once 500 commands have enabled the drive, and at once the last 400 captured commands
sent again from the run's address at 1 kHz; device-sim's watchdog event gives how long after
the last genuine command it tripped, which must be within ``runtime.watchdog_ms`` + 10 ms
(the replayed commands are counted ``replayed`` and do not feed it).

Targets (issue: on this machine, without real-time privileges): 0 lost packets, p99 jitter
≤ 250 µs, overruns ≤ 0.1 % of the periods. Real-time scheduling is asked for only with
``--realtime``. The machine is shared: read the percentiles and the ratios, not one run's
maximum.

Usage::

    python benchmarks/runtime.py [--duration 60] [--sleep-duration 10] [--realtime] [--spin]
                                 [--port N] [--attempts 5] [--json]
    python benchmarks/runtime.py --trials 10 --kind hold-force|procedure|lockstep
                                 [--duration 60] [--realtime] [--spin] [--json]
    python benchmarks/runtime.py --kill-replay 5 [--realtime] [--spin] [--json]
    (and --no-log-in-process to skip the arrangement before the process split)
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from headmotion.config import Config, load_config
from headmotion.control.cascade import MODE_LABELS, Mode
from headmotion.runtime.device import DeviceError, UdpDevice
from headmotion.runtime.loop import (
    percentiles_us,
    release_realtime,
    request_realtime,
    run_loop,
    warm_up,
)

HOST = "127.0.0.1"
MODE = Mode.FORCE_DOB
STARTUP_TIMEOUT_S = 300.0  # device-sim compiles the rig on a cold numba cache
STOP_TIMEOUT_S = 10.0
DEVICE_SIM_SPARE_S = 600.0  # device-sim stops by itself this long after the run should end

# the targets of the issue
MAX_LOST_PACKETS = 0
MAX_JITTER_P99_US = 250.0
MAX_OVERRUN_PERCENT = 0.1


class BenchmarkError(Exception):
    """The measurement could not be made (device-sim did not start, the device went)."""


def free_udp_port() -> int:
    """A UDP port on loopback that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((HOST, 0))
        return int(probe.getsockname()[1])


def parse_events(text: str) -> list[dict[str, Any]]:
    """The JSON event lines device-sim printed (other lines are skipped)."""
    events = []
    for line in text.splitlines():
        with contextlib.suppress(ValueError):
            event = json.loads(line)
            if isinstance(event, dict):
                events.append(event)
    return events


@contextlib.contextmanager
def device_sim(
    port: int, spin: bool, serve_s: float, lockstep: bool = False, realtime: bool = False
) -> Iterator[dict[str, Any]]:
    """``python -m headmotion device-sim`` on ``port``, listening; stopped on the way out.

    Yields a dict that gets ``"events"`` (every JSON line device-sim printed, its summary
    last) once the process has stopped, however the block ends.
    """
    command = [
        sys.executable,
        "-m",
        "headmotion",
        "device-sim",
        "--port",
        str(port),
        "--duration",
        f"{serve_s:g}",
    ]
    if spin:
        command.append("--spin")
    if lockstep:
        command.append("--lockstep")
    if realtime:
        command.append("--realtime")  # the rig's side asks for SCHED_FIFO too
    info: dict[str, Any] = {"command": command, "events": []}
    with tempfile.TemporaryFile() as errors:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=errors)
        assert process.stdout is not None
        seen = b""
        try:
            seen = wait_listening(process, process.stdout, port, errors)
            yield info
        finally:
            rest = stop(process)
            info["events"] = parse_events((seen + rest).decode(errors="replace"))


def wait_listening(
    process: subprocess.Popen[bytes], stdout: IO[bytes], port: int, errors: IO[bytes]
) -> bytes:
    """Read device-sim's stdout until its ``listening`` event; what was read."""
    fd = stdout.fileno()
    seen = b""
    give_up = time.monotonic() + STARTUP_TIMEOUT_S
    while True:
        for event in parse_events(seen.decode(errors="replace")):
            if event.get("event") == "listening":
                if event.get("port") != port:
                    raise BenchmarkError(f"device-sim listens on {event.get('port')}, not {port}")
                return seen
        remaining = give_up - time.monotonic()
        if remaining <= 0:
            raise BenchmarkError(f"device-sim did not listen within {STARTUP_TIMEOUT_S:g} s")
        ready, _, _ = select.select([fd], [], [], remaining)
        chunk = os.read(fd, 65536) if ready else b""
        if ready and not chunk:  # end of file: device-sim has exited
            process.wait()
            errors.seek(0)
            message = errors.read().decode(errors="replace").strip().splitlines()
            raise BenchmarkError(
                f"device-sim exited with status {process.returncode} before listening"
                + (f": {message[-1]}" if message else "")
            )
        seen += chunk


def stop(process: subprocess.Popen[bytes]) -> bytes:
    """SIGTERM (device-sim then prints its summary), SIGKILL if it lingers; the rest of its
    stdout."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        rest, _ = process.communicate(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        rest, _ = process.communicate()
    return rest or b""


ARRANGEMENTS = ("log thread in process", "log process", "loop alone")


def measure_runtime(
    config: Config, port: int, duration_s: float, realtime: bool, arrangement: str = "loop alone"
) -> dict[str, Any]:
    """``run_loop`` against the device-sim on ``port``, with the log and telemetry in the
    ``arrangement`` of :data:`ARRANGEMENTS`: its numbers."""
    from headmotion.runtime.logs import RunLog
    from headmotion.runtime.loop import Status
    from headmotion.runtime.telemetry import Endpoint, RuntimeChannels
    from headmotion.runtime.writer import WriterProcess

    link = UdpDevice(
        (HOST, port),
        config.simulation.control_period_s,
        HOST,
        answer_timeout_s=config.runtime.answer_timeout_s,
    )
    runtime = config.runtime
    anywhere = Endpoint(HOST, 0)
    with tempfile.TemporaryDirectory() as folder:
        log: Any = None
        channels: Any = None
        writer: Any = None
        status = None
        requests = None
        on_sample = None
        if arrangement == "log thread in process":  # as headmotion run was before issue 18
            log = RunLog(
                folder,
                config,
                runtime.log_ring_samples,
                runtime.log_flush_s,
                runtime.log_reserve_bytes,
            )
            from headmotion.runtime.loop import RequestSource

            requests = RequestSource()
            channels = RuntimeChannels(config, requests, anywhere, anywhere, on_command=log.event)
            channels.start()
            on_sample = channels.on_sample
        elif arrangement == "log process":  # as headmotion run is
            writer = WriterProcess(config, folder, anywhere, anywhere)
            log, requests = writer.log, writer.requests
            status = Status(values=writer.ring.status)
        link.open()
        try:
            result = run_loop(
                link,
                config,
                MODE,
                True,
                duration_s,
                log=log,
                status=status,
                requests=requests,
                on_sample=on_sample,
                realtime=realtime,
            )
        finally:
            link.close()
            if channels is not None:
                channels.close()
            if writer is not None:
                writer.close()
            elif log is not None:
                log.close()
    periods = result.samples + result.missed
    packets = {
        key: result.packets[key]
        for key in ("lost", "late", "duplicate", "bad_checksum", "rejected")
    }
    return {
        "samples": result.samples,
        "missed": result.missed,
        "periods": periods,
        "overruns": result.overruns,
        "overrun_percent": 100.0 * result.overruns / periods if periods else math.nan,
        "jitter_us": result.jitter_us,
        "compute_us": result.compute_us,
        "packets": packets,
        "final_state": result.final_state,
        "success": result.success,
        "reason": result.reason,
        "timing_lost": sum("timing-lost" in event["alarm"] for event in result.events),
        "realtime": {
            "scheduler": result.realtime.scheduler,
            "memory_lock": result.realtime.memory_lock,
        },
    }


def build_c_loop(config: Config) -> Path:
    """``headmotion export-c`` of ``config`` (mode force+dob) into a temporary folder, with
    ``hm_rt`` built by its Makefile: the C real-time loop's binary."""
    from headmotion.codegen.export import generate, write_export
    from headmotion.codegen.verify import make

    folder = Path(tempfile.mkdtemp(prefix="hm-rt-"))
    write_export(generate(config, (MODE,)), folder, config)
    make(folder, "hm_rt")
    return folder / "hm_rt"


def measure_c_runtime(binary: Path, port: int, duration_s: float, realtime: bool) -> dict[str, Any]:
    """``hm_rt --hold-force`` against the device-sim on ``port``, in its own process, with
    /proc/stat's steal time sampled across the run: its numbers, in measure_runtime's keys."""
    from headmotion.procedure import outcome
    from headmotion.procedure import supervisor as sup

    with tempfile.TemporaryDirectory() as folder:
        state_path = Path(folder) / "state.txt"
        command = [str(binary), "--device", f"udp://{HOST}:{port}", "--hold-force"]
        command += ["--mode", str(int(MODE)), "--duration", f"{duration_s:g}"]
        command += ["--state", str(state_path)]
        if realtime:
            command.append("--realtime")
        with StealSampler() as steal:
            started = time.monotonic()
            done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise DeviceError(done.stderr.strip() or f"hm_rt exited {done.returncode}")
        result = json.loads(done.stdout)
        verdict = outcome.device_verdict(np.loadtxt(state_path), True)
    # each timing-lost trip with the steal gaps (>= 10 ms on one CPU) within 100 ms of it;
    # the device's clock starts at the pairing, a few ms after hm_rt started
    trips = []
    for event in result["events"]:
        if event["new_alarms"] & sup.ALARM.timing_lost:
            at = started + event["t_s"]
            near = [gap for when, gap in steal.gaps if abs(when - at) <= 0.1]
            trips.append({"t_s": event["t_s"], "steal_gaps_ms_within_100ms": near})
    periods = result["samples"] + result["missed"]
    return {
        "samples": result["samples"],
        "missed": result["missed"],
        "periods": periods,
        "overruns": result["overruns"],
        "overrun_percent": 100.0 * result["overruns"] / periods if periods else math.nan,
        "jitter_us": {k: (math.nan if v is None else v) for k, v in result["jitter_us"].items()},
        "compute_us": result["compute_us"],
        "packets": result["packets"],
        "final_state": verdict.final_state,
        "success": verdict.success,
        "reason": verdict.reason,
        "timing_lost": len(trips),
        "realtime": result["realtime"],
        "steal_ms": {"total": steal.total_ms, "largest_gap": steal.max_gap_ms},
        "timing_lost_events": trips,
        "steal_gaps": len(steal.gaps),
    }


def measure_plain_sleep(config: Config, duration_s: float, realtime: bool) -> dict[str, Any]:
    """``time.sleep`` to absolute deadlines ``t0 + k Ts``, nothing else: lateness and overruns
    counted as ``run_loop`` counts them (|wake - deadline|; an overrun is a wake later than the
    late margin, or an interval longer than a period plus the margin; a whole period lost
    restarts the schedule), with the collector off as in the loop."""
    period_ns = round(config.simulation.control_period_s * 1e9)
    margin_ns = round(config.runtime.late_margin * period_ns)
    periods = max(1, round(duration_s * 1e9 / period_ns))
    lateness = np.zeros(periods)
    granted = request_realtime() if realtime else None
    gc.collect()
    gc.disable()
    overruns = 0
    try:
        start = time.monotonic_ns()
        wake = start
        for seq in range(1, periods + 1):
            deadline = start + seq * period_ns
            remaining = deadline - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining * 1e-9)
            previous_wake = wake
            wake = time.monotonic_ns()
            late = wake - deadline
            lateness[seq - 1] = abs(late)
            if late > margin_ns or wake - previous_wake > period_ns + margin_ns:
                overruns += 1
            if late > period_ns:
                start += late
    finally:
        gc.enable()
        if realtime:
            release_realtime()
    return {
        "periods": periods,
        "overruns": overruns,
        "overrun_percent": 100.0 * overruns / periods,
        "jitter_us": percentiles_us(lateness),
        "realtime": {
            "scheduler": granted.scheduler if granted else "not requested",
            "memory_lock": granted.memory_lock if granted else "not requested",
        },
    }


def ratio(numerator: float, denominator: float) -> float | None:
    """numerator / denominator, or None when it is not a number."""
    if not (math.isfinite(numerator) and math.isfinite(denominator)) or denominator <= 0.0:
        return None
    return numerator / denominator


def targets(runtime: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The issue's targets against the runtime's numbers."""
    lost = runtime["packets"]["lost"]
    p99 = runtime["jitter_us"]["p99"]
    overrun = runtime["overrun_percent"]
    return {
        "lost_packets": {"limit": MAX_LOST_PACKETS, "measured": lost, "passed": lost == 0},
        "jitter_p99_us": {
            "limit": MAX_JITTER_P99_US,
            "measured": p99,
            "passed": bool(p99 <= MAX_JITTER_P99_US),
        },
        "overrun_percent": {
            "limit": MAX_OVERRUN_PERCENT,
            "measured": overrun,
            "passed": bool(overrun <= MAX_OVERRUN_PERCENT),
        },
    }


MAX_C_JITTER_P99_US = 50.0
"""Issue 19's bound on the C loop's p99 period jitter with --realtime, µs."""


def c_targets(c: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Issue 19's targets against the C loop's numbers."""
    p99 = c["jitter_us"]["p99"]
    lost = c["packets"]["lost"]
    return {
        "jitter_p99_us": {"limit": MAX_C_JITTER_P99_US, "measured": p99, "passed": p99 <= 50.0},
        "lost_packets": {"limit": 0, "measured": lost, "passed": lost == 0},
        "timing_lost": {"limit": 0, "measured": c["timing_lost"], "passed": c["timing_lost"] == 0},
        "held_the_force": {"limit": True, "measured": c["success"], "passed": bool(c["success"])},
    }


def device_summary(events: list[dict[str, Any]]) -> dict[str, Any] | None:
    """device-sim's summary event, if it printed one."""
    summaries = [event for event in events if event.get("event") == "summary"]
    return summaries[-1] if summaries else None


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Both measurements; the numbers."""
    config = load_config()
    load_before = os.getloadavg()
    began = time.monotonic()
    plain = measure_plain_sleep(config, args.sleep_duration, args.realtime)
    warm_up(config, MODE)  # the controller compiled (or loaded) before the device is opened
    serve_s = args.duration + config.runtime.end_timeout_s + DEVICE_SIM_SPARE_S
    failures: list[str] = []
    measured: dict[str, dict[str, Any]] = {}
    c_binary = build_c_loop(config) if args.engine == "c" else None
    # with --engine c the log thread's run is left out: the Python loop runs beside the C
    # loop, each against a fresh device-sim, one after the other
    arrangements = [
        a
        for a in ARRANGEMENTS
        if (args.log_in_process and c_binary is None) or a != ARRANGEMENTS[0]
    ]
    for arrangement in arrangements:  # the helper thread first, then the split, then alone
        while True:
            # a fresh device-sim each attempt: one paired with a controller that never
            # enabled the drive does not take another
            port = args.port or free_udp_port()
            try:
                with device_sim(port, args.spin, serve_s, realtime=args.realtime) as sim:
                    loads = os.getloadavg()[0]
                    if args.flood and arrangement == "loop alone":
                        with flood(port, args.flood, args.flood_s, 1.0) as flooded:
                            measured[arrangement] = measure_runtime(
                                config, port, args.duration, args.realtime, arrangement
                            )
                    else:
                        with StealSampler() as steal:
                            measured[arrangement] = measure_runtime(
                                config, port, args.duration, args.realtime, arrangement
                            )
                        measured[arrangement]["steal_ms"] = {
                            "total": steal.total_ms,
                            "largest_gap": steal.max_gap_ms,
                        }
                    measured[arrangement]["load_1min"] = [loads, os.getloadavg()[0]]
                    measured[arrangement]["device_sim"] = device_summary(sim["events"])
                break
            except DeviceError as exc:
                failures.append(f"{arrangement}: {exc}")
                if len(failures) >= args.attempts:
                    raise BenchmarkError(
                        f"the runtime did not start against device-sim in {len(failures)} "
                        f"attempt{'s' if len(failures) > 1 else ''}: " + "; ".join(failures)
                    ) from None
    runtime = measured["loop alone"]
    checked = targets(measured["log process"])
    summary = device_summary(sim["events"])
    c_runtime = None
    if c_binary is not None:
        c_failures = 0
        while True:
            port = free_udp_port()
            try:
                with device_sim(port, args.spin, serve_s, realtime=args.realtime) as c_sim:
                    c_runtime = measure_c_runtime(c_binary, port, args.duration, args.realtime)
                break
            except DeviceError as exc:
                failures.append(f"hm_rt: {exc}")
                c_failures += 1
                if c_failures >= args.attempts:
                    raise BenchmarkError("hm_rt did not start: " + "; ".join(failures)) from None
        c_runtime["device_sim_summary"] = device_summary(c_sim["events"])
        c_runtime["targets"] = c_targets(c_runtime)
    flood_report = None
    if args.flood:
        # the watchdog trips once the runtime stops commanding at the end of every run; when
        # (device-sim's clock, from the pairing) and how long after the last command says
        # whether it tripped in the run: the flood is over 1 + flood_s s in
        trips = [
            {"t_s": event["t_s"], "since_command_ms": event["since_command_ms"]}
            for event in sim["events"]
            if event.get("event") == "watchdog"
        ]
        on_time = runtime["samples"] - runtime["packets"]["late"]
        flood_report = {
            "rate": args.flood,
            "seconds": args.flood_s,
            "sent": flooded["sent"],
            "device_unknown_peer": (summary or {}).get("packets", {}).get("unknown_peer"),
            "on_time_percent": 100.0 * on_time / runtime["periods"] if runtime["periods"] else None,
            "watchdog_tripped": (summary or {}).get("watchdog_tripped"),
            "watchdog_trips": trips,
            "watchdog_tripped_before_the_end": any(
                trip["t_s"] < args.duration - 1.0 for trip in trips
            ),
        }
    return {
        "duration_s": args.duration,
        "sleep_duration_s": args.sleep_duration,
        "control_period_s": config.simulation.control_period_s,
        "mode": MODE_LABELS[MODE],
        "cpus": os.cpu_count(),
        "load_average_1min": [load_before[0], os.getloadavg()[0]],
        "device_sim": {
            "port": port,
            "spin": args.spin,
            "summary": device_summary(sim["events"]),
            "failed_starts": failures,
        },
        "runtime": runtime,
        "runtime_log_process": measured["log process"],
        "runtime_log_thread_in_process": measured.get(ARRANGEMENTS[0]),
        "c_runtime": c_runtime,
        "flood": flood_report,
        "plain_sleep": plain,
        "jitter_ratio_p50": ratio(runtime["jitter_us"]["p50"], plain["jitter_us"]["p50"]),
        "jitter_ratio_p99": ratio(runtime["jitter_us"]["p99"], plain["jitter_us"]["p99"]),
        "split_over_thread_p99": ratio(
            measured["log process"]["jitter_us"]["p99"],
            (measured.get(ARRANGEMENTS[0]) or {}).get("jitter_us", {}).get("p99", math.nan),
        ),
        "targets": checked,
        "targets_passed": all(target["passed"] for target in checked.values()),
        "seconds": time.monotonic() - began,
    }


def print_report(results: dict[str, Any]) -> None:
    """The human-readable report."""
    runtime, plain = results["runtime"], results["plain_sleep"]
    sim = results["device_sim"]
    rate_hz = 1.0 / results["control_period_s"]
    print(
        f"headmotion runtime benchmark: run_loop --hold-force, mode {results['mode']}, default "
        f"config, {rate_hz:g} Hz, against device-sim on {HOST}:{sim['port']}"
        + (" (--spin)" if sim["spin"] else "")
    )
    print(
        f"  {results['cpus']} CPUs, 1-min load average {results['load_average_1min'][0]:.2f} "
        f"before, {results['load_average_1min'][1]:.2f} after"
    )
    print(f"  realtime: {runtime['realtime']['scheduler']}; {runtime['realtime']['memory_lock']}")
    print()

    def jitter_row(label: str, jitter: dict[str, float], note: str) -> None:
        print(
            f"  {label:<30} {jitter['p50']:9.1f} {jitter['p99']:9.1f} {jitter['max']:10.1f}   "
            f"{note}"
        )

    print("Period jitter: how late the loop woke for its deadline, |wake - deadline| (µs)")
    print(f"  {'':<30} {'p50':>9} {'p99':>9} {'max':>10}")
    rows = [
        ("runtime + log thread in process", results["runtime_log_thread_in_process"]),
        ("runtime + log process (ships)", results["runtime_log_process"]),
        (f"runtime alone, {results['duration_s']:g} s", runtime),
    ]
    for label, measured in rows:
        if measured is None:
            continue
        jitter_row(
            label,
            measured["jitter_us"],
            f"overruns {measured['overruns']} of {measured['periods']} periods "
            f"({measured['overrun_percent']:.3f} %), missed {measured['missed']}, "
            f"lost {measured['packets']['lost']}, load {measured['load_1min'][0]:.1f}, "
            f"{measured['final_state']}",
        )
    c = results.get("c_runtime")
    if c is not None:
        jitter_row(
            f"C loop hm_rt, {results['duration_s']:g} s",
            c["jitter_us"],
            f"overruns {c['overruns']} of {c['periods']} periods "
            f"({c['overrun_percent']:.3f} %), missed {c['missed']}, lost {c['packets']['lost']}",
        )
    jitter_row(
        f"plain time.sleep, {results['sleep_duration_s']:g} s",
        plain["jitter_us"],
        f"overruns {plain['overruns']} of {plain['periods']} periods "
        f"({plain['overrun_percent']:.3f} %)",
    )

    def times(value: float | None) -> str:
        return "null" if value is None else f"{value:.2f}x"

    print(
        f"  {'ratio runtime / plain sleep':<30} {times(results['jitter_ratio_p50']):>9} "
        f"{times(results['jitter_ratio_p99']):>9}"
    )
    split = results.get("split_over_thread_p99")
    print(
        "  (log thread in process: the arrangement before issue 18; log process: as headmotion "
        "run ships; alone: no log, no telemetry)"
        + (f"; p99 log process / log thread {split:.2f}" if split is not None else "")
    )
    print()
    packets = runtime["packets"]
    print(
        "Packets: "
        + ", ".join(f"{name} {value}" for name, value in packets.items())
        + f"; samples {runtime['samples']}, missed {runtime['missed']}"
    )
    summary = sim["summary"]
    if summary is not None:
        print(
            f"  device-sim: {summary['periods']} periods, {summary['command_misses']} commands "
            f"a whole period late, {summary['packets']['received']} packets received"
        )
    compute = runtime["compute_us"]
    print(
        f"Controller CPU time per sample (thread time): p50 {compute['p50']:.1f} µs, "
        f"p99 {compute['p99']:.1f} µs, max {compute['max']:.1f} µs"
    )
    verdict = "held the force" if runtime["success"] else "did not hold the force"
    print(f"Procedure: {verdict}; final state {runtime['final_state']} ({runtime['reason']})")
    print()
    print("Targets (issue: this machine; the loop with its log process, as it ships)")
    labels = {
        "lost_packets": ("lost packets", "{:d}", "= {:d}"),
        "jitter_p99_us": ("p99 period jitter (µs)", "{:.1f}", "≤ {:g}"),
        "overrun_percent": ("overruns (% of periods)", "{:.3f}", "≤ {:g}"),
    }
    for key, target in results["targets"].items():
        label, value, limit = labels[key]
        print(
            f"  {label:<30} {value.format(target['measured']):>9}   "
            f"{limit.format(target['limit']):<8} {'PASS' if target['passed'] else 'FAIL'}"
        )
    if results.get("flood"):
        f = results["flood"]
        trips = ", ".join(f"{trip['t_s']:.2f} s" for trip in f["watchdog_trips"])
        print(
            f"Flood: {f['sent']} stranger datagrams in {f['seconds']:g} s at {f['rate']:g}/s to "
            f"device-sim's port; device-sim counted {f['device_unknown_peer']} unknown_peer; "
            f"on-time answers {f['on_time_percent']:.2f} % of the periods (target ≥ 99 %); "
            f"watchdog tripped before the run's end: {f['watchdog_tripped_before_the_end']} "
            f"(trips at {trips or 'none'})"
        )
    if c is not None:
        print()
        print(
            f"C loop (hm_rt): {c['realtime']['scheduler']}; {c['realtime']['memory_lock']}; "
            f"packets "
            + ", ".join(f"{k} {v}" for k, v in c["packets"].items())
            + f"; timing-lost {c['timing_lost']}; final state {c['final_state']} ({c['reason']})"
        )
        print(
            f"  compute p50 {c['compute_us']['p50']:.2f} µs, p99 {c['compute_us']['p99']:.2f} µs; "
            f"steal during the run: {c['steal_ms']['total']:.0f} ms in all, largest gap of one "
            f"CPU {c['steal_ms']['largest_gap']:.0f} ms"
        )
        py_steal = runtime.get("steal_ms")
        if py_steal is not None:
            print(
                f"  the Python loop's run: steal {py_steal['total']:.0f} ms in all, largest gap "
                f"{py_steal['largest_gap']:.0f} ms; timing-lost {runtime['timing_lost']}; "
                f"final state {runtime['final_state']} ({runtime['reason']})"
            )
        trips = c["timing_lost_events"]
        if trips:
            explained = sum(1 for trip in trips if trip["steal_gaps_ms_within_100ms"])
            print(
                f"  timing-lost trips: {len(trips)}, the first at {trips[0]['t_s']:.3f} s; "
                f"{explained} of them within 100 ms of a steal gap >= 10 ms "
                f"({c['steal_gaps']} such gaps in the run)"
            )
        c_sim = c.get("device_sim_summary") or {}
        print(
            f"  device-sim (C run): {c_sim.get('periods')} periods, {c_sim.get('command_misses')} "
            "commands a whole period late"
        )
        print("Targets (issue 19, C loop, --realtime)")
        for key, target in c["targets"].items():
            print(
                f"  {key:<30} {target['measured']!s:>9}   limit {target['limit']!s:<8} "
                f"{'PASS' if target['passed'] else 'FAIL'}"
            )
    print(f"\nThis run took {results['seconds']:.0f} s.")


FLOODER = """
import socket, struct, sys, time, zlib
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
body = struct.pack("<2sBBIQQddII", b"HM", 2, 3, 1, 0, 0x1234567, 5.0, 0.0, 1, 0)
packet = body + struct.pack("<I", zlib.crc32(body))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
start = time.monotonic()
sent = 0
while True:
    now = time.monotonic() - start
    if now >= seconds:
        break
    due = int(now * rate)
    while sent < due:
        s.sendto(packet, ("127.0.0.1", port))
        sent += 1
    time.sleep(0.0005)
print(sent)
"""


@contextlib.contextmanager
def flood(port: int, rate: float, seconds: float, delay_s: float) -> Iterator[dict[str, Any]]:
    """A stranger flooding ``port`` at ``rate`` datagrams a second, in its own process, from
    ``delay_s`` on for ``seconds``; yields a dict that gets ``sent``."""
    info: dict[str, Any] = {"sent": 0, "rate": rate, "seconds": seconds}
    process = subprocess.Popen(
        [
            "sh",
            "-c",
            f'sleep {delay_s:g}; exec "$0" -c "$1" {port} {rate:g} {seconds:g}',
            sys.executable,
            FLOODER,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield info
    finally:
        out, _ = process.communicate(timeout=seconds + delay_s + STOP_TIMEOUT_S * 6)
        with contextlib.suppress(ValueError):
            info["sent"] = int(out.strip() or 0)


class StealSampler:
    """Samples every CPU's steal time from ``/proc/stat`` every ``interval_s`` in a thread of
    the benchmark's process (never the runtime's), and keeps the largest growth of one CPU's
    steal within one interval: the longest the VM's host took that CPU away."""

    def __init__(self, interval_s: float = 0.01) -> None:
        import threading

        self.interval_s = interval_s
        self.tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
        self.max_gap_ms = 0.0
        self.total_ms = 0.0
        self.gaps: list[tuple[float, float]] = []  # (time.monotonic(), ms) of gaps >= 10 ms
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def _steal() -> list[int]:
        with open("/proc/stat") as handle:
            lines = [line.split() for line in handle if line.startswith("cpu")]
        return [int(fields[8]) for fields in lines if fields[0] != "cpu"]

    def _run(self) -> None:
        previous = self._steal()
        first = previous
        while not self._stop.wait(self.interval_s):
            now = self._steal()
            gaps = [(b - a) * self.tick_s * 1e3 for a, b in zip(previous, now, strict=False)]
            self.max_gap_ms = max([self.max_gap_ms, *gaps])
            if max(gaps, default=0.0) >= 10.0 and len(self.gaps) < 100_000:
                self.gaps.append((time.monotonic(), max(gaps)))
            previous = now
        self.total_ms = (
            sum((b - a) for a, b in zip(first, previous, strict=False)) * self.tick_s * 1e3
        )

    def __enter__(self) -> StealSampler:
        self._thread.start()
        return self

    def __exit__(self, *_: Any) -> None:
        self._stop.set()
        self._thread.join()


def cli_run(port: int, kind: str, duration_s: float, realtime: bool) -> dict[str, Any]:
    """One ``headmotion run`` against device-sim on ``port``, in its own process: its JSON."""
    command = [sys.executable, "-m", "headmotion", "run", "--device", f"udp://{HOST}:{port}"]
    command += ["--json", "--no-telemetry", "--no-commands"]
    if kind == "hold-force":
        command += ["--hold-force", "--duration", f"{duration_s:g}"]
    else:
        command += ["--procedure"]
    if kind == "lockstep":
        command += ["--lockstep"]
    if realtime:
        command += ["--realtime"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=STARTUP_TIMEOUT_S * 4)
    if done.returncode not in (0, 1) or not done.stdout.strip().startswith("{"):
        return {"success": False, "reason": done.stderr.strip().splitlines()[-1:] or ["?"]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def trials(args: argparse.Namespace) -> dict[str, Any]:
    """The acceptance loop: ``args.trials`` runs, steal recorded, excused failures repeated."""
    config = load_config()
    rows: list[dict[str, Any]] = []
    counted = 0
    began = time.monotonic()
    expected_commands = None
    if args.kind == "lockstep":
        from headmotion.plant.head import parse_head_motion
        from headmotion.sim.procedure import simulate_procedure

        motion = parse_head_motion(config.procedure.head_motion)
        batch = simulate_procedure(config, MODE, motion, [], record=True)
        expected_commands = (batch.success, batch.final_state)
    repeats = 0
    while counted < args.trials and repeats <= args.trials:
        port = free_udp_port()
        load = os.getloadavg()[0]
        serve_s = args.duration if args.kind == "hold-force" else config.procedure.timeout_s
        with StealSampler() as steal:
            try:
                with device_sim(
                    port,
                    args.spin,
                    serve_s + DEVICE_SIM_SPARE_S,
                    lockstep=args.kind == "lockstep",
                    realtime=args.realtime,
                ):
                    result = cli_run(port, args.kind, args.duration, args.realtime)
            except BenchmarkError as exc:
                result = {"success": False, "reason": str(exc)}
        ok = bool(result.get("success"))  # hold-force: held to the end, as requested
        if expected_commands is not None:
            ok = ok and (result.get("success"), result.get("final_state")) == expected_commands
        excused = not ok and steal.max_gap_ms > 20.0
        row = {
            "run": len(rows) + 1,
            "ok": ok,
            "excused_by_steal": excused,
            "final_state": result.get("final_state"),
            "reason": result.get("reason"),
            "missed": result.get("missed"),
            "overruns": result.get("overruns"),
            "jitter_us": result.get("jitter_us"),
            "packets": result.get("packets"),
            "max_steal_gap_ms": steal.max_gap_ms,
            "steal_ms": steal.total_ms,
            "load_1min": load,
        }
        rows.append(row)
        if excused:
            repeats += 1  # reported with its gap, and run again
        else:
            counted += 1
    passed = sum(1 for row in rows if row["ok"])
    return {
        "kind": args.kind,
        "trials": args.trials,
        "runs": rows,
        "passed": passed,
        "counted": counted,
        "excused": sum(1 for row in rows if row["excused_by_steal"]),
        "realtime": args.realtime,
        "seconds": time.monotonic() - began,
    }


def print_trials(results: dict[str, Any]) -> None:
    """The trial table."""
    print(
        f"headmotion run, {results['kind']}, {results['trials']} runs"
        + (" with --realtime" if results["realtime"] else "")
    )
    print(
        f"  {'run':>3} {'ok':>3} {'final':<10} {'missed':>6} {'overruns':>8} {'p99 µs':>8} "
        f"{'lost':>5} {'steal gap ms':>12} {'load':>5}  reason"
    )
    for row in results["runs"]:
        jitter = row["jitter_us"] or {}
        p99 = jitter.get("p99")
        packets = row["packets"] or {}
        print(
            f"  {row['run']:>3} {'yes' if row['ok'] else 'NO':>3} {row['final_state']!s:<10} "
            f"{row['missed']!s:>6} {row['overruns']!s:>8} "
            f"{(f'{p99:.0f}' if isinstance(p99, float) else '-'):>8} "
            f"{packets.get('lost', '-')!s:>5} {row['max_steal_gap_ms']:12.1f} "
            f"{row['load_1min']:5.2f}  {row['reason']}"
            + ("  (excused: steal gap > 20 ms; repeated)" if row["excused_by_steal"] else "")
        )
    print(
        f"  passed {results['passed']} of {results['counted']} counted runs "
        f"({results['excused']} excused and repeated); {results['seconds']:.0f} s"
    )


class ForwardingProxy:
    """runtime <-> device-sim on loopback, in a thread; records every COMMAND it forwards."""

    def __init__(self, device_port: int, realtime: bool = False) -> None:
        self.runtime_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.runtime_side.bind((HOST, 0))
        self.device_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.device_side.bind((HOST, 0))
        self.device_side.connect((HOST, device_port))
        self.port = int(self.runtime_side.getsockname()[1])
        self.realtime = realtime  # the forwarding thread asks for SCHED_FIFO, as both ends do
        self.runtime: tuple[str, int] | None = None
        self.commands: list[bytes] = []
        self.enabled = 0  # commands with the drive enabled
        self.forwarding = True
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from headmotion.runtime import protocol as wire

        if self.realtime:
            request_realtime()  # this thread's own scheduling: it is on the link's path
        flags_at = wire.HEADER_SIZE + wire.COMMAND_AT.flags
        sockets = [self.runtime_side, self.device_side]
        while not self._stop:
            ready, _, _ = select.select(sockets, [], [], 0.05)
            for sock in ready:
                try:
                    data, sender = sock.recvfrom(256)
                except OSError:
                    continue
                if not self.forwarding:
                    continue
                if sock is self.runtime_side:
                    self.runtime = sender
                    if data[3] == wire.COMMAND:
                        self.commands.append(data)
                        self.enabled += data[flags_at] & wire.ENABLE != 0
                    with contextlib.suppress(OSError):
                        self.device_side.send(data)
                elif self.runtime is not None:
                    with contextlib.suppress(OSError):
                        self.runtime_side.sendto(data, self.runtime)

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        self.runtime_side.close()
        self.device_side.close()


def kill_and_replay(args: argparse.Namespace) -> dict[str, Any]:
    """``args.kill_replay`` trials of issue 18's acceptance: ``headmotion run --hold-force`` in
    real time against device-sim through a recording proxy; once 500 commands have enabled
    the drive, ``kill -9`` of the run, and at once the last 400 captured commands are sent
    again from the run's address, one a millisecond. device-sim's own watchdog event says how
    long after the last genuine command it tripped (the retract starts at the trip): the
    target is ``runtime.watchdog_ms`` + 10 ms."""
    config = load_config()
    limit_ms = config.runtime.watchdog_ms + 10.0
    rows: list[dict[str, Any]] = []
    failed: list[str] = []
    began = time.monotonic()
    attempts = 0
    while len(rows) < args.kill_replay and attempts < 3 * args.kill_replay:
        attempts += 1
        port = free_udp_port()
        load = os.getloadavg()[0]
        replayed_sent = 0
        with device_sim(port, args.spin, 600.0, realtime=args.realtime) as sim:
            proxy = ForwardingProxy(port, args.realtime)
            command = [sys.executable, "-m", "headmotion", "run", "--device"]
            command += [f"udp://{HOST}:{proxy.port}", "--hold-force", "--duration", "60"]
            command += ["--json", "--no-telemetry", "--no-commands"]
            command += ["--realtime"] if args.realtime else ["--no-realtime"]
            run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            try:
                give_up = time.monotonic() + STARTUP_TIMEOUT_S
                while proxy.enabled < 500 and run.poll() is None and time.monotonic() < give_up:
                    time.sleep(0.005)
                if run.poll() is not None or proxy.enabled < 500:
                    # it did not get to drive the stage (a warm-up refused, a trip): again
                    run.kill()
                    _, err = run.communicate()
                    failed.append(
                        f"{proxy.enabled} commands enabled the drive; "
                        + (err.decode(errors="replace").strip().splitlines() or ["?"])[-1]
                    )
                    continue
                os.kill(run.pid, signal.SIGKILL)
                proxy.forwarding = False  # what the dead run's socket would get is nothing
                capture = proxy.commands[-400:]
                start = time.monotonic_ns()
                for k, packet in enumerate(capture):
                    delay = start + k * 1_000_000 - time.monotonic_ns()
                    if delay > 0:
                        time.sleep(delay * 1e-9)
                    proxy.device_side.send(packet)
                    replayed_sent += 1
                run.wait(timeout=STOP_TIMEOUT_S)
                time.sleep(1.0)  # the retract runs on the rig's clock meanwhile
            finally:
                if run.poll() is None:
                    run.kill()
                    run.wait()
                proxy.close()
        events = sim["events"]
        trips = [e for e in events if e.get("event") == "watchdog"]
        ends = [e for e in events if e.get("event") == "retracted"]
        summary = device_summary(events) or {}
        if not trips:
            continue
        trip = trips[0]
        rows.append(
            {
                "trial": len(rows) + 1,
                "since_command_ms": trip["since_command_ms"],
                "limit_ms": limit_ms,
                "passed": trip["since_command_ms"] <= limit_ms,
                "replayed_sent": replayed_sent,
                "device_replayed": summary.get("packets", {}).get("replayed"),
                "retract": ends[0]["reason"] if ends else None,
                "load_1min": load,
            }
        )
    return {
        "trials": rows,
        "attempts": attempts,
        "failed_attempts": failed,
        "limit_ms": limit_ms,
        "passed": sum(1 for row in rows if row["passed"]),
        "realtime": args.realtime,
        "seconds": time.monotonic() - began,
    }


def print_kill_replay(results: dict[str, Any]) -> None:
    """The kill-and-replay table."""
    print(
        f"kill -9 of run --hold-force, then 400 captured commands replayed at 1 kHz "
        f"(target: trip within {results['limit_ms']:g} ms of the last genuine command)"
    )
    print(f"  {'trial':>5} {'trip ms':>8} {'sent':>5} {'replayed':>8} {'retract':>9} {'load':>5}")
    for row in results["trials"]:
        print(
            f"  {row['trial']:>5} {row['since_command_ms']:8.2f} {row['replayed_sent']:>5} "
            f"{row['device_replayed']!s:>8} {row['retract']!s:>9} {row['load_1min']:5.2f}"
            + ("" if row["passed"] else "  FAIL")
        )
    for reason in results["failed_attempts"]:
        print(f"  an attempt that did not get to drive the stage: {reason}")
    print(
        f"  passed {results['passed']} of {len(results['trials'])} "
        f"({results['attempts']} attempts); {results['seconds']:.0f} s"
    )


def positive(text: str) -> float:
    """A positive finite number of seconds."""
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive number of seconds")
    return value


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; exit status 1 when it could not be measured."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--duration", type=positive, default=60.0, help="runtime run, s (default 60)"
    )
    parser.add_argument(
        "--sleep-duration",
        type=positive,
        default=10.0,
        help="plain time.sleep loop, s (default 10)",
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="ask for SCHED_FIFO and mlockall (default: normal scheduling)",
    )
    parser.add_argument(
        "--spin", action="store_true", help="device-sim polls its socket (one busy core)"
    )
    parser.add_argument(
        "--port", type=int, default=0, help="device-sim's UDP port (default: a free one)"
    )
    parser.add_argument(
        "--attempts",
        type=int,
        default=5,
        help="start the run against a fresh device-sim up to this many times when the device "
        "does not answer the first commands (default 5; failed starts are reported)",
    )
    parser.add_argument(
        "--log-in-process",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also measure the arrangement before issue 18, the log's writer thread and the "
        "telemetry threads in the loop's process (default on)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    parser.add_argument(
        "--engine",
        choices=("python", "c"),
        default="python",
        help="c: also run the exported C loop (hm_rt) in the same run, after the Python loop "
        "alone (the log thread's run is then left out)",
    )
    parser.add_argument(
        "--flood", type=float, default=0.0, help="stranger datagrams a second during the run"
    )
    parser.add_argument("--flood-s", type=positive, default=5.0, help="how long the flood lasts")
    parser.add_argument(
        "--trials", type=int, default=0, help="run the acceptance loop of this many runs instead"
    )
    parser.add_argument(
        "--kill-replay",
        type=int,
        default=0,
        help="run this many kill -9 + replay trials instead (the watchdog's trip time)",
    )
    parser.add_argument(
        "--kind",
        choices=("hold-force", "procedure", "lockstep"),
        default="hold-force",
        help="what each trial runs (default hold-force)",
    )
    args = parser.parse_args(argv)
    if args.attempts < 1:
        parser.error("--attempts: at least 1")
    # a SIGTERM unwinds like Ctrl-C, so device-sim is stopped on the way out
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    if args.kill_replay > 0:
        run, report = kill_and_replay, print_kill_replay
    elif args.trials > 0:
        run, report = trials, print_trials
    else:
        run, report = measure, print_report
    try:
        if args.json:
            # keep stdout for the JSON object alone, whatever the libraries print
            with contextlib.redirect_stdout(sys.stderr):
                results = run(args)
            print(json.dumps(results))
        else:
            results = run(args)
            report(results)
    except BenchmarkError as exc:
        print(f"runtime benchmark: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("runtime benchmark: interrupted (device-sim stopped)", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
