"""The real-time loop: the device controller against a device, sample by sample.

The loop keeps the clock. Each period it sleeps to its absolute deadline (``t0 + k Ts``),
sends the command computed from the last sample (which also asks the device for the next
one), waits for that sample until just before the next deadline, and runs the one compiled
device controller on it
(:meth:`~headmotion.procedure.controller.ControllerArrays.sample`: supervisor, procedure and
cascade, the same function the simulator runs). A sample that does not come in time is handed
to the controller as missing, so the supervisor's dropout and timing checks see it; the
device's own watchdog covers a controller that stops. The period jitter is how late the loop
woke for its deadlines.

On the data path the buffers are preallocated, the controller and the wire codec are compiled,
and the log is a copy into a ring; the garbage collector is frozen and disabled for the run,
so the few short-lived objects CPython still makes per packet can never start a collection.
The loop asks for SCHED_FIFO and mlockall, and reports what it got.

**Lock-step** (``lockstep``): for development and for tests of the loop's logic on a machine
that cannot keep 1 ms deadlines. The loop keeps no wall clock: it sends each command as soon as
the controller has computed it, waits for its sample as long as ``runtime.answer_timeout_s``
(a device that does not answer by then has gone), and counts time by the device's clock (its
samples' times), so the duration, the 0.5 s after the procedure's end and the events' times are
the device's. There is no synchronisation, no jitter, no overrun and no real-time request.
Against ``headmotion device-sim --lockstep`` (or :class:`SimDevice`) the controller sees the
batch simulator's samples from the first, and sends its commands bit for bit.
"""

from __future__ import annotations

import ctypes
import gc
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.control import cascade
from headmotion.control.cascade import Mode
from headmotion.procedure import outcome, steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import STATE as CONTROLLER
from headmotion.procedure.controller import ControllerArrays
from headmotion.runtime import protocol as wire
from headmotion.runtime.device import Device, DeviceError
from headmotion.runtime.logs import N_ROW, ROW, RunLog
from headmotion.runtime.ring import LoopRequests, SharedRing

FIELD = wire.FIELD
MCL_CURRENT = 1
MCL_FUTURE = 2
SYNC_SAMPLES = 50
"""The warm-up of the runtime before issue 18 (50 exchanges): kept for
``benchmarks/fingerprints.py``, whose recorded prefix was cut by it. The warm-up now is
:class:`WarmUpRule`'s."""


@dataclass
class WarmUpRule:
    """When the supervisor's timing checks may be armed: after a warm-up the supervisor itself
    would have passed.

    The warm-up exchanges samples on the schedule with the drive off, each run through a
    scratch copy of the controller. The supervisor trips ``timing-lost`` on
    ``supervisor.max_overruns`` overruns within ``supervisor.overrun_window_s`` (an answer that
    misses its period is one: the next sample comes two periods after the last), and makes the
    readings unknown after ``supervisor.max_missing_samples`` missing in a row. So the
    controller starts once the last ``window`` exchanges (the supervisor's window, in periods)
    hold fewer than ``max_overruns`` unanswered ones, and the last ``in_a_row`` (one more than
    the missing samples allowed) were all answered: the supervisor's own checks, applied to the
    warm-up, would not have tripped, and the controller's first sample follows on-time ones.
    A host that cannot do so within ``limit`` exchanges (the window and then
    ``runtime.answer_timeout_s`` more) is reported as not keeping time, with its best window.
    """

    window: int
    max_unanswered: int
    in_a_row: int
    limit: int

    @classmethod
    def from_config(cls, config: Config) -> WarmUpRule:
        """The rule for ``config``'s supervisor and control period.

        Parameters
        ----------
        config
            The configuration.

        Returns
        -------
        WarmUpRule
            The window, the unanswered exchanges it may hold, the on-time run, the limit.
        """
        ts = config.simulation.control_period_s
        supervisor = config.supervisor
        window = max(1, round(supervisor.overrun_window_s / ts))
        return cls(
            window=window,
            max_unanswered=supervisor.max_overruns - 1,
            in_a_row=supervisor.max_missing_samples + 1,
            limit=window + round(config.runtime.answer_timeout_s / ts),
        )


