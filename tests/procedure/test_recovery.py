"""Recovery before the incision: retract, wait off the membrane, re-arm and touch again.

The device controller is driven sample by sample with the stage of A2 without friction (P_m =
2000/(s(s + 500)) mm/V, stepped exactly per sample for a held command) and a force that rises
after the touch the way a membrane's does (quadratically: P_fn has relative degree one), fast
enough for the force to head past the trip level while the procedure settles.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import load_config, with_overrides
from headmotion.control.cascade import Mode
from headmotion.procedure import outcome, steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import ControllerArrays

TS = 0.001
NOISE_N = 0.001  # the sensor's white noise (A6), drawn from a fixed seed
NOISE = np.random.default_rng(1).normal(0.0, NOISE_N, 200000)
CURVATURE_N = 2e-5  # N per sample squared: 20 N/s^2, the force rate reaching ~3.6 N/s at 0.16 N


def names(c: ControllerArrays) -> tuple[str, str]:
    return (
        steps.STATE_NAMES[int(c.procedure_s[steps.STATE.step])],
        sup.MODE_NAMES[int(c.supervisor_s[sup.STATE.mode])],
    )


GAIN_MM_S_PER_V = 2000.0 / 500.0
LAG = math.exp(-500.0 * TS)  # the stage's velocity pole over one sample


def step(c: ControllerArrays, k: int, force: float, force_valid: bool = True) -> None:
    position, velocity = STAGE.get(id(c), (-1.5, 0.0))
    command = c.sample(position, force + NOISE[k], True, force_valid, TS, -0.3)
    # the velocity settles toward gain x command with the pole's lag; its integral moves x
    target = GAIN_MM_S_PER_V * command
    moved = target * TS + (velocity - target) * (1.0 - LAG) / 500.0
    STAGE[id(c)] = (position + moved, target + (velocity - target) * LAG)


STAGE: dict[int, tuple[float, float]] = {}


def trip_while_settling(c: ControllerArrays) -> int:
    """Self-test, approach, a touch whose force heads past the trip: returns the sample."""
    k = 0
    while names(c)[0] != "APPROACH":
        step(c, k, 0.0)
        k += 1
        assert k < 3000
    for _ in range(100):  # approach out of contact for 0.1 s
        step(c, k, 0.0)
        k += 1
    j = 0
    while names(c)[1] == "ARMED":
        step(c, k, CURVATURE_N * j * j)
        k += 1
        j += 1
        assert j < 400
    assert c.supervisor_s[sup.STATE.cause] == sup.ALARM.force_trip
    return j


def unload(c: ControllerArrays, j: int, samples: int, **kw: bool) -> list[tuple[str, str]]:
    """The force turns over smoothly and falls to zero, then stays there; the states seen."""
    peak_force = CURVATURE_N * j * j
    rate = 2.0 * CURVATURE_N * j
    seen = []
    for i in range(samples):
        force = max(peak_force + rate * i - 2.0 * CURVATURE_N * i * i, 0.0)
        step(c, 100000 + i, force, **kw)
        if not seen or seen[-1] != names(c):
            seen.append(names(c))
    return seen


@pytest.fixture()
def config():
    return load_config()


def test_a_force_trip_before_the_incision_re_touches(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    j = trip_while_settling(c)
    assert names(c) == ("FAILED", "RETRACT")
    assert c.procedure_s[steps.STATE.recovery] == steps.RECOVERY_PENDING
    assert not outcome.finished(c.state)  # the simulator and the runtime wait for it
    seen = unload(c, j, 2500)
    retract_target = float(c.supervisor_s[sup.STATE.retract_target])  # where it ended
    # the retract, recovery_wait_s off the membrane, the re-arm (IDLE), then a new start
    assert seen[:3] == [("FAILED", "RETRACT"), ("IDLE", "ARMED"), ("STANDOFF", "ARMED")]
    assert c.procedure_s[steps.STATE.recoveries] == 1
    # its standoff is initial_gap_mm behind where the retract left the membrane, ahead of
    # where the retract stopped
    standoff = retract_target + config.supervisor.retract_distance_mm
    standoff -= config.procedure.initial_gap_mm
    assert c.procedure_s[steps.STATE.standoff] == pytest.approx(standoff)
    assert c.procedure_s[steps.STATE.standoff] > retract_target


def test_the_wait_is_recovery_wait_s_off_the_membrane(config) -> None:
    waits = []
    for wait_s in (0.5, 1.0):
        tuned = with_overrides(config, {"procedure": {"recovery_wait_s": wait_s}})
        c = ControllerArrays.build(tuned, Mode.FORCE_DOB, -1.5)
        j = trip_while_settling(c)
        peak_force, rate = CURVATURE_N * j * j, 2.0 * CURVATURE_N * j
        waited = 0
        for i in range(3000):
            force = max(peak_force + rate * i - 2.0 * CURVATURE_N * i * i, 0.0)
            step(c, 100000 + i, force)
            if names(c)[1] == "ARMED":
                break
            waited += int(c.procedure_s[steps.STATE.recovery_waited] > 0)
        waits.append(waited)
    # samples off the membrane before the one that re-arms
    assert waits == [499, 999]


def test_no_re_entry_after_the_incision(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    k = 0
    while names(c)[0] != "APPROACH":
        step(c, k, 0.0)
        k += 1
    c.procedure_s[steps.STATE.incised] = 1.0  # as (c) would have left it
    j = trip_while_settling(c)
    assert c.procedure_s[steps.STATE.recovery] == steps.RECOVERY_DECLINED
    seen = unload(c, j, 2500)
    assert seen == [("FAILED", "RETRACT")]
    assert outcome.finished(c.state)


def test_attempts_are_bounded(config) -> None:
    none = with_overrides(config, {"procedure": {"max_recoveries": 0}})
    c = ControllerArrays.build(none, Mode.FORCE_DOB, -1.5)
    j = trip_while_settling(c)
    assert unload(c, j, 2500) == [("FAILED", "RETRACT")]
    assert outcome.finished(c.state)


def test_a_sensor_fault_on_top_rules_it_out(config) -> None:
    c = ControllerArrays.build(config, Mode.FORCE_DOB, -1.5)
    j = trip_while_settling(c)
    assert c.procedure_s[steps.STATE.recovery] == steps.RECOVERY_PENDING
    unload(c, j, 5, force_valid=False)  # force-lost: the force is unknown
    assert c.procedure_s[steps.STATE.recovery] == steps.RECOVERY_DECLINED
    # no recovery; and with the force unknown the finished retract ends in the controlled stop
    assert unload(c, j + 5, 2500) == [("FAILED", "RETRACT"), ("FAILED", "DISABLE")]
