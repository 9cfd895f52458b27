"""The simulated devices: ``headmotion device-sim`` over the wire, and two in-process devices.

* :class:`DeviceSim` (``headmotion device-sim``) serves the simulated plant in real time over
  the wire protocol;
* :class:`SimDevice` runs the same plant in process, one period per read, for tests;
* :class:`ReplayDevice` plays recorded readings back, to check the controller against a log.

The plant is the simulator's own (:mod:`headmotion.sim.plant`, through
:func:`~headmotion.sim.plant.plant_period`), so a run against a simulated device reproduces
the procedure kernel sample for sample.

``DeviceSim`` is the device side of a bench run, in its own process: the stage, membrane, head
motion, sensors and cutter of the simulator's compiled plant. Each valid
COMMAND from the controller it paired with advances the rig one control period (more when it
came a whole period late: the drive held the previous command through the ticks it missed) and
is answered with the next SAMPLE.

* **Pairing.** The first valid HELLO pairs the device with its sender; datagrams from any other
  address are counted (``unknown_peer``) and ignored. After its watchdog has tripped, or when
  the paired controller never enabled the drive and has been silent for
  ``runtime.silence_timeout_s`` (a start that failed), the device accepts a HELLO from a new
  controller.
* **Commands** must come from the paired peer, carry the key's tag when a key is set, and hold a
  finite voltage within the stage's command limit; any other is counted and not applied.
* **Watchdog.** Armed by the first valid command that enables the drive; with no valid
  command for ``runtime.watchdog_ms`` after it, the drive retracts by itself:
  ``runtime.watchdog_retract_v`` away from the patient until it has backed
  ``runtime.watchdog_retract_mm``, then the drive is off; the rig then runs on its own clock.
  It reports the trip and the retract on stdout.
* **Faults** (``--fault``) are injected here, on the device side: the sensor faults, the
  stall and the startle by the rig itself, a dropout as a force sample flagged missing, and an
  overrun as samples not sent for that long.
* **Sessions.** Each pairing starts a fresh rig (at rest, the head motion and the noise from
  their start) and a fresh clock, so one session never inherits another's position or time.
* **Lock-step** (``lockstep``): for development without real-time guarantees, every valid
  COMMAND advances the rig exactly one period and is answered, however long it took to come;
  the rig's time stands still between commands, so no period is missed. An overrun fault holds
  the command through the periods whose samples are not sent and answers with the next one,
  whose time shows the gap, as the batch simulator skips the controller's samples. The watchdog
  waits for ``runtime.silence_timeout_s`` (a slow controller only slows the rig); a controller
  silent that long has gone, and the drive retracts on the rig's own clock as in real time. A
  controller in lock-step against this rig computes the batch simulator's commands bit for bit
  (:func:`headmotion.sim.procedure.simulate_procedure`). The HELLO's seq says the mode
  (:data:`~headmotion.runtime.protocol.LOCKSTEP`); a controller in the other mode gets an
  answer but no pairing.

Everything it reports goes to stdout as one JSON object per line (``"event"``: listening,
paired, refused, watchdog, retracted, summary).
"""

from __future__ import annotations

import gc
import json
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.plant import faults as fault_kinds
from headmotion.plant.faults import Fault
from headmotion.plant.head import HeadMotion
from headmotion.plant.noise import stream_key
from headmotion.runtime import protocol as wire
from headmotion.runtime.device import Device, PacketCounts, StrangerCounter
from headmotion.sim import plant
from headmotion.sim.plant import PlantArrays, plant_period

FIELD = wire.FIELD
MAX_DATAGRAMS_PER_WAKE = 64
SEEN_NONCES = 4096
"""Controllers' HELLO nonces remembered, so that a HELLO of a past session is a replay."""


def print_json(event: dict[str, Any]) -> None:
    """One JSON object per line on stdout, flushed.

    Parameters
    ----------
    event
        The object.
    """
    sys.stdout.write(json.dumps(event) + "\n")
    sys.stdout.flush()


