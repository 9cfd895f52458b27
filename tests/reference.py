"""Independent references for the tests: python-control systems built from the config numbers.

Nothing here uses headmotion's own models or analysis (``control.lqr`` gives the motion gains),
so a test that compares headmotion with these compares two independent constructions.
"""

from __future__ import annotations

import control as ct
import numpy as np

from headmotion.config import Config


def independent_blocks(config: Config) -> dict[str, ct.TransferFunction]:
    stage = config.stage
    a, b = stage.pole_rad_s, stage.gain_mm_per_v_s2
    K, _, _ = ct.lqr(
        np.array([[0, 1, 0], [0, 0, 1], [0, 0, -a]]),
        np.array([[0], [0], [b]]),
        np.diag(config.motion_controller.lqr_state_weights),
        config.motion_controller.lqr_input_weight,
    )
    ki, kp, kd = np.asarray(K).ravel()
    s = ct.tf("s")
    f = config.force_controller
    num, den = config.membrane.true_coefficients()
    wn = 2 * np.pi * config.dob.natural_frequency_hz
    return {
        "open_inner": (kp + ki / s + kd * s) * ct.tf([b], [1, a, 0]),
        "C_f": f.kp_mm_per_n
        + f.ki_mm_per_n_s / s
        + f.kd_mm_s_per_n * s / (f.derivative_filter_s * s + 1),
        "P_f": ct.tf(num, den),
        "P_fn": ct.tf(config.membrane.nominal_numerator, config.membrane.nominal_denominator),
        "Q": ct.tf([1], [1 / wn**2, 1 / (config.dob.quality_factor * wn), 1]),
    }


def loop_opened_at_reference(
    blocks: dict[str, ct.TransferFunction], with_dob: bool
) -> ct.StateSpace:
    """-x_ref_out / x_ref_in with the loop cut at the position reference."""
    gm = ct.feedback(blocks["open_inner"], 1)
    parts = [
        ct.ss(gm, inputs="x_ref_in", outputs="x"),
        ct.ss(blocks["P_f"], inputs="x", outputs="F"),
        ct.ss(-blocks["C_f"], inputs="F", outputs="u_f"),
    ]
    if with_dob:
        parts += [
            ct.ss(blocks["Q"], inputs="x", outputs="q_x"),
            ct.ss(blocks["Q"] / blocks["P_fn"], inputs="F", outputs="q_f"),
            ct.summing_junction(["u_f", "q_x", "-q_f"], "x_ref_out"),
        ]
    else:
        parts.append(ct.summing_junction(["u_f"], "x_ref_out"))
    return -ct.interconnect(parts, inputs="x_ref_in", outputs="x_ref_out")


def kalman_reference(config: Config) -> tuple[np.ndarray, ct.StateSpace]:
    """The Kalman estimator of the head motion from ``control.lqe``: white jerk, the nominal
    membrane driven by x - d, the force measured. Returns the gain and the system
    ``[x, F] -> d_hat``."""
    membrane = ct.ss(ct.tf(config.membrane.nominal_numerator, config.membrane.nominal_denominator))
    n_m = membrane.nstates
    A = np.zeros((n_m + 3, n_m + 3))
    A[:n_m, :n_m] = membrane.A
    A[:n_m, [n_m]] = -membrane.B
    A[n_m, n_m + 1] = A[n_m + 1, n_m + 2] = 1.0
    B = np.vstack([membrane.B, np.zeros((3, 1))])
    G = np.zeros((n_m + 3, 1))
    G[-1, 0] = 1.0
    C = np.hstack([membrane.C, np.zeros((1, 3))])
    k = config.membrane.nominal_numerator[-1] / config.membrane.nominal_denominator[-1]
    w = 2 * np.pi * config.compensators.kalman_bandwidth_hz
    L, _, _ = ct.lqe(A, G, C, np.array([[w**6 / k**2]]), np.array([[1.0]]))
    estimator = ct.ss(A - L @ C, np.hstack([B, L]), np.eye(n_m + 3)[[n_m]], np.zeros((1, 2)))
    return np.asarray(L).ravel(), estimator


def compensator_blocks(
    config: Config, mode: str
) -> tuple[ct.TransferFunction | ct.StateSpace, ...]:
    """``(E_x, E_F, H)`` of a compensating mode, built from the config and the issue's formulas:
    ``d_hat = E_x x - E_F F`` and ``x_ref = C_f (F_ref - F) + H d_hat``."""
    blocks = independent_blocks(config)
    s = ct.tf("s")
    tau = 1 / (2 * np.pi * config.compensators.binomial_frequency_hz)
    q3 = (3 * tau * s + 1) / (tau * s + 1) ** 3
    gm = ct.feedback(blocks["open_inner"], 1)
    rolloff = 1 / (2 * np.pi * config.compensators.lead_rolloff_hz)
    lead = ct.minreal(1 / (gm * (rolloff * s + 1)), verbose=False)
    one = ct.tf([1.0], [1.0])
    if mode == "force+dob":
        return blocks["Q"], blocks["Q"] / blocks["P_fn"], one
    if mode == "force+dob3":
        return q3, q3 / blocks["P_fn"], one
    if mode == "force+dob3+lead":
        return q3, q3 / blocks["P_fn"], lead
    if mode == "force+kf":
        _, estimator = kalman_reference(config)
        return estimator[0, 0], -estimator[0, 1], lead
    raise ValueError(mode)


def compensated_loop(config: Config, mode: str) -> ct.StateSpace:
    """The closed loop of a compensating mode, from the head motion d to ``[F, d_hat - d]``."""
    blocks = independent_blocks(config)
    position_filter, force_filter, feedforward = compensator_blocks(config, mode)
    parts = [
        ct.ss(ct.feedback(blocks["open_inner"], 1), inputs="x_ref", outputs="x"),
        ct.ss(blocks["C_f"], inputs="e_f", outputs="u_f"),
        ct.ss(blocks["P_f"], inputs="delta", outputs="F"),
        ct.ss(position_filter, inputs="x", outputs="e_x"),
        ct.ss(force_filter, inputs="F", outputs="e_F"),
        ct.ss(feedforward, inputs="d_hat", outputs="u_ff"),
        ct.summing_junction(["x", "-d"], "delta"),
        ct.summing_junction(["-F"], "e_f"),
        ct.summing_junction(["e_x", "-e_F"], "d_hat"),
        ct.summing_junction(["u_f", "u_ff"], "x_ref"),
        ct.summing_junction(["d_hat", "-d"], "estimate_error"),
    ]
    return ct.interconnect(parts, inputs="d", outputs=["F", "estimate_error"])