class WarmUp:
    """The state of one warm-up under a :class:`WarmUpRule` (no clock: one call per exchange).

    Parameters
    ----------
    rule
        The rule.
    """

    def __init__(self, rule: WarmUpRule) -> None:
        self.rule = rule
        self.answered = np.zeros(rule.window, dtype=np.bool_)
        self.exchanges = 0
        self.unanswered = 0  # in the last window
        self.run = 0  # answered in a row, last
        self.best = rule.window  # fewest unanswered in a whole window so far

    def observe(self, answered: bool) -> bool:
        """Count one exchange; returns whether the timing checks may now be armed.

        Parameters
        ----------
        answered
            Whether its sample came in time.

        Returns
        -------
        bool
            True once the rule holds.
        """
        rule = self.rule
        slot = self.exchanges % rule.window
        if self.exchanges >= rule.window:
            self.unanswered -= int(not self.answered[slot])
        self.answered[slot] = answered
        self.unanswered += int(not answered)
        self.exchanges += 1
        self.run = self.run + 1 if answered else 0
        if self.exchanges >= rule.window:
            self.best = min(self.best, self.unanswered)
            return self.unanswered <= rule.max_unanswered and self.run >= rule.in_a_row
        return False

    @property
    def exhausted(self) -> bool:
        """Whether the warm-up has used all the exchanges it may."""
        return self.exchanges >= self.rule.limit

    def failure(self) -> str:
        """Why the warm-up gave up, in one line.

        Returns
        -------
        str
            The best window seen and what the supervisor allows.
        """
        rule = self.rule
        if self.exchanges < rule.window:
            return (
                f"the host did not keep time: {self.exchanges} exchanges made, fewer than the "
                f"{rule.window} of the supervisor's overrun window"
            )
        return (
            f"the host did not keep time: in the best window of {rule.window} exchanges, "
            f"{self.best} were not answered in their period (the supervisor trips on "
            f"{rule.max_unanswered + 1} in its window)"
        )


@dataclass
class Realtime:
    """What the loop was granted: each entry says how it went."""

    scheduler: str
    memory_lock: str


def request_realtime(priority: int = 50) -> Realtime:
    """Ask for SCHED_FIFO at ``priority`` and for all memory locked; never fails.

    Parameters
    ----------
    priority
        The SCHED_FIFO priority.

    Returns
    -------
    Realtime
        What was granted.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        scheduler = f"SCHED_FIFO priority {priority}"
    except (PermissionError, OSError, AttributeError) as exc:
        scheduler = f"not granted ({getattr(exc, 'strerror', None) or exc}): normal scheduling"
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            memory_lock = "all memory locked (mlockall)"
        else:
            memory_lock = f"not granted ({os.strerror(ctypes.get_errno())}): memory may page"
    except OSError as exc:
        memory_lock = f"not available ({exc})"
    return Realtime(scheduler, memory_lock)


def release_realtime() -> None:
    """Back to normal scheduling and unlocked memory."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass
    try:
        ctypes.CDLL("libc.so.6").munlockall()
    except OSError:
        pass


def percentiles_us(values_ns: NDArray[np.float64]) -> dict[str, float]:
    """p50, p99 and max of ``values_ns``, in µs (NaN when empty: nothing was timed).

    Parameters
    ----------
    values_ns
        Durations, ns.

    Returns
    -------
    dict
        ``p50``, ``p99`` and ``max``, µs.
    """
    if values_ns.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    p50, p99 = np.percentile(values_ns, [50.0, 99.0])
    return {"p50": float(p50) / 1e3, "p99": float(p99) / 1e3, "max": float(values_ns.max()) / 1e3}


