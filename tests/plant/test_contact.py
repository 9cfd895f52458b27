"""The membrane contact: linear P_f against python-control, one-sided behaviour by injection."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.plant.contact import (
    STATE,
    MembraneModel,
    contact_force,
    contact_period,
    membrane_load,
)

H = 1e-4
SUBSTEPS = 10
NUM, DEN = (24.27 * 0.8, 35.87 * 0.8), (1.0, 7.683, 19.0)


def drive(model: MembraneModel, loads: np.ndarray, initial: float = 0.0) -> np.ndarray:
    """Force at the start of every control period, with one load per sub-step."""
    p = model.params()
    state = model.initial_state(initial)
    periods = loads.reshape(-1, model.substeps)
    out = np.empty(len(periods))
    for k, period in enumerate(periods):
        out[k] = contact_force(p, state, float(period[0]))
        loads = [membrane_load(p, float(v)) for v in period]
        state[STATE.loads : STATE.loads + len(loads)] = loads
        contact_period(p, state)
    return out


def test_fused_period_equals_zoh_substeps_of_the_transfer_function() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS, one_sided=False)
    t = np.arange(20000) * H
    loads = 0.05 * np.sin(2 * np.pi * 1.3 * t) - 0.01
    reference = ct.forced_response(ct.sample_system(ct.tf(NUM, DEN), H, method="zoh"), inputs=loads)
    # the kernel reads the force at the start of each control period, before that period's loads;
    # the strictly proper P_f has no direct feed-through, so the reference at that sample matches
    expected = reference.outputs[::SUBSTEPS]
    np.testing.assert_allclose(drive(model, loads), expected, rtol=1e-8, atol=1e-10)


def test_equilibrium_force_is_dc_stiffness_times_indentation() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    forces = drive(model, np.full(1000, 0.021), initial=0.021)
    np.testing.assert_allclose(forces, 0.021 * 35.87 * 0.8 / 19.0, rtol=1e-10)


def test_one_sided_force_never_negative_and_contact_is_lost() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    t = np.arange(200000) * H
    indentation = 0.02 + 0.5 * np.sin(2 * np.pi * 0.5 * t)
    forces = drive(model, indentation, initial=0.02)
    assert forces.min() == 0.0
    assert np.all(forces[indentation[::SUBSTEPS] <= 0.0] == 0.0)
    lost = np.mean(forces == 0.0)
    assert 0.3 < lost < 0.6


def test_one_sided_contact_equals_linear_while_always_pressed() -> None:
    one_sided = MembraneModel(NUM, DEN, H, SUBSTEPS)
    two_sided = MembraneModel(NUM, DEN, H, SUBSTEPS, one_sided=False)
    indentation = 0.05 + 0.01 * np.sin(2 * np.pi * np.arange(5000) * H)
    np.testing.assert_array_equal(
        drive(one_sided, indentation, 0.05), drive(two_sided, indentation, 0.05)
    )


def test_relaxes_after_release() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    indentation = np.concatenate([np.full(10, 0.05), np.full(50000, -0.1), np.full(10, 0.001)])
    forces = drive(model, indentation, initial=0.05)
    # after 5 s apart the membrane has relaxed: a tiny re-touch gives a tiny force
    assert forces[-1] == pytest.approx(0.0, abs=1e-9)


def test_load_is_one_sided() -> None:
    p = MembraneModel(NUM, DEN, H, SUBSTEPS).params()
    assert membrane_load(p, -0.3) == 0.0 and membrane_load(p, 0.2) == 0.2
    p = MembraneModel(NUM, DEN, H, SUBSTEPS, one_sided=False).params()
    assert membrane_load(p, -0.3) == -0.3
