"""``export-c``: the device controller as C99, and its check against the numba core."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from headmotion.cli.app import (
    SECONDS,
    ConfigOption,
    JsonOption,
    PresetOption,
    app,
    positive_number,
    stdout_console,
    working,
)
from headmotion.cli.procedure import PROCEDURE_MODES, compensation_mode
from headmotion.config import Config, load_config
from headmotion.errors import UserError


@app.command("export-c")
def export_c(
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Folder for the C sources and the Makefile.", file_okay=False),
    ] = None,
    mode: Annotated[
        list[str] | None,
        typer.Option(
            "--mode",
            help="Export only this mode's parameter set, repeatable (default: every mode: "
            + ", ".join(PROCEDURE_MODES)
            + ").",
        ),
    ] = None,
    verify: Annotated[
        Path | None,
        typer.Option(
            "--verify",
            help="Build an exported folder and compare its hm_replay with the numba core on "
            "the same inputs (faults, a whole procedure); print the largest difference.",
            file_okay=False,
        ),
    ] = None,
    report: Annotated[
        Path | None,
        typer.Option(
            "--report",
            help="Build an exported folder with gcc's stack usage and print, per mode, the "
            "stack and the worst-case operation count of one hm_step.",
            file_okay=False,
        ),
    ] = None,
    duration: Annotated[
        str,
        typer.Option(
            "--duration", metavar=SECONDS, help="--verify: length of each run, s (default 60)."
        ),
    ] = "60",
    preset: PresetOption = None,
    config: ConfigOption = None,
    json_output: JsonOption = False,
) -> None:
    """Write the controller (cascade, supervisor, procedure) as C99 source, or --verify it."""
    if sum(x is not None for x in (out, verify, report)) != 1:
        raise UserError(
            "export-c: give one of --out DIR (export), --verify DIR (check) or --report DIR"
        )
    modes = tuple(compensation_mode(m) for m in mode) if mode else None
    if report is not None:
        _report(report, modes, preset, config, json_output)
        return
    if verify is not None:
        _verify(verify, modes, positive_number("--duration", duration), preset, config, json_output)
        return
    assert out is not None
    with working("generating C…"):
        from headmotion.codegen.export import EXPORTED_MODES, generate, write_export

        settings = load_config(preset=preset, path=config)
        export = generate(settings, modes or EXPORTED_MODES)
        paths = write_export(export, out, settings)
    if json_output:
        typer.echo(json.dumps({"files": [str(p) for p in paths], "modes": len(export.modes)}))
        return
    console = stdout_console()
    console.print(
        f"wrote {len(paths)} files to {out} ({export.functions} C functions from the numba "
        f"core; modes: {', '.join(m.label for m in export.modes)}); build with: make -C {out}"
    )


def _exported(folder: Path, modes: tuple[object, ...] | None) -> tuple[Any, ...]:
    """The modes exported in ``folder`` (those of ``modes``, if given)."""
    from headmotion.codegen.export import HEADER, MANIFEST
    from headmotion.control.cascade import Mode

    if not (folder / HEADER).is_file() or not (folder / MANIFEST).is_file():
        raise UserError(
            f"{folder}: not an export folder (no {HEADER} or {MANIFEST}; "
            "write one with export-c --out)"
        )
    manifest = json.loads((folder / MANIFEST).read_text())
    exported = tuple(Mode.parse(label) for label in manifest["modes"])
    selected = tuple(m for m in exported if modes is None or m in modes)
    if not selected:
        raise UserError(
            f"--mode: not exported in {folder} (it holds {', '.join(manifest['modes'])})"
        )
    return selected


def _settings(folder: Path, preset: str | None, config: Path | None) -> Config:
    from headmotion.codegen.export import CONFIG

    if config is None and preset is None:
        config = folder / CONFIG
    return load_config(preset=preset, path=config)


def _report(
    folder: Path,
    modes: tuple[object, ...] | None,
    preset: str | None,
    config: Path | None,
    json_output: bool,
) -> None:
    from headmotion.codegen.cost import stack_use, worst_case_operations
    from headmotion.codegen.export import rest_state
    from headmotion.codegen.verify import make
    from headmotion.procedure.controller import controller_sample

    selected = _exported(folder, modes)
    settings = _settings(folder, preset, config)
    make(folder, "stack-usage")
    stack = stack_use(folder / "headmotion_controller.ci")
    rows = []
    for m in selected:
        params, _, _ = rest_state(settings, m)
        cost = worst_case_operations(controller_sample, params)
        rows.append(
            {"mode": m.label, "stack_bytes": stack.bytes, **cost.__dict__, "total": cost.total}
        )
    if json_output:
        typer.echo(json.dumps({"modes": rows, "stack_path": stack.path, "libm": stack.libm}))
        return
    console = stdout_console()
    console.print(
        f"stack of hm_step: {stack.bytes} bytes (deepest path {' -> '.join(stack.path)}; "
        f"plus libm's own: {', '.join(stack.libm)}); the same code runs every mode"
    )
    console.print("worst-case operations of one hm_step (an upper bound over all inputs):")
    for row in rows:
        console.print(
            f"  {row['mode']:22s} {row['total']:5d}: arithmetic {row['arithmetic']}, "
            f"comparisons {row['comparisons']}, libm calls {row['libm']}, "
            f"loads {row['loads']}, stores {row['stores']}"
        )


def _verify(
    folder: Path,
    modes: tuple[object, ...] | None,
    duration_s: float,
    preset: str | None,
    config: Path | None,
    json_output: bool,
) -> None:
    from headmotion.codegen.verify import TOLERANCE_V, compiler, verify
    from headmotion.procedure import steps
    from headmotion.procedure import supervisor as sup

    compiler()  # one line and exit 2 before anything runs
    selected = _exported(folder, modes)
    settings = _settings(folder, preset, config)
    console = stdout_console()

    def show(c: object) -> None:
        if not json_output:
            from headmotion.codegen.verify import Comparison

            assert isinstance(c, Comparison)
            flags = ", ".join(f"{k} {v}" for k, v in c.mismatched.items() if v) or "identical"
            console.print(
                f"{c.mode.label:22s} {c.scenario:10s} {c.samples:7d} samples: "
                f"largest |dU| {c.command_difference:.3g} V, final state {c.state_difference:.3g}; "
                f"modes, steps, alarms: {flags}"
            )
            console.print(
                "    visited: "
                + " ".join(sup.MODE_NAMES[m] for m in c.modes_visited)
                + "; "
                + " ".join(steps.STATE_NAMES[s] for s in c.steps_visited)
                + "; alarms "
                + " ".join(sup.alarm_names(c.alarms_raised))
            )

    with working("running the numba core and hm_replay…"):
        results = verify(folder, settings, selected, duration_s, show)
    largest = max(r.command_difference for r in results)
    equal = all(r.equal for r in results)
    if json_output:
        typer.echo(
            json.dumps(
                {
                    "largest_command_difference_v": largest,
                    "largest_state_difference": max(r.state_difference for r in results),
                    "equal": equal,
                    "runs": [
                        {
                            "mode": r.mode.label,
                            "scenario": r.scenario,
                            "samples": r.samples,
                            "command_difference_v": r.command_difference,
                            "state_difference": r.state_difference,
                            "mismatched": r.mismatched,
                        }
                        for r in results
                    ],
                }
            )
        )
    else:
        verdict = "EQUAL" if equal else "DIFFERENT"
        console.print(
            f"{verdict}: largest command difference {largest:.3g} V over {len(results)} runs "
            f"(bound {TOLERANCE_V:g} V; supervisor modes, procedure steps and alarms compared "
            "sample by sample)"
        )
    if not equal:
        raise typer.Exit(1)


def run_c_engine(
    settings: Config,
    mode: Any,
    device: str,
    hold_force: bool,
    seconds: float | None,
    key_file: Path | None,
    realtime: bool,
    json_output: bool,
) -> None:
    """``headmotion run --engine c``: export the controller, build ``hm_rt``, run it against
    ``device`` and supervise it; the verdict from its final state, by the same outcome
    function as the Python loop's.

    Raises
    ------
    UserError
        When no compiler is installed, the build fails, or ``hm_rt`` stops with an error (its
        one line).
    """
    import subprocess
    import tempfile

    import numpy as np

    from headmotion.codegen.export import generate, write_export
    from headmotion.codegen.verify import make
    from headmotion.procedure import outcome
    from headmotion.procedure import supervisor as sup

    with tempfile.TemporaryDirectory(prefix="hm-rt-") as folder:
        out = Path(folder)
        with working("exporting the controller to C and building hm_rt…"):
            write_export(generate(settings, (mode,)), out, settings)
            make(out, "hm_rt")
        command = [str(out / "hm_rt"), "--device", device, "--mode", str(int(mode))]
        command += ["--state", str(out / "state.txt")]
        if hold_force:
            command.append("--hold-force")
        if seconds is not None:
            command += ["--duration", f"{seconds:g}"]
        if key_file is not None:
            command += ["--key-file", str(key_file)]
        if realtime:
            command.append("--realtime")
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            printed, errors = process.communicate()
        except KeyboardInterrupt:  # hm_rt gets the SIGINT too; wait for its report
            printed, errors = process.communicate()
        if process.returncode != 0:
            lines = errors.strip().splitlines() or [f"hm_rt exited with {process.returncode}"]
            raise UserError(lines[-1])
        result = json.loads(printed)
        verdict = outcome.device_verdict(np.loadtxt(out / "state.txt"), hold_force)
    result.update(final_state=verdict.final_state, success=verdict.success, reason=verdict.reason)
    for event in result["events"]:
        event["alarm"] = ",".join(sup.alarm_names(event.pop("new_alarms")))
    if json_output:
        typer.echo(json.dumps(result))
        return
    console = stdout_console()
    rt = result["realtime"]
    jitter = result["jitter_us"]
    console.print(f"Engine c (hm_rt). Realtime: {rt['scheduler']}; {rt['memory_lock']}.")
    console.print(
        f"{result['samples']} samples, {result['missed']} missed, {result['overruns']} overruns; "
        f"period jitter p50 {jitter['p50']} µs, p99 {jitter['p99']} µs, max {jitter['max']} µs"
    )
    console.print(
        "Packets: " + ", ".join(f"{name} {value}" for name, value in result["packets"].items())
    )
    tag = "[green]SUCCESS[/green]" if verdict.success else "[red]FAILED[/red]"
    console.print(f"{tag}: {verdict.reason}. Final state {verdict.final_state}.")