@dataclass
class RunResult:
    """What a run did."""

    samples: int
    missed: int
    overruns: int
    jitter_us: dict[str, float]
    compute_us: dict[str, float]
    packets: dict[str, int]
    final_state: str
    success: bool
    reason: str
    events: list[dict[str, Any]]
    realtime: Realtime
    log_overflow: int = 0
    log_disk_full: bool = False
    commands: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    end_t_s: float = 0.0  # the last sample's time on the device's clock

    def summary(self) -> dict[str, Any]:
        """The object ``headmotion run --json`` prints (``null`` for what was not timed).

        Returns
        -------
        dict
            Samples, timing, packets, the outcome and the events.
        """

        def timed(values: dict[str, float]) -> dict[str, float | None]:
            return {k: (v if math.isfinite(v) else None) for k, v in values.items()}

        return {
            "samples": self.samples,
            "overruns": self.overruns,
            "jitter_us": timed(self.jitter_us),
            "packets": {
                key: self.packets[key]
                for key in (
                    "lost",
                    "late",
                    "duplicate",
                    "bad_checksum",
                    "replayed",
                    "unknown_peer",
                    "rejected",
                )
            },
            "final_state": self.final_state,
            "success": self.success,
            "reason": self.reason,
            "missed": self.missed,
            "compute_us": timed(self.compute_us),
            "events": self.events,
            "realtime": {
                "scheduler": self.realtime.scheduler,
                "memory_lock": self.realtime.memory_lock,
            },
            "log": {"overflow": self.log_overflow, "disk_full": self.log_disk_full},
        }


@dataclass
class Status:
    """The values a status line shows, refreshed by the loop without allocating."""

    values: NDArray[np.float64] = field(default_factory=lambda: np.zeros(7))
    # 0 samples, 1 procedure state, 2 supervisor mode, 3 force (N), 4 worst lateness (µs),
    # 5 lost packets, 6 the last sample's time on the device's clock (s)


class RequestSource:
    """Operator requests for the loop (HOLD, RETRACT, re-arm): one pending request at a time.

    Other threads (the dashboard's command channel) call :meth:`submit`; the loop takes the
    request at its next sample. Setpoints cannot be submitted: only the supervisor's requests.
    """

    ALLOWED = (sup.REQUEST_HOLD, sup.REQUEST_RETRACT, sup.REQUEST_REARM)

    def __init__(self) -> None:
        self.pending = sup.REQUEST_NONE

    def submit(self, request: int) -> bool:
        """Queue ``request`` if it is a safety request; returns whether it was taken.

        Parameters
        ----------
        request
            ``REQUEST_HOLD``, ``REQUEST_RETRACT`` or ``REQUEST_REARM``.

        Returns
        -------
        bool
            Whether it was queued.
        """
        if request not in self.ALLOWED:
            return False
        self.pending = request
        return True

    def take(self) -> int:
        """The pending request, once.

        Returns
        -------
        int
            The request, or ``REQUEST_NONE``.
        """
        request, self.pending = self.pending, sup.REQUEST_NONE
        return request


def warm_up(config: Config, mode: Mode) -> None:
    """Compile (or load) the controller and the wire codec before the device is opened, so
    that the first sample is answered in time.

    Parameters
    ----------
    config
        The configuration.
    mode
        The compensation mode the run will use.
    """
    arrays = ControllerArrays.build(config, mode, 0.0, auto_start=False)
    arrays.sample(0.0, 0.0)
    outcome.finished(arrays.state)
    outcome.event(-1, -1, 0, 0, 0, 0)
    buf, words = wire.packet_buffer()
    fields = np.zeros(wire.N_FIELDS)
    link = wire.Link(None)
    n = wire.encode_hello(buf, 0, 0, 0, 0, link.nonce, 0)
    n = wire.encode_command(buf, words, link.stamp(0), 0.0, 0.0, 0)
    wire.frame(buf, n, False, 1)
    wire.decode(buf, words, n, False, fields)


def held_config(config: Config, duration_s: float | None) -> Config:
    """The configuration of a hold-force run's controller: ``procedure.timeout_s`` covers the
    hold.

    ``procedure.timeout_s`` bounds a whole procedure, start to end. A hold-force run ends when
    its duration is up (and then gets ``runtime.end_timeout_s`` to retract), so its limit is
    that, when longer: a hold of 60 s is not a procedure that failed to finish in 30 s. The
    steps before the hold keep their own limits (touch, settle).

    Parameters
    ----------
    config
        The configuration.
    duration_s
        The hold-force run's duration, s (None: the procedure's own limit).

    Returns
    -------
    Config
        ``config``, with the longer limit.
    """
    if duration_s is None:
        return config
    longest = duration_s + config.runtime.end_timeout_s
    if longest <= config.procedure.timeout_s:
        return config
    procedure = config.procedure.model_copy(update={"timeout_s": longest})
    return config.model_copy(update={"procedure": procedure})


