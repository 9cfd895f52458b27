"""The membrane contact: linear P_f against python-control, the one-sided membrane with its
free surface against an independent scipy ``solve_ivp`` integration with contact and release
events."""

from __future__ import annotations

from collections.abc import Callable

import control as ct
import numpy as np
import pytest
import scipy.signal
from scipy.integrate import solve_ivp

from headmotion.plant.contact import (
    STATE,
    MembraneModel,
    contact_force,
    contact_period,
)

H = 1e-4
SUBSTEPS = 10
NUM, DEN = (24.27 * 0.8, 35.87 * 0.8), (1.0, 7.683, 19.0)
Indentation = Callable[[np.ndarray], np.ndarray]


def drive(
    model: MembraneModel, indentation: np.ndarray, initial: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Force and contact at the start of every control period.

    ``indentation`` holds x - d at every sub-step boundary, the first at t = 0; each sub-step's
    load is the mean of its two ends, as the plant step forms it.
    """
    p = model.params()
    state = model.initial_state(initial)
    n_periods = (len(indentation) - 1) // model.substeps
    forces, touching = np.empty(n_periods), np.empty(n_periods, dtype=bool)
    for k in range(n_periods):
        period = indentation[k * model.substeps : (k + 1) * model.substeps + 1]
        forces[k] = contact_force(p, state, float(period[0]))
        touching[k] = state[STATE.in_contact] != 0.0
        state[STATE.loads : STATE.loads + model.substeps] = 0.5 * (period[:-1] + period[1:])
        state[STATE.ends : STATE.ends + model.substeps] = period[1:]
        contact_period(p, state)
    return forces, touching


def reference_forces(indentation: Indentation, t_end: float, t_out: np.ndarray) -> np.ndarray:
    """The same one-sided membrane integrated by scipy: ``z' = A z + B w`` in contact until
    ``C z`` falls through 0, then ``z' = A_free z`` until ``w`` reaches the free surface
    ``-(C A z)/(C B)``, with terminal events at both switches."""
    a, b, c, _ = scipy.signal.tf2ss(NUM, DEN)
    b, c = b.ravel(), c.ravel()
    cb, ca = c @ b, c @ a
    a_free = a - np.outer(b, ca) / cb
    w0 = indentation(np.array([0.0]))[0]
    touching = w0 >= 0.0
    t0, z = 0.0, -np.linalg.solve(a, b) * w0 if touching else np.zeros(2)  # at rest under w0
    out = np.zeros_like(t_out)
    while t0 < t_end:
        if touching:

            def rhs(t: float, z: np.ndarray) -> np.ndarray:
                return a @ z + b * indentation(np.array([t]))[0]

            def switch(t: float, z: np.ndarray) -> float:
                return float(c @ z)

            switch.direction = -1  # type: ignore[attr-defined]
        else:

            def rhs(t: float, z: np.ndarray) -> np.ndarray:
                return a_free @ z

            def switch(t: float, z: np.ndarray) -> float:
                return float(indentation(np.array([t]))[0] + (ca @ z) / cb)

            switch.direction = 1  # type: ignore[attr-defined]
        switch.terminal = True  # type: ignore[attr-defined]
        solution = solve_ivp(
            rhs,
            (t0, t_end),
            z,
            events=switch,
            rtol=1e-11,
            atol=1e-14,
            max_step=1e-3,
            dense_output=True,
        )
        t1 = solution.t_events[0][0] if solution.status == 1 else t_end
        inside = (t_out >= t0) & (t_out < t1)
        if touching:
            out[inside] = c @ solution.sol(t_out[inside])
        if solution.status != 1:
            break
        z = solution.y_events[0][0]
        if touching:
            z = z - (c @ z) / cb * b  # onto C z = 0 exactly
        touching, t0 = not touching, t1 + 1e-12
    return out


def pull_and_return(t: np.ndarray) -> np.ndarray:
    """Pressed on a 0.5 Hz sine, pulled out sharply at 1.3 s, then back into contact."""
    return 0.03 * np.sin(2 * np.pi * 0.5 * t) + 0.01 - 0.04 * np.exp(-(((t - 1.3) / 0.1) ** 2))


def test_fused_period_equals_zoh_substeps_of_the_transfer_function() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS, one_sided=False)
    # a staircase: constant over each sub-step, so the mean load is the zero-order hold's input
    steps = 0.05 * np.sin(2 * np.pi * 1.3 * np.arange(20000) * H) - 0.01
    indentation = np.concatenate([steps, steps[-1:]])
    p = model.params()
    state = model.initial_state(0.0)
    forces = np.empty(len(steps) // SUBSTEPS)
    for k in range(len(forces)):
        forces[k] = contact_force(p, state, float(steps[k * SUBSTEPS]))
        period = steps[k * SUBSTEPS : (k + 1) * SUBSTEPS]
        state[STATE.loads : STATE.loads + SUBSTEPS] = period
        state[STATE.ends : STATE.ends + SUBSTEPS] = period
        contact_period(p, state)
    reference = ct.forced_response(ct.sample_system(ct.tf(NUM, DEN), H, method="zoh"), inputs=steps)
    # the kernel reads the force at the start of each control period, before that period's loads;
    # the strictly proper P_f has no direct feed-through, so the reference at that sample matches
    np.testing.assert_allclose(forces, reference.outputs[::SUBSTEPS], rtol=1e-8, atol=1e-10)
    assert indentation.size == steps.size + 1


def test_equilibrium_force_is_dc_stiffness_times_indentation() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    forces, touching = drive(model, np.full(1001, 0.021), initial=0.021)
    np.testing.assert_allclose(forces, 0.021 * 35.87 * 0.8 / 19.0, rtol=1e-10)
    assert touching.all()


def test_release_and_recontact_match_solve_ivp_with_events() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    t = np.arange(40001) * H
    forces, touching = drive(model, pull_and_return(t), initial=pull_and_return(t[:1])[0])
    t_periods = t[: len(forces) * SUBSTEPS : SUBSTEPS]
    expected = reference_forces(pull_and_return, t[-1], t_periods)
    # the two agree to 1.7e-9 N (forces up to 84 mN) through two separations and re-contacts;
    # the bound leaves room for the interpolated free motion, of order (1.478 h)^2 of the state
    np.testing.assert_allclose(forces, expected, rtol=0.0, atol=1e-8)
    switches = np.count_nonzero(np.diff(touching.astype(int)))
    assert switches >= 4 and not touching.all()


def test_no_force_jump_and_no_separation_while_the_model_carries_force() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    # settled at 0.05 mm (75 mN), withdrawn to -2 um within 10 ms and held there
    t = np.arange(20001) * H
    indentation = np.interp(t, [0.0, 0.1, 0.11, 2.0], [0.05, 0.05, -0.002, -0.002])
    forces, touching = drive(model, indentation, initial=0.05)
    at_periods = indentation[: len(forces) * SUBSTEPS : SUBSTEPS]
    # P_f ~ (C B)/s at high frequency: a fast withdrawal barely unloads the membrane, which
    # still pushes with most of its 75 mN at a negative indentation, and is not cut there
    assert forces[at_periods < 0.0].max() > 0.06
    assert touching[(at_periods < 0.0) & (forces > 0.0)].all()
    # the force is continuous: per 1 ms it changes by at most |C B| |w'| Ts + |C A z| Ts, a few
    # mN here, and it reaches 0 smoothly at the release
    assert np.abs(np.diff(forces)).max() < 5e-3
    released = np.flatnonzero(~touching)[0]
    assert forces[released - 1] < 2e-3 and forces.min() == 0.0
    # once free, the surface creeps back toward its rest at 0, away from the tube at -2 um
    assert not touching[released:].any()
    assert np.all(forces >= 0.0)


def test_free_membrane_relaxes_at_the_zero_of_p_f() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    eigenvalues = np.sort(np.linalg.eigvals(model.free_dynamics()).real)
    # closed form: the zero of P_f, -35.87/24.27 rad/s, and 0 (the direction that carries force)
    np.testing.assert_allclose(eigenvalues, [-35.87 / 24.27, 0.0], atol=1e-12)
    # after a release the free surface creeps back at that rate
    p = model.params()
    state = model.initial_state(0.05)
    far = np.full(SUBSTEPS, -1.0)
    state[STATE.loads : STATE.loads + SUBSTEPS] = far
    state[STATE.ends : STATE.ends + SUBSTEPS] = far
    for _ in range(10):  # 1 mm away unloads the 75 mN by about (C B) 1 mm Ts = 19 mN a period
        contact_period(p, state)
    assert state[STATE.in_contact] == 0.0
    surfaces = []
    for _ in range(1000):
        surfaces.append(model.free_surface(state[STATE.membrane :]))
        contact_period(p, state)
    rate = np.log(surfaces[-1] / surfaces[0]) / (999 * H * SUBSTEPS)
    assert rate == pytest.approx(-35.87 / 24.27, rel=1e-6)
    assert contact_force(p, state, -1.0) == 0.0


def test_one_sided_contact_equals_linear_while_always_pressed() -> None:
    one_sided = MembraneModel(NUM, DEN, H, SUBSTEPS)
    two_sided = MembraneModel(NUM, DEN, H, SUBSTEPS, one_sided=False)
    indentation = 0.05 + 0.01 * np.sin(2 * np.pi * np.arange(5001) * H)
    np.testing.assert_array_equal(
        drive(one_sided, indentation, 0.05)[0], drive(two_sided, indentation, 0.05)[0]
    )


def test_relaxes_after_release() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    indentation = np.concatenate([np.full(11, 0.05), np.full(50000, -0.1), np.full(10, 0.001)])
    forces, touching = drive(model, indentation, initial=0.05)
    # after 5 s apart the free surface has crept back (e^(-1.478 * 5) ~ 6e-4 of its start)
    assert not touching[1:-1].all()
    assert forces[-1] == pytest.approx(0.0, abs=1e-4)


def test_a_membrane_apart_from_the_tube_starts_free() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    state = model.initial_state(-0.2)
    assert state[STATE.in_contact] == 0.0
    assert contact_force(model.params(), state, -0.2) == 0.0
    forces, touching = drive(model, np.linspace(-0.01, 0.01, 2001), initial=-0.01)
    # it is met where it rests, at x - d = 0, and the force then rises from 0
    assert not touching[:90].any() and touching[110:].all()
    assert forces[:101].max() < 1e-5


# -- the breakaway mount ----------------------------------------------------------------------

BREAKAWAY_N = 0.05


def press_and_back(t: np.ndarray) -> np.ndarray:
    """Pressed in at 0.2 mm/s for 0.5 s (far past the 50 mN breakaway), then pulled back."""
    return 0.1 * (1.0 - np.cos(2 * np.pi * t / 1.2)) - 0.06 * (t > 1.0) * (t - 1.0) ** 2


def press_and_back_rate(t: float) -> float:
    return 0.1 * 2 * np.pi / 1.2 * np.sin(2 * np.pi * t / 1.2) - 0.12 * (t > 1.0) * (t - 1.0)


def reference_with_breakaway(t_end: float, t_out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The one-sided membrane behind an ideal breakaway mount, integrated by scipy: in contact
    ``z' = A z + B (w - slip)``; when ``C z`` rises through the breakaway level the mount
    slides, ``z' = A_free z`` with ``slip = w - s(z)``, ``s(z) = -(C A z)/(C B)`` the surface,
    until the slip would decrease (``w' = s'(z)``); released when ``C z`` falls through 0,
    re-contact when ``w - slip`` reaches the surface. Returns the force and the slip."""
    a, b, c, _ = scipy.signal.tf2ss(NUM, DEN)
    b, c = b.ravel(), c.ravel()
    cb, ca = c @ b, c @ a
    a_free = a - np.outer(b, ca) / cb
    gain = -ca / cb  # s(z) = gain . z
    mode, t0, z, slip = "contact", 0.0, np.zeros(2), 0.0
    forces, slips = np.zeros_like(t_out), np.zeros_like(t_out)
    while t0 < t_end:
        held = slip
        if mode == "contact":

            def rhs(t: float, z: np.ndarray, held: float = held) -> np.ndarray:
                return a @ z + b * (press_and_back(np.array([t]))[0] - held)

            def gives(t: float, z: np.ndarray) -> float:
                return float(c @ z) - BREAKAWAY_N

            def releases(t: float, z: np.ndarray) -> float:
                return float(c @ z)

            gives.direction, releases.direction = 1, -1  # type: ignore[attr-defined]
            events = [gives, releases]
        elif mode == "sliding":

            def rhs(t: float, z: np.ndarray) -> np.ndarray:
                return a_free @ z

            def holds(t: float, z: np.ndarray) -> float:
                return press_and_back_rate(t) - float(gain @ (a_free @ z))

            holds.direction = -1  # type: ignore[attr-defined]
            events = [holds]
        else:

            def rhs(t: float, z: np.ndarray) -> np.ndarray:
                return a_free @ z

            def meets(t: float, z: np.ndarray, held: float = held) -> float:
                return press_and_back(np.array([t]))[0] - held - float(gain @ z)

            meets.direction = 1  # type: ignore[attr-defined]
            events = [meets]
        for event in events:
            event.terminal = True  # type: ignore[attr-defined]
        solution = solve_ivp(
            rhs, (t0, t_end), z, events=events, rtol=1e-11, atol=1e-14, max_step=1e-3,
            dense_output=True,
        )  # fmt: skip
        t1 = t_end
        fired = [i for i, times in enumerate(solution.t_events) if len(times)]
        if solution.status == 1:
            t1 = min(solution.t_events[i][0] for i in fired)
        inside = (t_out >= t0) & (t_out < t1)
        states = solution.sol(t_out[inside])
        forces[inside] = c @ states if mode != "free" else 0.0
        if mode == "sliding":
            slips[inside] = press_and_back(t_out[inside]) - gain @ states
        else:
            slips[inside] = slip
        if solution.status != 1:
            break
        z = solution.sol(t1)
        if mode == "contact":
            which = min(fired, key=lambda i: solution.t_events[i][0])
            level = BREAKAWAY_N if which == 0 else 0.0
            z = z - (c @ z - level) / cb * b  # onto C z = level exactly
            mode = "sliding" if which == 0 else "free"
        elif mode == "sliding":
            slip = float(press_and_back(np.array([t1]))[0] - gain @ z)
            mode = "contact"
        else:
            mode = "contact"
        t0 = t1 + 1e-12
    return forces, slips


def test_breakaway_mount_matches_solve_ivp_and_bounds_the_force() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS, breakaway_force_n=BREAKAWAY_N)
    t = np.arange(16001) * H
    p = model.params()
    state = model.initial_state(0.0)
    indentation = press_and_back(t)
    n_periods = (len(t) - 1) // SUBSTEPS
    forces, slips = np.empty(n_periods), np.empty(n_periods)
    for k in range(n_periods):
        period = indentation[k * SUBSTEPS : (k + 1) * SUBSTEPS + 1]
        forces[k] = contact_force(p, state, float(period[0]))
        slips[k] = state[STATE.slip]
        state[STATE.loads : STATE.loads + SUBSTEPS] = 0.5 * (period[:-1] + period[1:])
        state[STATE.ends : STATE.ends + SUBSTEPS] = period[1:]
        contact_period(p, state)
    expected_forces, expected_slips = reference_with_breakaway(
        t[-1], t[: n_periods * SUBSTEPS : SUBSTEPS]
    )
    # the mount slid by 0.176 mm over 0.4 s, then held, and the tube left the membrane later;
    # the force never passed its level. The two agree to 3.6e-9 N and 2.1e-9 mm of slip.
    assert slips[-1] > 0.1 and forces.max() <= BREAKAWAY_N + 1e-12 and forces[-1] == 0.0
    np.testing.assert_allclose(slips, expected_slips, rtol=0.0, atol=1e-8)
    np.testing.assert_allclose(forces, expected_forces, rtol=0.0, atol=1e-8)


def test_without_breakaway_the_same_press_passes_its_level() -> None:
    model = MembraneModel(NUM, DEN, H, SUBSTEPS)
    t = np.arange(16001) * H
    forces, _ = drive(model, press_and_back(t), initial=0.0)
    assert forces.max() > 4 * BREAKAWAY_N
