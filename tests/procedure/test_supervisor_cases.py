"""Every case of issue 16's two tables, as a whole procedure scored by the true force.

Each software-bounded case must end with a true force of at most ``supervisor.force_limit_n``
(0.5 N) with the supervisor alone. Each hardware-class case must be bounded with its measure
fitted; without it, its breach is the residual risk docs/hazards.md writes down (measured
by the full campaign, with and without the measure).
The fault times are placed in the steps the issue names, from a fault-free baseline.
"""

from __future__ import annotations

import pytest

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.experiments.faults import MEASURES, with_measures
from headmotion.plant.faults import parse_fault
from headmotion.plant.head import parse_head_motion
from headmotion.procedure.outcome import state_spans
from headmotion.sim.procedure import ProcedureScenario, run_procedures, simulate_procedure

LIMIT = 0.5

# (name, head motion or None for the default, fault specs with {settle}, {myringotomy},
# {insertion}, {late} standing for times in those steps, measure needed or None)
CASES = [
    ("gain-0.45", None, ["gain@1:0.45"], "second-sensor"),
    ("gain-0.4", None, ["gain@1:0.4"], "second-sensor"),
    ("gain-0.4-in-contact", None, ["gain@{settle}:0.4"], None),
    ("drift-0.05-out-of-contact", None, ["drift@1:-0.05"], None),
    ("drift-0.2-out-of-contact", None, ["drift@1:-0.2"], None),
    ("drift-0.05-in-contact", None, ["drift@{settle}:-0.05"], "second-sensor"),
    ("drift-0.2-in-myringotomy", None, ["drift@{myringotomy}:-0.2"], "second-sensor"),
    ("stuck-noisy-myringotomy", None, ["stuck-noisy@{myringotomy}:5"], "second-sensor"),
    ("stuck-noisy-insertion", None, ["stuck-noisy@{insertion}:5"], "second-sensor"),
    ("stuck-noisy-approach", None, ["stuck-noisy@1:5"], "second-sensor"),
    ("stuck-noisy-late-insertion", None, ["stuck-noisy@{late}:5"], None),
    ("encoder-dropout-4-myringotomy", None, ["encoder-dropout@{myringotomy}:4"], None),
    ("encoder-dropout-4-insertion", None, ["encoder-dropout@{insertion}:4"], None),
    ("spike-12mN", None, ["spike@{myringotomy}:0.012"], None),
    ("spike-15mN", None, ["spike@{myringotomy}:0.015"], None),
    ("spike-19mN", None, ["spike@{insertion}:0.019"], None),
    ("encoder-scale", None, ["encoder-scale@{myringotomy}:1.1"], None),
    ("encoder-drift", None, ["encoder-drift@{myringotomy}:0.5"], None),
    ("noise-plus-2mN", None, ["noise@{myringotomy}:3"], None),
    ("stall-sine-0.1", "sine:0.1:1", ["stall@2.4:1"], None),
    ("stall-sine-0.2", "sine:0.2:1", ["stall@2.4:1"], "breakaway"),
    ("stall-and-startle", None, ["stall@{myringotomy}:1", "startle@{startle}:-1:0.2"], "breakaway"),
]


# one worker runs the batch once; 44 procedures and a cold compile of both procedure kernels
# took over 600 s at load 11 on 2 cores
pytestmark = [pytest.mark.xdist_group("issue-16-cases"), pytest.mark.timeout(1500)]


@pytest.fixture(scope="module")
def outcomes():
    config = load_config()
    motion = parse_head_motion(config.procedure.head_motion)
    spans = state_spans(*_events(simulate_procedure(config, Mode.FORCE_DOB, motion)))
    times = {
        "settle": spans["SETTLE"][0] + 0.05,
        "myringotomy": spans["MYRINGOTOMY"][0] + 0.1,
        "startle": spans["MYRINGOTOMY"][0] + 0.3,
        "insertion": spans["INSERTION"][0] + 0.05,
        "late": spans["INSERTION"][1] - 0.05,
    }
    fitted = {measure: with_measures(config, (measure,)) for measure in MEASURES}
    scenarios = []
    for _, head, specs, measure in CASES:
        run_motion = parse_head_motion(head) if head else motion
        for settings in (config, fitted[measure] if measure else config):
            faults = [
                parse_fault(spec.format(**{k: f"{v:.3f}" for k, v in times.items()}), settings)
                for spec in specs
            ]
            scenarios.append(ProcedureScenario.build(settings, Mode.FORCE_DOB, run_motion, faults))
    results = run_procedures(config, scenarios)
    return {name: (results[2 * i], results[2 * i + 1]) for i, (name, *_) in enumerate(CASES)}


def _events(result):
    return result.events, result.duration_s


@pytest.mark.parametrize(("name", "measure"), [(c[0], c[3]) for c in CASES])
def test_each_case_of_issue_16_is_bounded(outcomes, name, measure) -> None:
    bare, fitted = outcomes[name]
    if measure is None:  # software-bounded: the supervisor alone
        assert bare.max_true_force_n <= LIMIT, bare.reason
        assert bare.final_state in ("DONE", "HOLD", "RETRACT", "DISABLE")
        return
    # hardware class: bounded with its measure; without it, docs/hazards.md gives the
    # residual risk (bare.max_true_force_n, measured by the full campaign)
    assert fitted.max_true_force_n <= LIMIT, fitted.reason