def synchronise(
    device: Device,
    config: Config,
    scratch: ControllerArrays,
    clock: Callable[[], int] = time.monotonic_ns,
    sleep: Callable[[float], None] = time.sleep,
) -> tuple[int, int]:
    """The real-time warm-up: exchanges on the schedule, drive off, until :class:`WarmUpRule`
    holds.

    Parameters
    ----------
    device
        The open device, its first sample read.
    config
        The configuration.
    scratch
        A copy of the controller each answered sample is run through (never the run's).
    clock, sleep
        ``time.monotonic_ns`` and ``time.sleep`` (a test's fake clock).

    Returns
    -------
    start, seq
        The schedule's origin (ns; the deadline of exchange ``seq`` is ``start + seq Ts``) and
        the last exchange's seq.

    Raises
    ------
    DeviceError
        When the rule does not hold within its limit: the host did not keep time.
    """
    ts = config.simulation.control_period_s
    period_ns = round(ts * 1e9)
    sample = device.sample
    warm = WarmUp(WarmUpRule.from_config(config))
    start = clock()
    seq = 0
    while True:
        seq += 1
        deadline = start + seq * period_ns
        remaining = deadline - clock()
        if remaining > 0:
            sleep(remaining * 1e-9)
        elif remaining < -period_ns:  # a whole period lost: the schedule starts again from now
            start -= remaining
            deadline -= remaining
        device.write(seq, 0.0, config.cutter.in_tube_mm, False)
        answered = device.read(deadline + round(0.9 * period_ns))
        if answered:
            scratch.sample(float(sample[FIELD.a]), float(sample[FIELD.b]), True, True, ts)
        if warm.observe(answered):
            return start, seq
        if warm.exhausted:
            raise DeviceError(warm.failure())


