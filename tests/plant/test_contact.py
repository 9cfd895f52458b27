"""The membrane contact: linear P_f against python-control, one-sided behaviour by injection."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.plant.contact import MembraneModel, contact_force, contact_substep

H = 1e-4
NUM, DEN = (24.27 * 0.8, 35.87 * 0.8), (1.0, 7.683, 19.0)


def drive(model: MembraneModel, indentation: np.ndarray, initial: float = 0.0) -> np.ndarray:
    p = model.params()
    state = model.initial_state(initial)
    out = np.empty(len(indentation))
    for i, delta in enumerate(indentation):
        out[i] = contact_force(p, state, float(delta))
        contact_substep(p, state, float(delta))
    return out


def test_two_sided_membrane_matches_transfer_function() -> None:
    model = MembraneModel(NUM, DEN, H, one_sided=False)
    t = np.arange(20000) * H
    indentation = 0.05 * np.sin(2 * np.pi * 1.3 * t) - 0.01
    reference = ct.forced_response(
        ct.sample_system(ct.tf(NUM, DEN), H, method="zoh"), inputs=indentation
    )
    np.testing.assert_allclose(drive(model, indentation), reference.outputs, rtol=1e-8, atol=1e-10)


def test_equilibrium_force_is_dc_stiffness_times_indentation() -> None:
    model = MembraneModel(NUM, DEN, H)
    forces = drive(model, np.full(100, 0.021), initial=0.021)
    np.testing.assert_allclose(forces, 0.021 * 35.87 * 0.8 / 19.0, rtol=1e-12)


def test_one_sided_force_never_negative_and_contact_is_lost() -> None:
    model = MembraneModel(NUM, DEN, H)
    t = np.arange(200000) * H
    indentation = 0.02 + 0.5 * np.sin(2 * np.pi * 0.5 * t)
    forces = drive(model, indentation, initial=0.02)
    assert forces.min() == 0.0
    assert np.all(forces[indentation <= 0.0] == 0.0)
    lost = np.mean(forces == 0.0)
    assert 0.3 < lost < 0.6


def test_one_sided_contact_equals_linear_while_always_pressed() -> None:
    one_sided = MembraneModel(NUM, DEN, H)
    two_sided = MembraneModel(NUM, DEN, H, one_sided=False)
    indentation = 0.05 + 0.01 * np.sin(2 * np.pi * np.arange(5000) * H)
    np.testing.assert_array_equal(
        drive(one_sided, indentation, 0.05), drive(two_sided, indentation, 0.05)
    )


def test_relaxes_after_release() -> None:
    model = MembraneModel(NUM, DEN, H)
    indentation = np.concatenate([np.full(10, 0.05), np.full(50000, -0.1), np.full(1, 0.001)])
    forces = drive(model, indentation, initial=0.05)
    # after 5 s apart the membrane has relaxed: a tiny re-touch gives a tiny force
    assert forces[-1] == pytest.approx(0.0, abs=1e-9)
