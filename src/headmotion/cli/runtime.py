"""The runtime against a device: ``device-sim``, ``run`` and ``log``."""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from headmotion.cli.app import (
    INTEGER,
    SECONDS,
    ConfigOption,
    JsonOption,
    PresetOption,
    app,
    compiling,
    positive_number,
    stderr,
    stdout_console,
    working,
)
from headmotion.cli.procedure import (
    HeadMotionOption,
    ModeOption,
    check_mode_text,
    resolve_mode,
)
from headmotion.config import load_config
from headmotion.errors import UserError

log_app = typer.Typer(no_args_is_help=True, help="Read the logs of headmotion run.")
app.add_typer(log_app, name="log")

BindOption = Annotated[
    str,
    typer.Option(
        "--bind",
        help="Address to bind (default 127.0.0.1). Any other needs --key-file.",
    ),
]
KeyOption = Annotated[
    Path | None,
    typer.Option(
        "--key-file", help="Shared key: every packet carries an HMAC-SHA256 tag.", dir_okay=False
    ),
]
LockstepOption = Annotated[
    bool,
    typer.Option(
        "--lockstep",
        help="Lock-step: the device advances one period per command, with no clock (both "
        "device-sim and run; for development and tests, never with a rig; docs/runtime.md).",
    ),
]
LOOPBACK = "127.0.0.1"


def read_key(bind: str, key_file: Path | None) -> bytes | None:
    """The shared key; required, with a warning, off loopback.

    Raises
    ------
    UserError
        For a non-loopback address without a key, or a key file that cannot be read or is
        shorter than 16 bytes.
    """
    key = None
    if key_file is not None:
        try:
            key = key_file.read_bytes().strip()
        except OSError as exc:
            raise UserError(f"--key-file {key_file}: cannot read it ({exc.strerror})") from None
        if len(key) < 16:
            raise UserError(
                f"--key-file {key_file}: the key has {len(key)} bytes; at least 16 are needed"
            )
    if bind != LOOPBACK:
        if key is None:
            raise UserError(
                f"--bind {bind}: off loopback every packet must be signed; give --key-file"
            )
        stderr.print(
            f"[yellow]warning:[/yellow] listening on {bind}, not loopback: packets are signed "
            "with the shared key, but anyone on that network can see them"
        )
    return key


@app.command("device-sim")
def device_sim(
    port: Annotated[
        str,
        typer.Option("--port", help="UDP port to listen on (0: any free one).", metavar=INTEGER),
    ],
    head_motion: HeadMotionOption = None,
    fault: Annotated[
        list[str] | None,
        typer.Option("--fault", help="KIND@TIME_S[:MAGNITUDE] on the device side, repeatable."),
    ] = None,
    duration: Annotated[
        str | None, typer.Option("--duration", help="Stop after this many s.", metavar=SECONDS)
    ] = None,
    bind: BindOption = LOOPBACK,
    key_file: KeyOption = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Noise seed.")] = None,
    spin: Annotated[
        bool,
        typer.Option(
            "--spin/--no-spin",
            help="Poll for commands instead of sleeping: one busy core, answers within µs.",
        ),
    ] = False,
    realtime: Annotated[
        bool,
        typer.Option(
            "--realtime/--no-realtime",
            help="Ask for SCHED_FIFO and mlockall (off by default: on a 2-core machine two "
            "real-time processes starve each other's helper threads).",
        ),
    ] = False,
    lockstep: LockstepOption = False,
    preset: PresetOption = None,
    config: ConfigOption = None,
) -> None:
    """Serve the simulated rig over the wire protocol, in real time or in lock-step."""
    with working("loading the simulated rig…"):
        from headmotion.plant.faults import parse_fault
        from headmotion.plant.head import parse_head_motion
        from headmotion.runtime import protocol
        from headmotion.runtime.devicesim import DeviceSim, print_json
        from headmotion.runtime.loop import request_realtime
        from headmotion.sim.plant import plant_period

    try:
        number = int(port)
    except ValueError:
        raise UserError(f"--port {port!r}: not a whole number") from None
    if not 0 <= number < 65536:
        raise UserError(f"--port {number}: must be from 0 to 65535 (0: any free port)")
    seconds = positive_number("--duration", duration) if duration is not None else None
    key = read_key(bind, key_file)
    settings = load_config(preset=preset, path=config)
    motion = parse_head_motion(head_motion or settings.procedure.head_motion)
    faults = [parse_fault(spec, settings) for spec in fault or []]
    try:
        with compiling(
            [plant_period, protocol.encode_sample, protocol.decode], "rig", "starting the rig"
        ):
            sim = DeviceSim(
                settings, motion, faults, number, bind, key, seed, spin=spin, lockstep=lockstep
            )
    except OSError as exc:
        raise UserError(
            f"--port {number} on {bind}: cannot listen there ({exc.strerror})"
        ) from None

    def stop(*_: Any) -> None:
        sim.stop.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    granted = request_realtime() if realtime and not lockstep else None
    if granted is not None:
        print_json(
            {
                "event": "realtime",
                "scheduler": granted.scheduler,
                "memory_lock": granted.memory_lock,
            }
        )
    try:
        sim.serve(seconds)
    finally:
        sim.close()