def device_plant(
    config: Config,
    head_motion: HeadMotion,
    fault_list: list[Fault] | tuple[Fault, ...] = (),
    seed: int | None = None,
) -> tuple[PlantArrays, np.uint64]:
    """The plant of a simulated device, as the procedure kernel starts it, and its noise key.

    Parameters
    ----------
    config
        The configuration.
    head_motion
        The membrane motion d(t).
    fault_list
        Device-side faults to inject.
    seed
        Noise seed; defaults to ``config.simulation.seed``.

    Returns
    -------
    plant, key
        The plant at rest ``procedure.initial_gap_mm`` short of the membrane, the cutter in
        the tube, and the key of its noise stream.
    """
    head0 = float(head_motion.position(np.zeros(1))[0])
    rig = plant.build_plant(
        config, head_motion, head0 - config.procedure.initial_gap_mm, 0.0, fault_list
    )
    return rig, stream_key(config.simulation.seed if seed is None else seed)


class DeviceSim:
    """The simulated device (see the module notes).

    Parameters
    ----------
    config, head_motion, fault_list, seed
        The rig: plant and sensors of ``config``, the head motion, device-side faults, noise.
    port, bind
        Where to listen (``bind`` 127.0.0.1 unless a key is given).
    key
        Shared key for HMAC-SHA256 tags on every packet, or None.
    report
        Where the JSON event lines go.
    spin
        Poll the socket instead of sleeping in it (a busy core, answers within microseconds).
        Real time only: in lock-step nothing waits on a deadline, so it sleeps in the socket.
    lockstep
        Advance one period per command, with no clock and no watchdog (see the module notes).
    """

    def __init__(
        self,
        config: Config,
        head_motion: HeadMotion,
        fault_list: list[Fault] | tuple[Fault, ...] = (),
        port: int = 0,
        bind: str = "127.0.0.1",
        key: bytes | None = None,
        seed: int | None = None,
        report: Callable[[dict[str, Any]], None] = print_json,
        spin: bool = False,
        lockstep: bool = False,
    ) -> None:
        self.config = config
        self.spin = spin and not lockstep  # a busy core buys nothing without deadlines
        self.lockstep = lockstep
        self.fresh_rig, self.noise_key = device_plant(config, head_motion, fault_list, seed)
        self.rig = self._fresh()
        self.key = key
        self.report = report
        self.period_ns = round(config.simulation.control_period_s * 1e9)
        self.counts = PacketCounts()
        self.invalid_commands = 0
        self.send_errors = 0
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        self.socket.bind((bind, port))
        self.port = self.socket.getsockname()[1]
        # after the first pairing the socket is connected to the peer, and every other
        # sender's datagrams go to this second socket: counted, read only when a new pairing
        # is allowed
        self.strangers: StrangerCounter | None = None
        self._strangers_counted = 0
        self.stop = threading.Event()
        self.link = wire.Link(key)
        self._rx, self._rx_words = self.link.rx, self.link.rx_words
        self._tx, self._tx_words = self.link.tx, self.link.tx_words
        self._fields = self.link.fields
        self.peer: tuple[str, int] | None = None
        self.peer_nonce = b""  # the controller's nonce of this session
        self.device_nonce = np.zeros(wire.NONCE_SIZE, dtype=np.uint8)
        self.seen_nonces: dict[bytes, None] = {}  # controllers' nonces of past pairings
        self.trip_ns = 0
        self.retract_reason = ""
        self.command = 0.0
        self.cutter_target = config.cutter.in_tube_mm
        self.enable = False
        self.last_valid_ns = 0
        self.tripped = False
        self.commanded = False  # the watchdog arms at the first command that enables the drive
        self.last_seq = 0
        self.schedule_ns = 0  # when the next command is due (0: not yet set)
        self.applied = 0.0
        self.command_misses = 0
        self.hold_until = -1
        self.k = 0
        self.trip_position = math.nan
        self.trip_k = 0
        self.retracted = False
        self.start_ns = time.monotonic_ns()
        self.sessions = 0
        self.refused_pairings = 0
        self._warm_up()

    def _fresh(self) -> PlantArrays:
        """A copy of the plant at rest, as built: what each session starts from."""
        return self.fresh_rig._replace(state=self.fresh_rig.state.copy())

    def _warm_up(self) -> None:
        """Compile (or load) the plant before listening, on copies: the first period is on
        time."""
        rig = self.rig
        plant_period(rig.params, rig.state.copy(), rig.head_samples, self.noise_key, 0, 0.0, 0.0)
        n = wire.encode_hello(self._tx, 0, 0, 0, 0, self.device_nonce, 0)
        wire.frame(self._rx, n, False, 0)
        wire.decode(self._tx, self._tx_words, n, False, self._fields)
        wire.encode_sample(self._tx, self._tx_words, self.link.head, 0.0, 0.0, 0.0, 0, 0)
        ts = self.config.simulation.control_period_s
        fault_kinds.late_steps(rig.params, 0, ts, plant.PARAMS.faults)

    def _send(self, n: int, to: tuple[str, int] | None = None, with_key_file: bool = False) -> None:
        to = to or self.peer
        if to is None:
            return
        n = self.link.tag(n, with_key_file)
        try:
            self.socket.sendto(self._tx[:n], to)  # type: ignore[call-overload]  # numpy buffer
        except OSError:
            self.send_errors += 1  # the controller is gone: the watchdog will act

    def _now(self) -> int:
        return time.monotonic_ns() - self.start_ns

    def _wait(self, deadline_ns: int) -> None:
        """Sleep to ``deadline_ns`` (ns resolution; a socket timeout rounds to whole ms)."""
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)

    def _receive(self, deadline_ns: int) -> None:
        """Wait for the peer's datagrams until ``deadline_ns`` (see :meth:`_receive_peer`);
        then, when a new pairing is allowed, read what strangers sent."""
        self._receive_peer(deadline_ns)
        if self.strangers is not None and self._may_pair_again():
            self._take_strangers()

    def _receive_peer(self, deadline_ns: int) -> None:
        """Wait for a datagram until ``deadline_ns``, then take every one waiting.

        With ``spin`` the wait polls the socket instead of sleeping in it: a core is kept
        busy, but the answer leaves within microseconds, as a rig's firmware would answer.
        """
        first = True
        for _ in range(MAX_DATAGRAMS_PER_WAKE):  # a flood cannot keep the rig from its periods
            if first and self.spin:
                self.socket.setblocking(False)
                while True:
                    try:
                        n, address = self.socket.recvfrom_into(self._rx)  # type: ignore[arg-type]
                        break
                    except BlockingIOError:
                        if time.monotonic_ns() >= deadline_ns:
                            return
                    except OSError:
                        continue
                first = False
            else:
                if first:
                    remaining = deadline_ns - time.monotonic_ns()
                    self.socket.settimeout(remaining * 1e-9 if remaining > 0 else 0.0)
                    first = False
                else:
                    self.socket.setblocking(False)
                try:
                    n, address = self.socket.recvfrom_into(self._rx)  # type: ignore[arg-type]
                except (BlockingIOError, TimeoutError):
                    return
                except OSError:
                    continue
            self._handle(n, address)

    def _handle(self, n: int, address: tuple[str, int]) -> None:
        """One datagram: the sender first (a stranger costs nothing more), then the checks of
        :meth:`headmotion.runtime.protocol.Link.check`, then the packet's meaning."""
        self.counts.received += 1
        if self.peer is None or address != self.peer:
            # only a HELLO may come from another address, and only when it may pair
            if n < 4 or self._rx[3] != wire.HELLO or not self._may_pair_again():
                self.counts.unknown_peer += 1
                return
        status = self.link.check(n)
        if status != wire.OK:
            self.counts.count_status(status)
            return
        kind = int(self._fields[FIELD.kind])
        if kind == wire.HELLO:
            self._hello(address)
        elif kind == wire.COMMAND:
            self._take_command()
        else:
            self.counts.malformed += 1  # a SAMPLE, to a device

    def _take_strangers(self) -> None:
        """Read what other senders sent, while a new pairing is allowed: a HELLO may be a new
        controller's (the socket holds only a few datagrams: a flood is dropped and counted
        by the kernel, and a controller sends its HELLO again every 100 ms)."""
        assert self.strangers is not None
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            try:
                n, address = self.strangers.socket.recvfrom_into(self._rx)  # type: ignore[arg-type]
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            self._handle(n, address)

    @property
    def watchdog_ns(self) -> int:
        """How long the controller may be silent once the drive is enabled: in real time
        ``runtime.watchdog_ms``; in lock-step, where a slow controller only slows the rig,
        ``runtime.silence_timeout_s``."""
        if self.lockstep:
            return round(self.config.runtime.silence_timeout_s * 1e9)
        return round(self.config.runtime.watchdog_ms * 1e6)

    def _may_pair_again(self) -> bool:
        """Whether a HELLO from a new controller may end the session: in lock-step always;
        in real time once the watchdog has tripped, or when the paired controller never
        enabled the drive and has been silent for ``runtime.silence_timeout_s``, after which
        a runtime takes a silent device for gone (a start that failed must not keep the
        device from the next)."""
        if self.peer is None or self.lockstep or self.tripped:
            return True
        silent_ns = time.monotonic_ns() - self.last_valid_ns
        return not self.commanded and silent_ns > self.config.runtime.silence_timeout_s * 1e9

    def _hello(self, address: tuple[str, int]) -> None:
        """A valid HELLO: the session's again, a replay, a refusal or a new session."""
        nonce = self._rx[wire.HEADER_SIZE + wire.HELLO_AT.nonce :][: wire.NONCE_SIZE].tobytes()
        if address == self.peer and nonce == self.peer_nonce:
            self._answer_hello()  # the answer was lost on the way: the same answer again
            return
        if nonce in self.seen_nonces:
            self.counts.replayed += 1  # a controller's HELLO of a past session
            return
        if not self._may_pair_again():
            self.refused_pairings += 1  # the paired address, with a new nonce, mid-session
            return
        flags, period_ns = int(self._fields[FIELD.flags]), int(self._fields[FIELD.a])
        reason = ""
        if bool(flags & wire.LOCKSTEP) != self.lockstep:
            reason = (
                "the controller is in real time and this device in lock-step"
                if self.lockstep
                else "the controller is in lock-step and this device in real time"
            )
        elif period_ns != self.period_ns:
            reason = (
                f"the controller's period is {period_ns} ns and this device's {self.period_ns} ns"
            )
        if reason:
            # told this device's mode and period (session 0: no session), and not paired
            self.refused_pairings += 1
            self.report(
                {"event": "refused", "peer": f"{address[0]}:{address[1]}", "reason": reason}
            )
            mode = wire.LOCKSTEP if self.lockstep else 0
            n = wire.encode_hello(self._tx, 0, 0, 0, self.period_ns, wire.new_nonce(), mode)
            self._send(int(n), to=address, with_key_file=True)
            return
        self._pair(address, nonce)

    def _pair(self, address: tuple[str, int], nonce: bytes) -> None:
        """A new session with the controller at ``address``: fresh keys, rig and clock."""
        self.seen_nonces[nonce] = None
        while len(self.seen_nonces) > SEEN_NONCES:
            del self.seen_nonces[next(iter(self.seen_nonces))]
        self.peer_nonce = nonce
        self.device_nonce = wire.new_nonce()
        self.link.begin(nonce, self.device_nonce.tobytes())
        if self.peer != address:
            self.peer = address
            self.socket.connect(address)  # the kernel sends every other sender elsewhere
            if self.strangers is None:
                self.strangers = StrangerCounter(self.socket.getsockname())
        self.tripped = False
        self.commanded = False
        self.retracted = False
        self.retract_reason = ""
        self.schedule_ns = 0
        # a fresh session: the rig at rest and the clock from zero
        self.rig = self._fresh()
        self.k = 0
        self.hold_until = -1
        self.applied = self.command = 0.0
        self.enable = False
        self.cutter_target = self.config.cutter.in_tube_mm
        self.last_seq = 0
        self.start_ns = time.monotonic_ns()
        self.sessions += 1
        self.last_valid_ns = time.monotonic_ns()
        self.report(
            {
                "event": "paired",
                "peer": f"{address[0]}:{address[1]}",
                "t_s": self._now() * 1e-9,
                "lockstep": self.lockstep,
            }
        )
        self._answer_hello()

    def _answer_hello(self) -> None:
        """The session's HELLO: the device's nonce, its period and mode, the session id, and
        time 0 (the session clock's start, the clock of every sample)."""
        flags = wire.LOCKSTEP if self.lockstep else 0
        n = wire.encode_hello(
            self._tx, 0, 0, self.link.session, self.period_ns, self.device_nonce, flags
        )
        self._send(int(n))

    def _take_command(self) -> None:
        stage_v = float(self._fields[FIELD.a])
        cutter_target = float(self._fields[FIELD.b])
        limit = self.config.stage.command_limit_v
        cutter = self.config.cutter
        if not (abs(stage_v) <= limit and cutter.home_mm <= cutter_target <= cutter.out_mm):
            self.invalid_commands += 1  # fresh and well formed, but out of range: not applied
            self.counts.invalid += 1
            return
        self.counts.used += 1
        if self.tripped:  # the watchdog holds the drive until a new pairing
            return
        now = time.monotonic_ns()
        self.command = stage_v
        self.cutter_target = cutter_target
        self.enable = bool(int(self._fields[FIELD.flags]) & wire.ENABLE)
        self.last_valid_ns = now
        self.commanded = self.commanded or self.enable  # armed once the drive is enabled
        self.last_seq = int(self._fields[FIELD.seq])
        if self.lockstep:
            self._answer_lockstep()
        else:
            self._answer(now)

    def _answer_lockstep(self) -> None:
        """Advance the rig one period with the command and answer with the next sample.

        A sample an overrun fault holds back is not sent: the drive keeps the command through
        it, and the answer is the first sample after the hold (its time shows the gap), as the
        batch simulator runs the held periods without the controller.
        """
        while True:
            if self.k >= self.hold_until:
                late = int(
                    fault_kinds.late_steps(
                        self.rig.params,
                        self.k,
                        self.config.simulation.control_period_s,
                        plant.PARAMS.faults,
                    )
                )
                if late > 0:
                    self.hold_until = self.k + late
            self._period((self.command if self.enable else 0.0) if self.k > 0 else 0.0)
            if self.k - 1 >= self.hold_until:
                break
        self._reply(self.last_seq, False)

    def _answer(self, now: int) -> None:
        """Advance the rig one period and answer with a sample.

        The device keeps a period schedule, set by the first command: a command is due one
        period after the one before. One that comes a whole period or more after it was due
        finds the drive having held the previous command through the ticks it missed: those
        periods run with it first, and the sample says so. Earlier arrivals move the schedule
        earlier, so it follows the controller's best timing, not its first packet's. Until the
        drive is first enabled, nothing can be missed: each command sets the schedule afresh.
        (Once enabled, a gap beyond the watchdog's time trips it instead.)
        """
        if self.schedule_ns == 0 or now < self.schedule_ns or not self.commanded:
            self.schedule_ns = now  # before the drive is first enabled the schedule is free
        held = (now - self.schedule_ns) // self.period_ns
        self.schedule_ns += (held + 1) * self.period_ns
        for _ in range(held):
            self._period(self.applied)
        self.applied = self._drive(float(self.rig.state[plant.POSITION]), now)
        late = int(
            fault_kinds.late_steps(
                self.rig.params,
                self.k,
                self.config.simulation.control_period_s,
                plant.PARAMS.faults,
            )
        )
        if late > 0:
            self.hold_until = self.k + late
        self._period(self.applied if self.k > 0 else 0.0)
        self.command_misses += held
        self._reply(self.last_seq, held > 0)

    def _drive(self, position: float, now_ns: int) -> float:
        """The command applied this period: the controller's, or the watchdog's retract."""
        watchdog_ns = self.watchdog_ns
        armed = self.commanded and not self.tripped
        if armed and now_ns - self.last_valid_ns > watchdog_ns:
            self.tripped = True
            self.trip_position = position
            self.trip_k = self.k
            self.trip_ns = now_ns
            self.report(
                {
                    "event": "watchdog",
                    "t_s": self._now() * 1e-9,
                    "since_command_ms": (now_ns - self.last_valid_ns) * 1e-6,
                    "last_command_seq": self.last_seq,  # the last fresh command accepted
                    "position_mm": position,
                }
            )
        if not self.tripped:
            return self.command if self.enable else 0.0
        if self.retracted:
            return 0.0
        runtime = self.config.runtime
        timeout_periods = round(runtime.watchdog_retract_timeout_s * 1e9 / self.period_ns)
        if position <= self.trip_position - runtime.watchdog_retract_mm:
            self.retract_reason = "distance"
        elif position <= self.config.stage.travel_min_mm:
            self.retract_reason = "end-of-travel"  # it can go no further back
        elif self.k - self.trip_k >= timeout_periods:
            self.retract_reason = "timeout"  # stuck: the drive is turned off all the same
        if self.retract_reason:
            self.retracted = True
            self.report(
                {
                    "event": "retracted",
                    "reason": self.retract_reason,
                    "t_s": self._now() * 1e-9,
                    "since_trip_ms": (now_ns - self.trip_ns) * 1e-6,
                    "periods_since_trip": self.k - self.trip_k,  # on the rig's own clock
                    "position_mm": position,
                }
            )
            return 0.0
        return -runtime.watchdog_retract_v

    def _period(self, command: float) -> None:
        """Advance the plant one control period with ``command`` and sense the next sample."""
        rig = self.rig
        plant_period(
            rig.params,
            rig.state,
            rig.head_samples,
            self.noise_key,
            self.k,
            command,
            self.cutter_target,
        )
        self.k += 1

    def _reply(self, seq: int, missed: bool) -> None:
        """Send the latest sample as the answer to command ``seq`` (its ``answers``; the
        sample's own seq is the device's counter)."""
        if self.k - 1 < self.hold_until:  # an overrun fault: this sample is not sent
            return
        s = self.rig.state
        flags = wire.POSITION_VALID if s[plant.STATE.encoder_valid] != 0.0 else 0
        flags |= wire.FORCE_VALID if s[plant.STATE.force_valid] != 0.0 else 0
        flags |= wire.DRIVE_ENABLED if (self.enable and not self.tripped) else 0
        flags |= wire.WATCHDOG_TRIPPED if self.tripped else 0
        flags |= wire.COMMAND_MISSED if missed else 0
        n = wire.encode_sample(
            self._tx,
            self._tx_words,
            self.link.stamp((self.k - 1) * self.period_ns),  # its sampling instant, session clock
            s[plant.STATE.encoder_reading],
            s[plant.STATE.force_reading],
            s[plant.CUTTER],
            seq,
            flags,
        )
        self._send(int(n))

    def serve(self, duration_s: float | None = None) -> dict[str, Any]:
        """Serve until ``stop`` is set or ``duration_s`` has passed; returns the summary.

        Each valid command advances the rig one period (more if it came late: the drive held
        the previous command meanwhile, and the sample says so) and is answered with the next
        sample. Without commands the watchdog trips, and the rig runs on its own clock.

        Parameters
        ----------
        duration_s
            How long to serve, s; None for until ``stop`` is set.

        Returns
        -------
        dict
            The ``summary`` event.
        """
        # a full collection takes tens of ms with the libraries loaded: none while serving
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            return self._serve(duration_s)
        finally:
            gc.enable()
            gc.unfreeze()

    def _serve(self, duration_s: float | None) -> dict[str, Any]:
        self.report({"event": "listening", "port": self.port})
        end = None if duration_s is None else time.monotonic_ns() + round(duration_s * 1e9)
        watchdog_ns = self.watchdog_ns
        next_tick = time.monotonic_ns()
        while not self.stop.is_set() and (end is None or time.monotonic_ns() < end):
            if self.lockstep and not self.tripped:
                # no clock: each command is answered as it comes; a controller silent for the
                # watchdog's time has gone, and the rig retracts on its own clock
                wake = time.monotonic_ns() + 50_000_000
                if self.commanded:
                    wake = min(wake, self.last_valid_ns + watchdog_ns + 1)
                self._receive(wake)
                now = time.monotonic_ns()
                if self.commanded and now - self.last_valid_ns > watchdog_ns:
                    self._drive(float(self.rig.state[plant.POSITION]), now)
                    next_tick = now
                continue
            if self.tripped:  # on its own clock: precise sleeps, then whatever has come
                self._wait(next_tick)
                self._receive(0)
            elif self.commanded:  # wait for the controller, at most until the watchdog trips
                self._receive(self.last_valid_ns + watchdog_ns + 1)
            else:  # not yet paired, or paired and waiting for the first command
                self._receive(time.monotonic_ns() + 50_000_000)
            now = time.monotonic_ns()
            if self.commanded and (self.tripped or now - self.last_valid_ns > watchdog_ns):
                if now >= next_tick:  # no controller: the rig runs on its own clock
                    self.applied = self._drive(float(self.rig.state[plant.POSITION]), now)
                    self._period(self.applied)
                    self._reply(self.last_seq, True)
                    next_tick = max(next_tick + self.period_ns, now)
            else:
                next_tick = now + self.period_ns
        return self.summary(self.k)

    def summary(self, periods: int) -> dict[str, Any]:
        """What the device saw, as the ``summary`` event.

        Parameters
        ----------
        periods
            Control periods the rig ran.

        Returns
        -------
        dict
            The event, also reported.
        """
        event = {
            "event": "summary",
            "periods": periods,
            "packets": self._packet_counts(),
            "invalid_commands": self.invalid_commands,
            "command_misses": self.command_misses,
            "watchdog_tripped": self.tripped,
            "retracted": self.retracted,
            "position_mm": float(self.rig.state[plant.POSITION]),
            "send_errors": self.send_errors,
            "sessions": self.sessions,
            "refused_pairings": self.refused_pairings,
            "lockstep": self.lockstep,
        }
        self.report(event)
        return event

    def _packet_counts(self) -> dict[str, int]:
        """The counts, with the strangers the second socket took or the kernel dropped."""
        if self.strangers is not None:
            total = self.strangers.drain()
            self.counts.unknown_peer += total - self._strangers_counted
            self._strangers_counted = total
        return self.counts.as_dict()

    def close(self) -> None:
        """Release the sockets."""
        self.socket.close()
        if self.strangers is not None:
            self.strangers.close()