def run_loop(
    device: Device,
    config: Config,
    mode: Mode,
    hold_force: bool,
    duration_s: float | None,
    log: RunLog | SharedRing | None = None,
    status: Status | None = None,
    requests: RequestSource | LoopRequests | None = None,
    on_sample: Callable[[NDArray[np.float64]], None] | None = None,
    realtime: bool = True,
    keep_commands: bool = False,
    lockstep: bool = False,
    stop: Callable[[], bool] | None = None,
) -> RunResult:
    """Run the device controller against ``device`` until the procedure has ended, the
    duration has passed, or the device has gone.

    Parameters
    ----------
    device
        An open device.
    config, mode
        The configuration and the compensation mode engaged from the touch on.
    hold_force
        Stop the procedure at SETTLE and hold the contact force until the duration ends.
    duration_s
        Longest run; ``None`` for the procedure's own end (``procedure.timeout_s`` at most).
        When it ends with the tube in contact, a RETRACT is requested and given
        ``runtime.end_timeout_s`` to finish.
    log, status, requests
        Where samples and events go (a :class:`~headmotion.runtime.logs.RunLog` in this
        process, or the ring to the writer process), the status line's values, operator
        requests (:class:`RequestSource`, or the ring's :class:`~headmotion.runtime.ring.
        LoopRequests`).
    on_sample
        Called with each log row (telemetry); must not block.
    realtime
        Ask for SCHED_FIFO and mlockall.
    keep_commands
        Keep every command sent (for checks against the simulator).
    lockstep
        Run in lock-step (see the module notes): no clock, no real-time request.
    stop
        Polled once a sample; when it returns True the run ends as when its duration is up
        (a RETRACT first if the tube is in contact). ``headmotion run`` sets it on SIGINT and
        SIGTERM.

    Returns
    -------
    RunResult
        What the run did; the outcome is :func:`headmotion.procedure.outcome.device_verdict`'s.

    Raises
    ------
    DeviceError
        When the device does not answer the pairing or the synchronising exchanges.
    """
    if lockstep:
        rt = Realtime("not requested (lock-step)", "not requested (lock-step)")
    else:
        rt = request_realtime() if realtime else Realtime("not requested", "not requested")
    realtime = realtime and not lockstep
    ts = config.simulation.control_period_s
    period_ns = round(ts * 1e9)
    margin_ns = round(config.runtime.late_margin * period_ns)
    silence_ns = round(config.runtime.silence_timeout_s * 1e9)
    answer_ns = round(config.runtime.answer_timeout_s * 1e9)
    longest = duration_s if duration_s is not None else config.procedure.timeout_s
    capacity = int(longest / ts) + round(config.runtime.end_timeout_s / ts) + 16
    intervals = np.zeros(capacity)
    computes = np.zeros(capacity)
    commands = np.zeros(capacity if keep_commands else 0)
    row = np.zeros(N_ROW)
    sample = device.sample
    events: list[dict[str, Any]] = []

    switch = sys.getswitchinterval()
    gc.collect()  # tens of ms with the libraries loaded: before the device is first asked
    gc.freeze()
    gc.disable()
    sys.setswitchinterval(1e-4)  # a log or status thread holds the GIL 0.1 ms at most
    # the first exchange: a command with the drive off asks for the first sample
    first_deadline = time.monotonic_ns() + round(config.runtime.answer_timeout_s * 1e9)
    device.write(0, 0.0, config.cutter.in_tube_mm, False)
    if not device.read(first_deadline):
        sys.setswitchinterval(switch)
        gc.enable()
        gc.unfreeze()
        raise DeviceError(f"no sample within {config.runtime.answer_timeout_s:g} s of pairing")
    # a hold lasts the operator's duration: the procedure's whole-run limit is that, not the
    # procedure's own (its steps up to the hold keep their own time limits)
    controller_config = held_config(config, duration_s) if hold_force else config
    arrays = ControllerArrays.build(
        controller_config, mode, float(sample[FIELD.a]), hold_force=hold_force
    )
    ss, ps, cs = arrays.supervisor_s, arrays.procedure_s, arrays.state

    def note(t_s: float, kind: str, state: str, alarm: str = "") -> None:
        events.append({"t_s": t_s, "kind": kind, "state": state, "alarm": alarm})
        if log is not None:
            log.event(t_s, kind, state, alarm)

    # warm up before the supervisor's timing checks are armed (WarmUpRule): exchanges on the
    # schedule with the drive off, each sample run through a scratch copy of the controller
    # (its code and data paged in and in the caches), so that the first sample the controller
    # sees comes from a device in step, on a host that has just kept time as the supervisor
    # will ask it to. (In lock-step the first sample is the controller's: there is no schedule
    # to be in step with.)
    scratch = ControllerArrays.build(
        controller_config, mode, float(sample[FIELD.a]), hold_force=hold_force
    )
    start, seq = time.monotonic_ns(), 0
    if not lockstep:
        try:
            start, seq = synchronise(device, config, scratch)
        except DeviceError:
            sys.setswitchinterval(switch)
            gc.enable()
            gc.unfreeze()
            raise
    # the counts start with the controller; the strangers are counted over the whole session
    strangers = device.counts.unknown_peer
    device.counts = type(device.counts)()
    device.counts.unknown_peer = strangers
    first_ns = int(sample[FIELD.time_ns])
    previous = (-1, -1)
    previous_alarms = 0
    disk_alarm = False
    last_time_ns = float(sample[FIELD.time_ns]) - period_ns
    last_fresh = start + seq * period_ns
    fresh_seq = seq
    samples = missed = overruns = n = 0
    end_ns: int | None = None
    stop_at = start + round(longest * 1e9)
    ending = False
    fresh = True
    wake = last_fresh
    command = 0.0
    try:
        while True:
            request = requests.take() if requests is not None else sup.REQUEST_NONE
            start_cpu = time.thread_time_ns()
            if fresh:
                device_ns = float(sample[FIELD.time_ns])
                flags = int(sample[FIELD.flags])
                period = (device_ns - last_time_ns) * 1e-9
                command = arrays.sample(
                    float(sample[FIELD.a]),
                    float(sample[FIELD.b]),
                    bool(flags & wire.POSITION_VALID),
                    bool(flags & wire.FORCE_VALID),
                    period,
                    float(sample[FIELD.c]),
                    request,
                )
                last_time_ns = device_ns
                last_fresh = wake
                fresh_seq = seq
                samples += 1
            else:
                # nothing by the deadline: the controller sees the sample as missing (its
                # dropout checks count it); the timing is judged once, by the device's clock,
                # on the next sample that comes, as in the simulator
                silent = (wake - last_fresh) * 1e-9
                command = arrays.sample(math.nan, math.nan, False, False, ts, 0.0, request)
                missed += 1
                if wake - last_fresh > silence_ns:
                    note(last_time_ns * 1e-9 + silent, "device", "GONE", "silence")
                    break
            compute = time.thread_time_ns() - start_cpu
            index = samples + missed - 1
            if index < capacity:
                computes[index] = compute
                if keep_commands and fresh:
                    commands[samples - 1] = command if cs[CONTROLLER.enable] != 0.0 else 0.0
            step, mode_now = int(ps[steps.STATE.step]), int(ss[sup.STATE.mode])
            alarms = int(ss[sup.STATE.alarms])
            # divided, not multiplied by 1e-9: the double nearest the time (2.368, not
            # 2.3680000000000003), so the events print as the device's clock reads
            t_s = float(sample[FIELD.time_ns]) / 1e9
            changed, new_alarms = outcome.event(*previous, previous_alarms, step, mode_now, alarms)
            if changed and (step, mode_now) != previous:
                note(t_s, "state", outcome.state_name(step, mode_now))
                previous = (step, mode_now)
            if new_alarms:
                note(t_s, "alarm", "", ",".join(sup.alarm_names(new_alarms)))
            previous_alarms = alarms
            if log is not None and log.disk_full and not disk_alarm:
                disk_alarm = True  # the events go on into the reserved space
                note(t_s, "alarm", "", "log-disk-full")
            lateness = wake - (start + seq * period_ns)
            if log is not None or on_sample is not None:
                # a missed row has its own seq and time: the period's, on the device's clock
                row[ROW.seq] = seq
                skipped = (seq - fresh_seq) * period_ns  # periods since the last sample
                row[ROW.t_s] = t_s if fresh else (last_time_ns + skipped) / 1e9
                fill_row(row, sample, command, arrays, lateness, compute, fresh)
                if log is not None:
                    log.record(row)
                if on_sample is not None:
                    on_sample(row)
            if status is not None:
                values = status.values
                values[0] = samples
                values[1] = step
                values[2] = mode_now
                values[3] = float(ss[sup.STATE.force])
                values[4] = max(values[4], lateness * 1e-3)
                values[5] = device.counts.lost
                values[6] = t_s
            # how the run ends: the procedure is over, or the time is up (in lock-step, the
            # time is the device's clock since the first sample)
            now = start + int(sample[FIELD.time_ns]) - first_ns if lockstep else time.monotonic_ns()
            if not hold_force and outcome.finished(cs):
                if end_ns is None:
                    end_ns = now + 500_000_000  # let the safe state settle, then stop
                elif now >= end_ns:
                    break
            elif not hold_force and not ending:
                end_ns = None  # not at rest after all: settle afresh, as the batch simulator
            if (now >= stop_at or (stop is not None and stop())) and not ending:
                ending = True
                end_ns = now + round(config.runtime.end_timeout_s * 1e9)
                if steps.in_contact_step(step) or mode_now == sup.ARMED:
                    if requests is None:
                        requests = RequestSource()
                    requests.submit(sup.REQUEST_RETRACT)
            if ending and end_ns is not None and now >= end_ns:
                break
            if (
                ending
                and mode_now == sup.RETRACT
                and (ss[sup.STATE.retract_reference] <= ss[sup.STATE.retract_target])
            ):
                break
            if ending and mode_now in (sup.HOLD, sup.DISABLE):
                break
            seq += 1
            deadline = start + seq * period_ns
            if lockstep:  # send at once, wait for the sample as long as a device may take
                wake = deadline
                device.write(
                    seq, command, float(cs[CONTROLLER.cutter_target]), cs[CONTROLLER.enable] != 0.0
                )
                fresh = device.read(time.monotonic_ns() + answer_ns)
                if not fresh:
                    note(t_s + ts, "device", "GONE", "no-answer")
                    break
                continue
            # sleep to the next absolute deadline, send the command, wait for its sample
            remaining = deadline - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining * 1e-9)
            previous_wake = wake
            wake = time.monotonic_ns()
            late = wake - deadline
            if n < capacity:
                intervals[n] = abs(late)
            n += 1
            if late > margin_ns or wake - previous_wake > period_ns + margin_ns:
                overruns += 1
            if late > period_ns:  # a whole period lost: start the schedule again from now
                start += late
            device.write(
                seq, command, float(cs[CONTROLLER.cutter_target]), cs[CONTROLLER.enable] != 0.0
            )
            fresh = device.read(deadline + round(0.9 * period_ns))
            if fresh and time.monotonic_ns() > deadline + margin_ns:
                device.counts.late += 1
    finally:
        sys.setswitchinterval(switch)
        gc.enable()
        gc.unfreeze()
        if realtime:
            release_realtime()
    device.count_strangers()
    verdict = outcome.device_verdict(cs, hold_force)
    return RunResult(
        samples=samples,
        missed=missed,
        overruns=overruns,
        jitter_us=percentiles_us(intervals[: min(n, capacity)]),
        compute_us=percentiles_us(computes[: min(samples + missed, capacity)]),
        packets=device.counts.as_dict(),
        final_state=verdict.final_state,
        success=verdict.success,
        reason=verdict.reason,
        events=events,
        realtime=rt,
        log_overflow=log.overflow if log is not None else 0,
        log_disk_full=log.disk_full if log is not None else False,
        commands=commands[:samples] if keep_commands else np.zeros(0),
        end_t_s=float(sample[FIELD.time_ns]) / 1e9,
    )


