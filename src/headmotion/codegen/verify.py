"""``headmotion export-c --verify``: the exported C against the numba core, on the same inputs.

For every exported mode, :func:`record` runs the simulated rig (the one plant step, with its
faults) against the numba device controller and keeps, sample by sample, the controller's
inputs (:class:`InputRow`: what ``write_sample`` got) and its outputs (the fields of
``hm_outputs``). The inputs go to ``hm_replay`` as CSV; its outputs and its final state are
compared with the numba core's, field by field. Both start from the same rest state
(``initial + position * slope``, as ``hm_init`` computes it).

The conditions (:func:`scenarios`), per mode:

* ``procedure``: a whole procedure, (a) to (e), on the config's head motion;
* ``faults-1`` and ``faults-2``: every fault kind of :mod:`headmotion.plant.faults`, five per
  run (a rig holds ``MAX_FAULTS``), one every ``duration / 6`` s, each followed by a re-arm
  request, so the procedure starts again and the next fault finds it in another step; the
  second run also asks for HOLD and RETRACT once.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from headmotion.codegen.export import OUTPUTS, rest_state
from headmotion.compiled import compiled_loop
from headmotion.config import FAULT_KINDS, Config
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.layout import field_names, packed
from headmotion.plant import faults
from headmotion.plant.faults import parse_fault
from headmotion.plant.head import parse_head_motion
from headmotion.plant.noise import stream_key
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import STATE as CONTROLLER
from headmotion.procedure.controller import controller_sample, write_sample
from headmotion.sim import plant
from headmotion.sim.plant import plant_advance, plant_sense
from headmotion.sim.procedure import ProcedureArrays, ProcedureScenario


class InputRow(NamedTuple):
    """One sample's controller inputs, as ``write_sample`` takes them: field sizes."""

    position: int = 1
    force: int = 1
    position_valid: int = 1
    force_valid: int = 1
    period: int = 1
    cutter: int = 1
    request: int = 1


INPUT, N_INPUT = packed(InputRow)
INPUT_COLUMNS = field_names(InputRow)
OUTPUT_AT = np.array([out.offset for out in OUTPUTS], dtype=np.int64)
OUTPUT_COLUMNS = tuple(out.name for out in OUTPUTS)
TOLERANCE_V = 1e-12
"""The issue's bound on a command's difference, V; with -ffp-contract=off it is 0."""


@compiled_loop
def record(
    arrays: ProcedureArrays,
    requests: NDArray[np.float64],
    output_at: NDArray[np.int64],
    inputs: NDArray[np.float64],
    outputs: NDArray[np.float64],
) -> int:
    """Run the rig and the numba controller; keep each sample's inputs and outputs.

    The loop is the procedure kernel's sensing and timing (``sim.procedure.run_procedure``):
    a late sample is skipped until it arrives, and its period counts the periods since the
    last one.

    Parameters
    ----------
    arrays
        The procedure's bundle (controller and plant vectors, head samples, seed).
    requests
        An operator request per control step (``supervisor.REQUEST_*``).
    output_at
        Where each output lies in the controller's state.
    inputs, outputs
        One row per sample, written: :class:`InputRow`, and the outputs.

    Returns
    -------
    int
        The samples recorded.
    """
    cp = arrays.controller_p
    cs = arrays.controller_s
    plant_p = arrays.plant_p
    plant_s = arrays.plant_s
    head_samples = arrays.head_samples
    key = stream_key(arrays.seed)
    ts = plant_p[plant.PARAMS.control_period]
    faults_at = plant.PARAMS.faults
    command = 0.0
    skip_until = 0
    last_sample = -1
    rows = 0
    for k in range(requests.shape[0]):
        _, _, reading, force_valid, measured_position = plant_sense(
            plant_p, plant_s, head_samples, key, k, True
        )
        late = faults.late_steps(plant_p, k, ts, faults_at)
        if late > 0 and k >= skip_until:
            skip_until = k + late
        if k >= skip_until and rows < inputs.shape[0]:
            period = (k - last_sample) * ts
            last_sample = k
            request = int(requests[k])
            cutter = plant_s[plant.CUTTER]
            write_sample(cs, measured_position, reading, True, force_valid, period, cutter, request)
            command = controller_sample(cp, cs)
            inputs[rows, INPUT.position] = measured_position
            inputs[rows, INPUT.force] = reading
            inputs[rows, INPUT.position_valid] = 1.0
            inputs[rows, INPUT.force_valid] = 1.0 if force_valid else 0.0
            inputs[rows, INPUT.period] = period
            inputs[rows, INPUT.cutter] = cutter
            inputs[rows, INPUT.request] = request
            for j in range(output_at.shape[0]):
                outputs[rows, j] = cs[output_at[j]]
            rows += 1
        applied = command if cs[CONTROLLER.enable] != 0.0 else 0.0
        plant_advance(
            plant_p, plant_s, head_samples, applied, cs[CONTROLLER.cutter_target], k, True
        )
    return rows