def _deliver(
    device: Device,
    seq: int,
    time_ns: int,
    position_mm: float,
    position_valid: bool,
    force_n: float,
    force_valid: bool,
    cutter_mm: float,
) -> None:
    """Put one sample of an in-process device into its ``sample``, numbered ``seq``, and
    count it received and used (no link: nothing is lost, late or rejected)."""
    sample = device.sample
    sample[FIELD.kind] = wire.SAMPLE
    sample[FIELD.seq] = seq
    sample[FIELD.time_ns] = time_ns
    sample[FIELD.a] = position_mm
    sample[FIELD.b] = force_n
    sample[FIELD.c] = cutter_mm
    flags = wire.DRIVE_ENABLED
    flags |= wire.POSITION_VALID if position_valid else 0
    sample[FIELD.flags] = flags | (wire.FORCE_VALID if force_valid else 0)
    device.counts.received += 1
    device.counts.used += 1


class SimDevice(Device):
    """The simulated plant in process: each ``read`` advances one period with the last command.

    The plant is the one the procedure kernel and ``device-sim`` run (:mod:`headmotion.sim.plant`),
    so a run against a ``SimDevice`` reproduces the procedure kernel sample for sample.

    Parameters
    ----------
    config, head_motion, faults, seed
        The plant of ``config``, the head motion, device-side faults and the noise seed.
    """

    def __init__(
        self,
        config: Config,
        head_motion: HeadMotion,
        faults: list[Fault] | tuple[Fault, ...] = (),
        seed: int | None = None,
    ) -> None:
        super().__init__(config.simulation.control_period_s)
        self.rig, self.key = device_plant(config, head_motion, faults, seed)
        self.k = 0
        self.command = 0.0
        self.cutter_target = config.cutter.in_tube_mm
        self.truth: dict[str, float] = {}

    def open(self) -> None:
        self.k = 0

    def read(self, deadline_ns: int) -> bool:
        """Advance the plant one period with the last command and sense the next sample.

        Parameters
        ----------
        deadline_ns
            The ``time.monotonic_ns`` time to wait until at most.

        Returns
        -------
        bool
            True when the sample is in ``sample``.
        """
        rig = self.rig
        plant_period(
            rig.params,
            rig.state,
            rig.head_samples,
            self.key,
            self.k,
            self.command,
            self.cutter_target,
        )
        s = rig.state
        _deliver(
            self,
            self.k,
            round(self.k * self.control_period_s * 1e9),
            s[plant.STATE.encoder_reading],
            s[plant.STATE.encoder_valid] != 0.0,
            s[plant.STATE.force_reading],
            s[plant.STATE.force_valid] != 0.0,
            s[plant.CUTTER],
        )
        self.truth = {
            "head_mm": float(s[plant.STATE.head_position]),
            "force_n": float(s[plant.STATE.true_force]),
        }
        self.k += 1
        return True

    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        """Take the command; the next read applies it.

        Parameters
        ----------
        seq
            The command's sequence number.
        stage_v
            The stage command, V.
        cutter_target_mm
            The CR mechanism's target, mm.
        enable
            Whether the stage drive is enabled.
        """
        self.command = stage_v if enable else 0.0
        self.cutter_target = cutter_target_mm
        self.seq = seq