@app.command()
def run(
    device: Annotated[str, typer.Option("--device", help="udp://HOST:PORT of the device.")],
    procedure: Annotated[
        bool, typer.Option("--procedure", help="Run the whole procedure.")
    ] = False,
    hold_force: Annotated[
        bool, typer.Option("--hold-force", help="Touch, then hold the contact force.")
    ] = False,
    mode: ModeOption = "force+dob",
    duration: Annotated[
        str | None,
        typer.Option(
            "--duration",
            help="Longest run, s (default: the procedure's). Ctrl-C or SIGTERM ends it the "
            "same way: a RETRACT first if the tube is in contact, then the logs are closed.",
            metavar=SECONDS,
        ),
    ] = None,
    log: Annotated[Path | None, typer.Option("--log", help="Log folder.", file_okay=False)] = None,
    bind: BindOption = LOOPBACK,
    key_file: KeyOption = None,
    realtime: Annotated[
        bool, typer.Option("--realtime/--no-realtime", help="Ask for SCHED_FIFO and mlockall.")
    ] = True,
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
    telemetry: Annotated[
        str | None,
        typer.Option(
            "--telemetry",
            help="Publish telemetry (ZeroMQ PUB) here, loopback only; port 0: any free port "
            "(default tcp://127.0.0.1:9871, or a free port when that is taken).",
        ),
    ] = None,
    commands: Annotated[
        str | None,
        typer.Option(
            "--commands",
            help="Command channel (ZeroMQ REP) for RETRACT, HOLD and REARM only, loopback only "
            "(default tcp://127.0.0.1:9872, or a free port when that is taken).",
        ),
    ] = None,
    no_telemetry: Annotated[
        bool, typer.Option("--no-telemetry", help="Publish no telemetry.")
    ] = False,
    no_commands: Annotated[
        bool, typer.Option("--no-commands", help="Open no command channel.")
    ] = False,
    lockstep: LockstepOption = False,
    engine: Annotated[
        str,
        typer.Option(
            "--engine",
            help="python: this process's loop; c: the controller exported to C (export-c) in "
            "hm_rt, a C real-time loop this command builds, starts and supervises (no "
            "telemetry, command channel, --log or lock-step yet).",
        ),
    ] = "python",
) -> None:
    """Run the controller, supervisor and procedure against a device, in real time or lock-step."""
    if engine not in ("python", "c"):
        raise UserError(f"--engine {engine!r}: allowed: python, c")
    with working("loading the runtime…"):
        from headmotion.procedure.controller import check_procedure_config, controller_sample
        from headmotion.runtime.device import UdpDevice, parse_device_url
        from headmotion.runtime.loop import Status, run_loop, warm_up
        from headmotion.runtime.telemetry import channel_endpoints
        from headmotion.runtime.writer import WriterProcess

    if procedure == hold_force:
        raise UserError("run: give exactly one of --procedure and --hold-force")
    check_mode_text(mode)
    address = parse_device_url(device)
    seconds = positive_number("--duration", duration) if duration is not None else None
    if hold_force and seconds is None:
        raise UserError("--hold-force needs --duration (how long to hold the force)")
    key = read_key(bind, key_file)
    if engine == "c":
        from headmotion.cli.export import run_c_engine

        for given, option in ((log, "--log"), (lockstep or None, "--lockstep")):
            if given:
                raise UserError(f"{option}: not available with --engine c yet")
        settings = load_config(preset=preset, path=config)
        selected = resolve_mode(mode, settings)
        check_procedure_config(settings)
        run_c_engine(
            settings, selected, device, hold_force, seconds, key_file, realtime, json_output
        )
        return
    publish, serve, defaults = channel_endpoints(telemetry, commands, no_telemetry, no_commands)
    settings = load_config(preset=preset, path=config)
    selected = resolve_mode(mode, settings)
    check_procedure_config(settings)
    # the log, telemetry, the command channel and the status line run in a process of their
    # own, fed by a ring in shared memory: the loop's process keeps only the loop
    with working("starting the log writer…"):
        writer = WriterProcess(
            settings,
            log,
            publish,
            serve,
            defaults,
            status_line=not json_output and stderr.is_terminal,
        )
    run_log = writer.log
    status = Status(values=writer.ring.status)
    try:
        link = UdpDevice(
            address,
            settings.simulation.control_period_s,
            bind,
            key,
            settings.runtime.answer_timeout_s,
            lockstep=lockstep,
        )
        link.open()  # first, so that an absent device is one line at once
        with compiling([controller_sample], "controller", "preparing the controller"):
            warm_up(settings, selected)
        run_log.event(
            0.0,
            "run",
            "start",
            "",
            json.dumps({"device": device, "mode": selected.label, "hold_force": hold_force}),
        )
        _announce_channels(writer.channels, writer.fell_back)
        stopping = _StopOnSignal()
        try:
            result = run_loop(
                link,
                settings,
                selected,
                hold_force,
                seconds,
                run_log,
                status,
                writer.requests,
                realtime=realtime,
                lockstep=lockstep,
                stop=stopping.requested.is_set,
            )
        finally:
            stopping.restore()
            link.close()
    finally:
        # the last sample's time on the device's clock (the status's, if the run raised)
        end_t_s = result.end_t_s if "result" in locals() else float(status.values[6])
        run_log.event(end_t_s, "run", "end")
        writer.close()
    summary = {"mode": selected.label, **result.summary()}
    if json_output:
        typer.echo(json.dumps(summary))
        return
    console = stdout_console()
    console.print(f"Mode: {selected.label}" + (" (--mode best)" if mode == "best" else "") + ".")
    console.print(f"Realtime: {result.realtime.scheduler}; {result.realtime.memory_lock}.")
    jitter = result.jitter_us
    if lockstep:
        console.print(
            f"{result.samples} samples in lock-step (no clock: no jitter, no overruns); "
            f"controller CPU p50 {result.compute_us['p50']:.1f} µs per sample."
        )
    else:
        console.print(
            f"{result.samples} samples, {result.missed} missed, {result.overruns} overruns; "
            f"period jitter p50 {jitter['p50']:.0f} µs, p99 {jitter['p99']:.0f} µs, "
            f"max {jitter['max']:.0f} µs; controller CPU p50 {result.compute_us['p50']:.1f} µs "
            "per sample."
        )
    packets = summary["packets"]
    console.print("packets: " + ", ".join(f"{name} {value}" for name, value in packets.items()))
    table = Table(title="Events", title_justify="left")
    for column in ("t (s)", "kind", "state", "alarm"):
        table.add_column(column)
    for event in result.events:
        table.add_row(f"{event['t_s']:.3f}", event["kind"], event["state"], event["alarm"])
    console.print(table)
    verdict = "[green]SUCCESS[/green]" if result.success else "[red]FAILED[/red]"
    console.print(f"{verdict}: {result.reason}. Final state {result.final_state}.")
    if log is not None:
        console.print(f"Logged to {log} (headmotion log summary {log}).")