@dataclass(frozen=True)
class Scenario:
    """One condition of the check: faults and operator requests over a duration."""

    name: str
    faults: tuple[str, ...]
    requests: tuple[tuple[float, int], ...]  # (time s, supervisor.REQUEST_*)


FAULTS_PER_RUN = 5
"""Fault kinds per run: each at its own sixth of the run, so every kind fits in any duration."""


def scenarios(duration_s: float) -> list[Scenario]:
    """The conditions of the check (see the module's docstring).

    Parameters
    ----------
    duration_s
        The length of each run, s.

    Returns
    -------
    list of Scenario
        The whole procedure, then the fault runs.
    """
    every = duration_s / 6.0
    runs = [Scenario("procedure", (), ())]
    kinds = list(FAULT_KINDS)
    groups = [kinds[at : at + FAULTS_PER_RUN] for at in range(0, len(kinds), FAULTS_PER_RUN)]
    for number, group in enumerate(groups, start=1):
        times = [every * (i + 0.6) for i in range(len(group))]
        specs = tuple(f"{kind}@{t:.3f}" for kind, t in zip(group, times, strict=True))
        requests = [(t + 0.3 * every, sup.REQUEST_REARM) for t in times]
        if number == 2:
            requests += [(every * 0.3, sup.REQUEST_HOLD), (every * 0.35, sup.REQUEST_REARM)]
            requests += [(every * 5.5, sup.REQUEST_RETRACT), (every * 5.8, sup.REQUEST_REARM)]
        runs.append(Scenario(f"faults-{number}", specs, tuple(sorted(requests))))
    return runs


@dataclass
class Recording:
    """The numba core's run of one scenario: inputs, outputs, final state, rest position."""

    inputs: NDArray[np.float64]
    outputs: NDArray[np.float64]
    state: NDArray[np.float64]
    position: float


def record_scenario(config: Config, mode: Mode, scenario: Scenario, duration_s: float) -> Recording:
    """Run one scenario on the numba core from the rest state ``hm_init`` computes.

    Parameters
    ----------
    config
        The configuration.
    mode
        The compensation mode.
    scenario
        The faults and requests.
    duration_s
        The run's length, s.

    Returns
    -------
    Recording
        What the controller got and gave.
    """
    fault_list = [parse_fault(spec, config, duration_s) for spec in scenario.faults]
    motion = parse_head_motion(config.procedure.head_motion)
    built = ProcedureScenario.build(config, mode, motion, fault_list)
    arrays = built.arrays
    position = plant.encoder_reading(arrays.plant_p, arrays.plant_s)
    _, initial, slope = rest_state(config, mode)
    arrays.controller_s[:] = initial + position * slope
    ts = config.simulation.control_period_s
    steps = round(duration_s / ts)
    requests = np.zeros(steps)
    for time_s, request in scenario.requests:
        k = round(time_s / ts)
        if 0 <= k < steps:
            requests[k] = request
    inputs = np.zeros((steps, N_INPUT))
    outputs = np.zeros((steps, len(OUTPUTS)))
    rows = record(arrays, requests, OUTPUT_AT, inputs, outputs)
    return Recording(inputs[:rows], outputs[:rows], arrays.controller_s.copy(), position)


def write_inputs(path: Path, inputs: NDArray[np.float64]) -> None:
    """Write recorded inputs as ``hm_replay`` reads them (17 significant digits).

    Parameters
    ----------
    path
        The CSV file.
    inputs
        Rows of :class:`InputRow`.
    """
    np.savetxt(
        path, inputs, delimiter=",", fmt="%.17g", header=",".join(INPUT_COLUMNS), comments=""
    )


def compiler() -> str:
    """The C compiler ``make`` will use (``$CC``, else ``cc``), checked to exist.

    Returns
    -------
    str
        Its path.

    Raises
    ------
    UserError
        When neither it nor ``make`` is installed.
    """
    name = os.environ.get("CC", "cc")
    found = shutil.which(name)
    if found is None:
        raise UserError(
            f"export-c --verify: no C compiler: {name!r} is not on PATH "
            "(install gcc, or set CC to a C99 compiler)"
        )
    if shutil.which("make") is None:
        raise UserError("export-c --verify: 'make' is not on PATH (install make)")
    return found


def build(folder: Path) -> None:
    """Build ``hm_replay`` in an export folder with its Makefile (:func:`make`)."""
    make(folder, "hm_replay")


