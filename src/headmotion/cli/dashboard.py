"""``headmotion dashboard``: the Panel app, served on loopback."""

from __future__ import annotations

import ipaddress
import json
import signal
import socket
from pathlib import Path
from typing import Annotated, Any

import typer

from headmotion.cli.app import ConfigOption, PresetOption, app, stderr
from headmotion.errors import UserError

DEFAULT_PORT = 5006


def free_tcp_port(address: str) -> int:
    """A TCP port on ``address`` that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((address, 0))
        return int(probe.getsockname()[1])


@app.command()
def dashboard(
    port: Annotated[
        int, typer.Option("--port", help=f"HTTP port (default {DEFAULT_PORT}; 0: any free port).")
    ] = DEFAULT_PORT,
    address: Annotated[
        str,
        typer.Option(
            "--address",
            help="Address to serve on: loopback only (reach it from elsewhere by an SSH tunnel).",
        ),
    ] = "127.0.0.1",
    attach: Annotated[
        str | None,
        typer.Option(
            "--attach",
            help="tcp://HOST:PORT of a run's telemetry on loopback (headmotion run "
            "--telemetry; default port 9871). Opens on the Monitor tab.",
        ),
    ] = None,
    commands: Annotated[
        str | None,
        typer.Option(
            "--commands",
            help="tcp://HOST:PORT of the run's command channel on loopback (default: the "
            "one the run announces in its telemetry, else 127.0.0.1:9872).",
        ),
    ] = None,
    results: Annotated[
        Path,
        typer.Option("--results", help="Folder the Results tab browses.", file_okay=False),
    ] = Path("."),
    show: Annotated[bool, typer.Option("--show/--no-show", help="Open a browser tab.")] = True,
    preset: PresetOption = None,
    config: ConfigOption = None,
) -> None:
    """Tune the loops, watch a live run and abort it, browse results: a local web app."""
    from headmotion.dashboard.tune import Tuner
    from headmotion.runtime.telemetry import parse_endpoint

    try:
        loopback = ipaddress.ip_address(address).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise UserError(
            f"--address {address}: the dashboard serves on loopback only (it can abort a run); "
            "reach it from another host through an SSH tunnel"
        )
    if not 0 <= port <= 65535:
        raise UserError(f"--port {port}: must be from 0 to 65535 (0: any free port)")
    if attach is not None:
        parse_endpoint("--attach", attach)
    if commands is not None:
        parse_endpoint("--commands", commands)
    if not results.is_dir():
        raise UserError(f"--results {results}: not a folder")
    tuner = Tuner(preset=preset, path=config)
    stderr.print("preparing the analysis and the simulator (compiled once, then cached)...")
    tuner.evaluate(tuner.defaults())  # loads the compiled kernel before the first page
    from headmotion.dashboard.app import serve

    chosen = port or free_tcp_port(address)
    try:
        server = serve(tuner, chosen, address, attach, commands, results.resolve(), show)
        server.start()
    except OSError as exc:
        raise UserError(
            f"--port {chosen} on {address}: cannot serve there ({exc.strerror})"
        ) from None
    url = f"http://{address}:{chosen}/"
    print(json.dumps({"event": "listening", "url": url, "port": chosen}), flush=True)
    stderr.print(f"headmotion dashboard on {url} (Ctrl-C to stop)")

    def stop(*_: Any) -> None:
        server.io_loop.add_callback_from_signal(server.io_loop.stop)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        server.io_loop.start()
    finally:
        server.hub.close()
        server.stop()
