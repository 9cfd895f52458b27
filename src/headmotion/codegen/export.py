"""``headmotion export-c``: the device controller as C99 source, a Makefile and harnesses.

:func:`export_c` writes into one folder:

* ``headmotion_controller.h`` and ``.c``: the parameter and state structs (flat vectors of
  the declared layouts, every field's offset an enum constant), one parameter set per
  compensation mode filled from the config, ``hm_init`` and ``hm_step``; the C functions
  themselves come from :mod:`headmotion.codegen.translate`, over the same numba functions the
  simulator, the fault campaign and the runtime call;
* ``hm_replay.c`` (recorded inputs in, outputs out) and the ``Makefile``;
* ``headmotion_export.json``: what was exported (config, modes), for ``export-c --verify``.

Nothing is written until all of it has been generated, and the files are written to a
temporary name first, so a failed export leaves no half-written file.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from headmotion import layout
from headmotion.codegen.translate import HELPERS, Translator, c_double
from headmotion.config import Config, to_toml
from headmotion.control import cascade
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.procedure import controller, outcome, steps
from headmotion.procedure import supervisor as sup

HEADER = "headmotion_controller.h"
SOURCE = "headmotion_controller.c"
MANIFEST = "headmotion_export.json"
CONFIG = "config.toml"
HARNESSES = ("hm_replay.c", "hm_bench.c", "hm_rt.c", "hm_wire.c", "hm_wire.h")
EXPORTED_MODES = tuple(mode for mode in Mode if mode != Mode.NONE)
"""The modes with a parameter set: the device controller refuses ``none`` (it cannot hold a
contact force), as :meth:`ControllerArrays.build` does."""
AFFINE_TOLERANCE = 1e-12
"""How far (relative to the field's size) the rest state may lie from affine in the rest
position before the export refuses it (mm or the field's unit; float64 rounding is ~1e-16)."""


REQUESTS = ("REQUEST_NONE", "REQUEST_HOLD", "REQUEST_RETRACT", "REQUEST_REARM", "REQUEST_START")


class Output(NamedTuple):
    """One field of ``hm_outputs``: its C type and where it lies in the controller's state."""

    name: str
    ctype: str
    offset: int


def _cascade_offset(name: str) -> int:
    return int(getattr(cascade.STATE, name))


S, SS, PS, CS = (
    controller.STATE,
    controller.STATE.supervisor,
    controller.STATE.procedure,
    controller.STATE.cascade,
)
OUTPUTS = (
    Output("command", "double", S.command),  # V
    Output("cutter_target", "double", S.cutter_target),  # mm
    Output("enable", "int", S.enable),
    Output("accepted", "int", S.accepted),
    Output("alarms", "int64_t", S.alarms),  # bits raised this sample (HM_ALARM_*)
    Output("supervisor_mode", "int", SS + sup.STATE.mode),  # HM_MODE_ARMED, ...
    Output("latched", "int64_t", SS + sup.STATE.latched),
    Output("procedure_step", "int", PS + steps.STATE.step),  # HM_STEP_IDLE, ...
    Output("procedure_reason", "int", PS + steps.STATE.reason),
    Output("procedure_success", "int", PS + steps.STATE.success),
    Output("disturbance_estimate", "double", CS + _cascade_offset("disturbance_estimate")),
    Output("position_reference", "double", CS + _cascade_offset("position_reference")),
)
"""What ``hm_step`` reports; every field is read from the state the Python core writes."""


@dataclass(frozen=True)
class Export:
    """The generated files, by name, and what they hold."""

    files: dict[str, str]
    modes: tuple[Mode, ...]
    functions: int


def c_identifier(text: str) -> str:
    """An upper-case C identifier from a Python name or label (``force+dob`` -> FORCE_DOB)."""
    return "".join(ch if ch.isalnum() else "_" for ch in text).upper()


def _nested_layouts() -> dict[tuple[str, int], type]:
    """Declared layouts by (class name, size), to find the layout of a nested field."""
    return {(cls.__name__, size): cls for cls, (_, size) in layout.DECLARED.items()}


def layout_enums(root: type, prefix: str) -> list[str]:
    """An enum constant per field of ``root`` and of the layouts nested in it (absolute
    offsets), and a ``_SIZE`` for each field wider than one.

    A field is taken as a nested block when a declared layout named after it
    (``motion`` -> ``MotionParams`` beside ``CascadeParams``) has the field's size.
    """
    known = _nested_layouts()
    suffix = "Params" if root.__name__.endswith("Params") else "State"
    lines: list[str] = []

    def walk(cls: type, base: int, name: str) -> None:
        offsets: Any = layout.packed(cls)[0]
        sizes = cls._field_defaults  # type: ignore[attr-defined]
        for field_name in cls._fields:  # type: ignore[attr-defined]
            at = base + int(getattr(offsets, field_name))
            size = int(sizes[field_name])
            constant = f"{name}_{c_identifier(field_name)}"
            lines.append(f"    {constant} = {at},")
            nested = known.get((_camel(field_name) + suffix, size))
            if nested is not None and nested is not cls:
                walk(nested, at, constant)
            elif size != 1:
                lines.append(f"    {constant}_SIZE = {size},")

    walk(root, 0, prefix)
    return lines


def _camel(name: str) -> str:
    return "".join(part.title() for part in name.split("_"))


def rest_state(config: Config, mode: Mode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The controller's parameters, and its state at rest as ``initial + position * slope``.

    Parameters
    ----------
    config
        The configuration.
    mode
        The compensation mode.

    Returns
    -------
    params, initial, slope
        :class:`~headmotion.procedure.controller.ControllerParams`, and the rest state at
        position 0 and its change per mm.

    Raises
    ------
    UserError
        When the config is refused by the controller, or the rest state is not affine in
        the rest position (a field is then named).
    """
    zero = controller.ControllerArrays.build(config, mode, 0.0)
    one = controller.ControllerArrays.build(config, mode, 1.0)
    initial = zero.state.copy()
    slope = np.where(np.isfinite(initial), one.state - zero.state, 0.0)
    for position in (-7.25, 3.5):
        built = controller.ControllerArrays.build(config, mode, position).state
        affine = initial + position * slope
        scale = 1.0 + np.abs(built)
        off = np.abs(np.where(np.isfinite(built), built - affine, 0.0)) / scale
        bad = np.flatnonzero((off > AFFINE_TOLERANCE) | (np.isnan(built) != np.isnan(affine)))
        if bad.size:
            raise UserError(
                f"export-c: the rest state field {state_field_name(int(bad[0]))} is not affine "
                f"in the rest position ({built[bad[0]]!r} at {position} mm, "
                f"{affine[bad[0]]!r} by the line); hm_init cannot reproduce it"
            )
    return zero.params, initial, slope


def state_field_name(index: int) -> str:
    """The name of a controller state field by its offset (for messages)."""
    best = ("?", -1)
    for line in layout_enums(controller.ControllerState, "HM_S"):
        name, _, value = line.strip().rstrip(",").partition(" = ")
        if not name.endswith("_SIZE") and best[1] <= int(value) <= index:
            best = (name, int(value))
    return best[0]


def _array(values: np.ndarray) -> str:
    items = [c_double(float(v)) for v in values]
    rows = [", ".join(items[i : i + 4]) for i in range(0, len(items), 4)]
    return "{\n        " + ",\n        ".join(rows) + "\n    }"


def generate(config: Config, modes: tuple[Mode, ...] = EXPORTED_MODES) -> Export:
    """Generate the C sources of the device controller for ``modes``.

    Parameters
    ----------
    config
        The configuration the parameter sets are filled from.
    modes
        The compensation modes to export (each gets a parameter set).

    Returns
    -------
    Export
        The files' text, by name.

    Raises
    ------
    UserError
        When the config does not fit the controller, a mode is ``none``, or the Python
        core holds a construct the translator does not support (naming function and line).
    """
    translator = Translator()
    writer = translator.translate(controller.write_sample)
    sample = translator.translate(controller.controller_sample)
    finished = translator.translate(outcome.finished)
    contact = translator.translate(steps.in_contact_step)
    sets = {mode: rest_state(config, mode) for mode in modes}
    inputs = [(name, kind) for name, kind, _ in writer.signature.params[1:]]
    ctype = {"double": "double", "bool": "int", "int64_t": "int64_t"}
    h: list[str] = [
        "/* headmotion_controller.h: the device controller (cascade, supervisor, procedure)",
        "   GENERATED by `headmotion export-c` from the numba functions of the package; do not",
        "   edit: change the Python core and export again (docs/codegen.md). C99, no malloc, no",
        "   recursion, no global mutable state, fixed loop bounds. */",
        "#ifndef HEADMOTION_CONTROLLER_H",
        "#define HEADMOTION_CONTROLLER_H",
        "",
        "#include <stdint.h>",
        "",
        f"#define HM_N_PARAMS {controller.N_PARAMS}",
        f"#define HM_N_STATE {controller.N_STATE}",
        f"#define HM_N_MODES {len(modes)}",
        "",
        "/* where each field of the declared layouts lies (ControllerParams, ControllerState) */",
        "enum hm_param_offsets {",
        *layout_enums(controller.ControllerParams, "HM_P"),
        "};",
        "enum hm_state_offsets {",
        *layout_enums(controller.ControllerState, "HM_S"),
        "};",
        "",
        "/* compensation modes (HM_COMP_*), supervisor modes, procedure steps, requests, alarms */",
        "enum hm_codes {",
        *[f"    HM_COMP_{c_identifier(mode.label)} = {int(mode)}," for mode in Mode],
        *[f"    HM_MODE_{name} = {i}," for i, name in enumerate(sup.MODE_NAMES)],
        *[f"    HM_STEP_{name} = {i}," for i, name in enumerate(steps.STATE_NAMES)],
        *[f"    HM_REQUEST_{name[len('REQUEST_') :]} = {getattr(sup, name)}," for name in REQUESTS],
        "    HM_CODES_END = 0",
        "};",
        *[
            f"#define HM_ALARM_{c_identifier(name)} (INT64_C(1) << {i})"
            for i, name in enumerate(sup.ALARM_NAMES)
        ],
        "",
        "/* the parameter vector of one mode, with the state at rest: initial + position*slope */",
        "typedef struct {",
        "    double v[HM_N_PARAMS];",
        "    double initial[HM_N_STATE];",
        "    double initial_slope[HM_N_STATE]; /* per mm of the rest position */",
        "} hm_params;",
        "",
        "typedef struct {",
        "    double v[HM_N_STATE];",
        "} hm_state;",
        "",
        "/* one sample's readings, as controller.write_sample takes them */",
        "typedef struct {",
        *[f"    {ctype[kind]} {name};" for name, kind in inputs],
        "} hm_inputs;",
        "",
        "typedef struct {",
        *[f"    {out.ctype} {out.name};" for out in OUTPUTS],
        "} hm_outputs;",
        "",
        "/* X-macros of the fields, for harnesses that read and write them by name */",
        "#define HM_INPUT_FIELDS(X) "
        + " ".join(f"X({ctype[kind]}, {name})" for name, kind in inputs),
        "#define HM_OUTPUT_FIELDS(X) " + " ".join(f"X({o.ctype}, {o.name})" for o in OUTPUTS),
        "",
        "/* the runtime's settings from the config ([simulation], [runtime], [cutter]), for a",
        "   real-time loop such as hm_rt */",
        f"#define HM_RT_PERIOD_NS {round(config.simulation.control_period_s * 1e9)}",
        f"#define HM_RT_LATE_MARGIN {c_double(config.runtime.late_margin)}",
        f"#define HM_RT_ANSWER_TIMEOUT_S {c_double(config.runtime.answer_timeout_s)}",
        f"#define HM_RT_SILENCE_TIMEOUT_S {c_double(config.runtime.silence_timeout_s)}",
        f"#define HM_RT_END_TIMEOUT_S {c_double(config.runtime.end_timeout_s)}",
        f"#define HM_RT_PROCEDURE_TIMEOUT_S {c_double(config.procedure.timeout_s)}",
        f"#define HM_RT_CUTTER_IN_TUBE_MM {c_double(config.cutter.in_tube_mm)}",
        "",
        "/* the parameter set of a compensation mode (HM_COMP_*), or NULL if not exported */",
        "const hm_params *hm_params_for_mode(int mode);",
        "/* the controller at rest at `position` (mm), out of contact, before the start */",
        "void hm_init(const hm_params *p, hm_state *s, double position);",
        "/* one control period: the readings in, the command and the states out */",
        "void hm_step(const hm_params *p, hm_state *s, const hm_inputs *in, hm_outputs *out);",
        "/* the procedure has ended and the device is at rest (procedure.outcome.finished) */",
        "int hm_finished(const hm_state *s);",
        "/* a step with the tube on the membrane (procedure.steps.in_contact_step) */",
        "int hm_in_contact_step(int step);",
        "",
        "#endif",
        "",
    ]
    c: list[str] = [
        "/* headmotion_controller.c: GENERATED by `headmotion export-c`; do not edit. */",
        f'#include "{HEADER}"',
        "",
        "#include <math.h>",
        "#include <stdbool.h>",
        "#include <stddef.h>",
        "",
        HELPERS,
    ]
    c += [t.code + "\n" for t in translator.order]
    for mode, (params, initial, slope) in sets.items():
        c += [
            f"/* {mode.label} */",
            f"static const hm_params hm_params_{c_identifier(mode.label).lower()} = {{",
            f"    {_array(params)},",
            f"    {_array(initial)},",
            f"    {_array(slope)}",
            "};",
            "",
        ]
    c += [
        "const hm_params *hm_params_for_mode(int mode)",
        "{",
        "    switch (mode) {",
        *[
            f"    case {int(mode)}:\n        return &hm_params_{c_identifier(mode.label).lower()};"
            for mode in sets
        ],
        "    default:",
        "        return NULL;",
        "    }",
        "}",
        "",
        "void hm_init(const hm_params *p, hm_state *s, double position)",
        "{",
        "    int i;",
        "    for (i = 0; i < HM_N_STATE; ++i) {",
        "        s->v[i] = p->initial[i] + position * p->initial_slope[i];",
        "    }",
        "}",
        "",
        "void hm_step(const hm_params *p, hm_state *s, const hm_inputs *in, hm_outputs *out)",
        "{",
        f"    {writer.signature.name}(s->v, "
        + ", ".join(
            f"in->{name} != 0" if kind == "bool" else f"in->{name}" for name, kind in inputs
        )
        + ");",
        f"    (void){sample.signature.name}(p->v, s->v);",
        *[f"    out->{o.name} = ({o.ctype})s->v[{o.offset}];" for o in OUTPUTS],
        "}",
        "",
        "int hm_finished(const hm_state *s)",
        "{",
        f"    return {finished.signature.name}(s->v) ? 1 : 0;",
        "}",
        "",
        "int hm_in_contact_step(int step)",
        "{",
        f"    return {contact.signature.name}(step) ? 1 : 0;",
        "}",
        "",
    ]
    files = {HEADER: "\n".join(h), SOURCE: "\n".join(c)}
    package = resources.files("headmotion.codegen") / "csrc"
    for name in (*HARNESSES, "Makefile"):
        files[name] = (package / name).read_text()
    return Export(files, tuple(modes), len(translator.order))


def write_export(export: Export, out: Path, config: Config) -> list[Path]:
    """Write the files of ``export`` (and its manifest) into ``out``, all or none.

    Parameters
    ----------
    export
        The generated files.
    out
        The folder (created if missing).
    config
        The configuration exported (kept beside the sources, for ``--verify``).

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    UserError
        When the folder cannot be created or written.
    """
    files = dict(export.files)
    manifest: dict[str, Any] = {"modes": [mode.label for mode in export.modes]}
    files[MANIFEST] = json.dumps(manifest, indent=1) + "\n"
    files[CONFIG] = to_toml(config)
    try:
        out.mkdir(parents=True, exist_ok=True)
        staged = []
        for name, text in files.items():
            temporary = out / f".{name}.partial"
            temporary.write_text(text)
            staged.append((temporary, out / name))
    except OSError as error:
        for temporary in out.glob(".*.partial") if out.is_dir() else []:
            temporary.unlink(missing_ok=True)
        raise UserError(f"--out {out}: cannot write there ({error.strerror})") from None
    for temporary, final in staged:
        os.replace(temporary, final)
    return [final for _, final in staged]