def make(folder: Path, target: str) -> None:
    """Build a target of an export folder's Makefile.

    Parameters
    ----------
    folder
        The export folder.
    target
        The Makefile's target.

    Raises
    ------
    UserError
        When the compiler is missing or the build fails (its first error line).
    """
    cc = compiler()
    result = subprocess.run(
        ["make", "-s", "-C", str(folder), f"CC={cc}", target],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        lines = (result.stderr or result.stdout).strip().splitlines() or ["(no output)"]
        error = next((line for line in lines if "error" in line), lines[0])
        raise UserError(f"export-c --verify: building {folder} failed: {error}")


@dataclass
class Comparison:
    """One scenario's numba and C outputs, compared."""

    mode: Mode
    scenario: str
    samples: int
    command_difference: float  # largest |C - numba|, V
    state_difference: float  # largest |C - numba| over the final state vector
    mismatched: dict[str, int]  # integer outputs (modes, steps, alarms): samples that differ
    steps_visited: tuple[int, ...]  # procedure steps the run went through
    modes_visited: tuple[int, ...]  # supervisor modes
    alarms_raised: int  # every alarm bit raised in the run

    @property
    def equal(self) -> bool:
        """Commands within :data:`TOLERANCE_V` and every discrete output identical."""
        return self.command_difference <= TOLERANCE_V and not any(self.mismatched.values())


def _difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    both_nan = np.isnan(a) & np.isnan(b)
    with np.errstate(invalid="ignore"):
        diff = np.where(both_nan, 0.0, np.abs(a - b))
    diff = np.where(np.isnan(diff), math.inf, diff)
    return float(diff.max()) if diff.size else 0.0


def replay(folder: Path, mode: Mode, recording: Recording, work: Path, name: str) -> Comparison:
    """Run ``hm_replay`` on a recording and compare it with the numba core's outputs.

    Parameters
    ----------
    folder
        The export folder, built.
    mode
        The compensation mode.
    recording
        The numba core's run.
    work
        Where the CSV files go.
    name
        The scenario's name.

    Returns
    -------
    Comparison
        The differences.

    Raises
    ------
    UserError
        When ``hm_replay`` fails.
    """
    stem = f"{mode.label.replace('+', '_')}-{name}"
    inputs_path = work / f"{stem}-inputs.csv"
    out_path = work / f"{stem}-c.csv"
    state_path = work / f"{stem}-c-state.txt"
    write_inputs(inputs_path, recording.inputs)
    result = subprocess.run(
        [
            str(folder / "hm_replay"),
            str(inputs_path),
            str(out_path),
            "--mode",
            str(int(mode)),
            "--position",
            repr(recording.position),
            "--state",
            str(state_path),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        raise UserError(f"export-c --verify: hm_replay failed: {result.stderr.strip()}")
    c_out = np.loadtxt(out_path, delimiter=",", skiprows=1, ndmin=2)
    c_state = np.loadtxt(state_path)
    numba = recording.outputs
    if c_out.shape != numba.shape:
        raise UserError(
            f"export-c --verify: hm_replay wrote {c_out.shape[0]} rows for {numba.shape[0]} inputs"
        )
    columns = {name: i for i, name in enumerate(OUTPUT_COLUMNS)}
    mismatched = {
        out.name: int(np.count_nonzero(c_out[:, columns[out.name]] != numba[:, columns[out.name]]))
        for out in OUTPUTS
        if out.ctype != "double"
    }
    return Comparison(
        mode=mode,
        scenario=name,
        samples=numba.shape[0],
        command_difference=_difference(c_out[:, columns["command"]], numba[:, columns["command"]]),
        state_difference=_difference(c_state, recording.state),
        mismatched=mismatched,
        steps_visited=tuple(int(v) for v in np.unique(numba[:, columns["procedure_step"]])),
        modes_visited=tuple(int(v) for v in np.unique(numba[:, columns["supervisor_mode"]])),
        alarms_raised=int(np.bitwise_or.reduce(numba[:, columns["alarms"]].astype(np.int64))),
    )


def verify(
    folder: Path,
    config: Config,
    modes: tuple[Mode, ...],
    duration_s: float,
    progress: Callable[[Comparison], None] | None = None,
) -> list[Comparison]:
    """Build the export in ``folder`` and compare it with the numba core on every scenario.

    Parameters
    ----------
    folder
        An export folder (``headmotion export-c --out``).
    config
        The configuration it was exported from.
    modes
        The modes to check.
    duration_s
        The length of each run, s.
    progress
        Called with each comparison as it is done.

    Returns
    -------
    list of Comparison
        One per mode and scenario.

    Raises
    ------
    UserError
        When the compiler is missing, the build or a replay fails.
    """
    build(folder)
    work = folder / "verify"
    try:
        work.mkdir(exist_ok=True)
    except OSError as error:
        raise UserError(f"export-c --verify: cannot write {work} ({error.strerror})") from None
    results = []
    for mode in modes:
        for scenario in scenarios(duration_s):
            recording = record_scenario(config, mode, scenario, duration_s)
            comparison = replay(folder, mode, recording, work, scenario.name)
            results.append(comparison)
            if progress is not None:
                progress(comparison)
    return results