def _announce_channels(where: dict[str, Any], fell_back: list[str]) -> None:
    """Say on stderr where the telemetry and the command channel are (the writer process
    logs it)."""
    for option in fell_back:
        stderr.print(f"[yellow]warning:[/yellow] the default {option} port is taken: another port")
    parts = []
    if where["telemetry"] is not None:
        parts.append(f"telemetry on {where['telemetry']} at {where['rate_hz']:g} Hz")
    if where["commands"] is not None:
        parts.append(f"commands (RETRACT, HOLD, REARM) on {where['commands']}")
    stderr.print("; ".join(parts) if parts else "no telemetry, no command channel")


class _StopOnSignal:
    """SIGINT and SIGTERM ask the loop to end the run (the first time; the second time
    SIGINT interrupts at once)."""

    def __init__(self) -> None:
        self.requested = threading.Event()
        self._previous = {
            number: signal.signal(number, self._handle)
            for number in (signal.SIGINT, signal.SIGTERM)
        }

    def _handle(self, number: int, _frame: Any) -> None:
        if self.requested.is_set() and number == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested.set()
        stderr.print("stopping: the run ends as its duration would (Ctrl-C again to interrupt)")

    def restore(self) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)


LogPath = Annotated[
    Path, typer.Argument(help="A --log folder of headmotion run, or its .mcap file.")
]


