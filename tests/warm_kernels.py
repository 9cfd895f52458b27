"""Compile the big kernels once, in parallel, before the tests run on a cold numba cache.

On a cold cache every test process that first calls a kernel compiles it, and with one
pytest-xdist worker per core two workers (and the commands the tests start) often compile the
same kernel at the same time: minutes of duplicated work on a 2-core machine. ``tests/
conftest.py`` runs each cold group below in its own process, one per group in parallel, before
the workers start; they then load the kernels from the cache. Nothing is timed or asserted
here: a group that fails to compile leaves its kernels to the tests, which then report it.

Run one group: ``python -m tests.warm_kernels procedure`` (from the repository's root).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any


def dispatchers(group: str) -> list[Any]:
    """The kernels ``group`` compiles (what :func:`cold_groups` checks)."""
    if group == "procedure":
        from headmotion.procedure.controller import controller_sample
        from headmotion.sim.plant import plant_period
        from headmotion.sim.procedure import run_procedure

        return [run_procedure, controller_sample, plant_period]
    if group == "codegen":
        from headmotion.codegen.verify import record

        return [record]
    from headmotion.sim.kernel import run_batch, run_scenario
    from headmotion.sim.procedure import run_procedure_batch

    return [run_procedure_batch, run_scenario, run_batch]


GROUPS = ("procedure", "batch", "codegen")
"""The procedure and batch groups take about the same compile time (2-3 minutes each, cold, on
2 cores); the C export's check loop (``codegen.verify.record``, the controller and the rig
inlined again) about half that, and two of its tests in two workers used to compile it at
once."""


def cold_groups() -> list[str]:
    """The groups with a kernel that is not in the cache."""
    from headmotion.cli.app import kernels_cached

    return [group for group in GROUPS if not kernels_cached(dispatchers(group))]


def warm(group: str) -> None:
    """Call each kernel of ``group`` once, on a small input, as the tests do."""
    from headmotion.config import load_config
    from headmotion.control.cascade import Mode
    from headmotion.plant.head import parse_head_motion, sine

    config = load_config()
    motion = parse_head_motion(config.procedure.head_motion)
    if group == "procedure":
        from headmotion.runtime.devicesim import SimDevice
        from headmotion.runtime.loop import warm_up
        from headmotion.sim.procedure import simulate_procedure

        simulate_procedure(config, Mode.FORCE_DOB, motion)
        warm_up(config, Mode.FORCE_DOB)  # the controller's sample and the wire codec
        device = SimDevice(config, motion)
        device.open()
        device.read(0)  # the rig's period
        return
    if group == "codegen":
        from headmotion.codegen.verify import record_scenario, scenarios

        record_scenario(config, Mode.FORCE_DOB, scenarios(0.1)[0], 0.1)
        return
    from headmotion.cli import main
    from headmotion.sim.procedure import ProcedureScenario, run_procedures
    from headmotion.sim.scenario import simulate
    from tests.sweep.specs import SIMULATION, write

    run_procedures(config, [ProcedureScenario.build(config, Mode.FORCE_DOB, motion)])
    simulate(config, Mode.FORCE_DOB, sine(0.1, 1.0), duration_s=0.1)
    with tempfile.TemporaryDirectory() as folder:
        spec = write(Path(folder), SIMULATION)
        try:
            main(["sweep", str(spec), "--out", str(Path(folder) / "out")])  # the batch kernel
        except SystemExit as exc:
            if exc.code:
                raise


if __name__ == "__main__":
    warm(sys.argv[1])
