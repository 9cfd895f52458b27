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
