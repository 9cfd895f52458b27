"""Reading a sweep spec, and checking it before any work starts.

The check builds one scenario of every mode with the runner's own builders
(:func:`~headmotion.sweep.chunk.build_one`), so a spec that would fail in a worker fails here,
in one line, before any chunk runs.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from headmotion.errors import UserError
from headmotion.sweep import metrics as catalogue
from headmotion.sweep.chunk import build_one
from headmotion.sweep.plan import Parameter, Scenario, SweepPlan
from headmotion.sweep.schema import CONFIG_ERROR, HEAD_MOTION, MODE, PHASE


def check_plan(plan: SweepPlan) -> None:
    """Check every parameter value against the config and the head-motion parser, and
    build one scenario for every mode, before any work starts.

    Parameters
    ----------
    plan
        The sweep.

    Raises
    ------
    UserError
        ``sweep spec ORIGIN: [grid] membrane.stiffness_ratio = -1.0: config: ...``.
    """

    def fail(p: Parameter, scenario: Scenario, message: str) -> UserError:
        # blame the parameter the config names, when it is another one of the spec's
        named = CONFIG_ERROR.match(message)
        culprit = plan.by_name.get(named.group(1)) if named else None
        if culprit is not None and culprit.name in scenario.values:
            p = culprit
        value = scenario.values.get(p.name, p.values[0] if p.values else None)
        return UserError(f"{plan.origin}: [{p.source}] {p.name} = {value!r}: {message}")

    # swept values first: a bad one shows in scenario 0 and would look like a fixed one's
    for p in sorted(plan.parameters, key=lambda q: not q.swept):
        for value in plan.candidates(p):
            if p.role == MODE:
                continue
            scenario = plan.scenario(0, {p.name: value})
            try:
                config = plan.config(scenario)
                if p.role in ("head", HEAD_MOTION) or p.name == PHASE:
                    from headmotion.plant.head import parse_head_motion

                    parse_head_motion(plan.head_motion_spec(scenario, config))
                if plan.kind == catalogue.PROCEDURE:
                    from headmotion.procedure.controller import check_procedure_config

                    check_procedure_config(config)
            except UserError as exc:
                raise fail(p, scenario, str(exc)) from None
    mode = plan.by_name.get(MODE)
    for value in plan.candidates(mode) if mode is not None else ["force+dob"]:
        scenario = plan.scenario(0, {MODE: value})
        try:
            build_one(plan, scenario)
        except UserError as exc:
            where = f"[{mode.source}] mode = {value!r}" if mode else "mode"
            raise UserError(f"{plan.origin}: {where}: {exc}") from None


def load_spec(path: str | Path, check: bool = True) -> SweepPlan:
    """Read, validate and (with ``check``) pre-flight a sweep spec file.

    Parameters
    ----------
    path
        The spec file.
    check
        Pre-flight it (:func:`check_plan`).

    Returns
    -------
    SweepPlan
        The plan.

    Raises
    ------
    UserError
        One line for an unreadable file, invalid TOML, or any problem of the spec.
    """
    path = Path(path)
    origin = f"sweep spec {path}"
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{origin}: cannot read it ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{origin}: not valid TOML: {exc}") from None
    plan = SweepPlan.from_dict(data, origin, path.parent)
    if check:
        check_plan(plan)
    return plan
