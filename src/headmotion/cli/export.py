"""``export-c``: the device controller as C99, and its check against the numba core."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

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
from headmotion.config import load_config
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
    if (out is None) == (verify is None):
        raise UserError("export-c: give either --out DIR (export) or --verify DIR (check)")
    modes = tuple(compensation_mode(m) for m in mode) if mode else None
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


def _verify(
    folder: Path,
    modes: tuple[object, ...] | None,
    duration_s: float,
    preset: str | None,
    config: Path | None,
    json_output: bool,
) -> None:
    from headmotion.codegen.export import CONFIG, HEADER, MANIFEST

    if not (folder / HEADER).is_file() or not (folder / MANIFEST).is_file():
        raise UserError(
            f"--verify {folder}: not an export folder (no {HEADER} or {MANIFEST}; "
            "write one with export-c --out)"
        )
    from headmotion.codegen.verify import TOLERANCE_V, compiler, verify
    from headmotion.control.cascade import Mode
    from headmotion.procedure import steps
    from headmotion.procedure import supervisor as sup

    compiler()  # one line and exit 2 before anything runs
    manifest = json.loads((folder / MANIFEST).read_text())
    exported = tuple(Mode.parse(label) for label in manifest["modes"])
    selected = tuple(m for m in exported if modes is None or m in modes)
    if not selected:
        raise UserError(
            f"--mode: not exported in {folder} (it holds {', '.join(manifest['modes'])})"
        )
    if config is None and preset is None:
        config = folder / CONFIG
    settings = load_config(preset=preset, path=config)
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