def fill_row(
    row: NDArray[np.float64],
    sample: NDArray[np.float64],
    command: float,
    arrays: ControllerArrays,
    lateness_ns: float,
    compute_ns: float,
    fresh: bool,
) -> None:
    """One log row from the sample, the controller's state and the timing, in place.

    Parameters
    ----------
    row
        The row (:data:`~headmotion.runtime.logs.ROW`), written but for its ``t_s`` and
        ``seq``, which the loop sets (a missed row has the period's own).
    sample
        The device's sample (:data:`~headmotion.runtime.protocol.FIELD`).
    command
        The command computed from it, V.
    arrays
        The controller's vectors.
    lateness_ns, compute_ns
        How late the loop woke, and how long the controller took, ns.
    fresh
        Whether the sample arrived this period.
    """
    ss, ps, cs = arrays.supervisor_s, arrays.procedure_s, arrays.state
    row[ROW.position_mm] = sample[FIELD.a] if fresh else math.nan
    row[ROW.force_n] = sample[FIELD.b] if fresh else math.nan
    row[ROW.cutter_mm] = sample[FIELD.c] if fresh else math.nan
    row[ROW.sample_flags] = sample[FIELD.flags] if fresh else 0.0
    row[ROW.command_v] = command
    row[ROW.cutter_target_mm] = cs[CONTROLLER.cutter_target]
    row[ROW.enable] = cs[CONTROLLER.enable]
    row[ROW.accepted] = cs[CONTROLLER.accepted]
    row[ROW.procedure_state] = ps[steps.STATE.step]
    row[ROW.supervisor_state] = ss[sup.STATE.mode]
    row[ROW.alarms] = ss[sup.STATE.alarms]
    row[ROW.d_hat_mm] = arrays.cascade_s[cascade.STATE.disturbance_estimate]
    row[ROW.force_reference_n] = ps[steps.STATE.setpoint]
    row[ROW.lateness_us] = lateness_ns * 1e-3
    row[ROW.compute_us] = compute_ns * 1e-3