class ReplayDevice(Device):
    """Recorded readings played back, one per read; the commands it gets are kept.

    Parameters
    ----------
    time_s, position_mm, force_n, force_valid, cutter_mm
        One entry per sample, as the device sent them.
    lead
        Reads answered before the record starts (the runtime's pairing and synchronising
        exchanges): they repeat the first sample, one period apart, ending one period before
        it, so the record's first sample is the first the controller sees.

    ``commands[j]`` is the stage command (V; 0 with the drive disabled) written after sample
    ``j`` was read: the controller's answer to it.
    """

    def __init__(
        self,
        control_period_s: float,
        time_s: NDArray[np.float64],
        position_mm: NDArray[np.float64],
        force_n: NDArray[np.float64],
        force_valid: NDArray[np.float64],
        cutter_mm: NDArray[np.float64],
        lead: int = 0,
    ) -> None:
        super().__init__(control_period_s)
        self.rows = np.column_stack([time_s, position_mm, force_n, force_valid, cutter_mm])
        self.commands = np.full(len(self.rows), math.nan)
        self.lead = lead
        self.k = 0

    def open(self) -> None:
        self.k = 0

    def read(self, deadline_ns: int) -> bool:
        """The next recorded sample (the lead repeats the first); False once the record has ended.

        Parameters
        ----------
        deadline_ns
            The ``time.monotonic_ns`` time to wait until at most.

        Returns
        -------
        bool
            True when the sample is in ``sample``.
        """
        row = self.k - self.lead
        if row >= len(self.rows):
            return False  # the record has ended: the device is silent
        t, position, force, valid, cutter = self.rows[max(row, 0)]
        if row < 0:
            t += row * self.control_period_s  # the lead ends one period before it
        _deliver(self, self.k, round(t * 1e9), position, True, force, bool(valid), cutter)
        self.k += 1
        return True

    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        """Keep the command as the answer to the sample last read.

        Parameters
        ----------
        seq
            The command's sequence number.
        stage_v
            The stage command, V.
        cutter_target_mm
            The CR mechanism's target, mm.
        enable
            Whether the stage drive is enabled.
        """
        row = self.k - 1 - self.lead  # the sample this command answers
        if 0 <= row < len(self.commands):
            self.commands[row] = stage_v if enable else 0.0