def _log_directory(path: Path) -> tuple[Path, Path]:
    from headmotion.runtime.logs import TIMESERIES

    if path.is_dir():
        return path, path / TIMESERIES
    return path.parent, path


@log_app.command("summary")
def log_summary(path: LogPath, json_output: JsonOption = False) -> None:
    """What a run logged: samples, time, events, flushes, config hash and versions."""
    from headmotion.runtime.logs import ROW, read_events, read_samples, reserved_events

    directory, mcap_path = _log_directory(path)
    run, events, flushes = read_events(directory)
    recovered = read_samples(mcap_path)
    rows = recovered.rows
    reserved = list(reserved_events(directory))
    document = {
        "samples": len(rows),
        "complete": recovered.complete,
        "t_s": [float(rows[0, ROW.t_s]), float(rows[-1, ROW.t_s])] if len(rows) else None,
        "events": [
            dict(zip(("t_s", "kind", "state", "alarm", "detail"), e, strict=True)) for e in events
        ],
        "flushes": len(flushes),
        "flushed_samples": flushes[-1][0] if flushes else 0,
        "config_sha256": run.get("config_sha256"),
        "versions": json.loads(run.get("versions", "{}")),
        "started": run.get("started"),
        "reserved_events": reserved,
    }
    if json_output:
        typer.echo(json.dumps(document))
        return
    console = stdout_console()
    span = document["t_s"]
    console.print(
        f"{directory}: {len(rows)} samples"
        + (f" over {span[0]:.3f}-{span[1]:.3f} s" if span else "")
        + ("" if recovered.complete else " (torn file: read up to its last complete record)")
    )
    console.print(f"config sha256 {document['config_sha256']}, started {document['started']}")
    console.print("versions: " + ", ".join(f"{k} {v}" for k, v in document["versions"].items()))
    console.print(
        f"{document['flushes']} flushes, {document['flushed_samples']} samples on disk at the last"
    )
    table = Table(title="Events", title_justify="left")
    for column in ("t (s)", "kind", "state", "alarm", "detail"):
        table.add_column(column)
    for event in document["events"]:
        table.add_row(
            f"{event['t_s']:.3f}", event["kind"], event["state"], event["alarm"], event["detail"]
        )
    console.print(table)
    if reserved:
        console.print(
            f"[red]{len(reserved)} safety events in the reserved space (the disk was full)[/red]"
        )


@log_app.command("export")
def log_export(
    path: LogPath,
    out: Annotated[Path, typer.Option("--out", help="Output file: .parquet or .csv.")],
) -> None:
    """Write a run's time series as Parquet or CSV."""
    from headmotion.io import check_timeseries_path, write_timeseries
    from headmotion.runtime.logs import ROW_FIELDS, read_samples

    check_timeseries_path(out)
    _, mcap_path = _log_directory(path)
    recovered = read_samples(mcap_path)
    write_timeseries(out, ROW_FIELDS, recovered.rows)
    stdout_console().print(f"Wrote {len(recovered.rows)} samples to {out}.")


@log_app.command("recover")
def log_recover(
    path: LogPath,
    out: Annotated[
        Path | None, typer.Option("--out", help="Repaired file (default: NAME.recovered.mcap).")
    ] = None,
    json_output: JsonOption = False,
) -> None:
    """Read a torn MCAP up to its last complete chunk and write a complete file."""
    from headmotion.runtime.logs import ROW, read_samples, write_samples_mcap

    _, mcap_path = _log_directory(path)
    recovered = read_samples(mcap_path)
    target = out if out is not None else mcap_path.with_suffix(".recovered.mcap")
    write_samples_mcap(target, recovered.rows)
    rows = recovered.rows
    document = {
        "samples": len(rows),
        "complete": recovered.complete,
        "last_t_s": float(rows[-1, ROW.t_s]) if len(rows) else None,
        "chunks": recovered.chunks,
        "error": recovered.error,
        "out": str(target),
    }
    if json_output:
        typer.echo(json.dumps(document))
        return
    state = "complete" if recovered.complete else f"torn ({recovered.error})"
    where = (
        f"from chunks 1 to {recovered.chunks}, the last ending at t = "
        f"{recovered.last_chunk_end_s:.3f} s"
        if recovered.chunks
        else "(no complete chunk)"
    )
    stdout_console().print(
        f"{mcap_path}: {state}; {len(rows)} samples recovered {where}, into {target}."
    )
