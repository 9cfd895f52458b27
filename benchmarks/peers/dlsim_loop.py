"""The linearised force+dob loop (the ``ideal`` preset) simulated with ``scipy.signal.dlsim``.

On the ideal preset every block is linear, so the whole sampled-data loop is one discrete
state-space system at Ts:

* the plant over one period, *lifted*: the ten sub-steps of the kernel (stage ZOH on the
  command, membrane ZOH on the mean indentation of each sub-step) composed into one map from
  ``[x, v, membrane]`` and the inputs ``[u, d(t_k), d(t_k + h), ..., d(t_k + Ts)]``; the stage
  and membrane are discretised with ``scipy.signal.cont2discrete``;
* the controller as discrete transfer functions: C_f = ``control.c2d(C_f(s), Ts, "tustin")``,
  the motion PID ``Kp + Ki Ts/2 (z+1)/(z-1) + Kd b (z-1)/(z-a)`` (trapezoidal integral,
  filtered backward difference), Q and Q P_fn^-1 by Tustin;
* the loop closed with ``control.interconnect`` (the algebra only), then simulated by
  ``scipy.signal.dlsim`` from the closed loop's equilibrium for F_ref = 0.04 N, d = 0.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import scipy.signal
from numpy.typing import NDArray

from .common import LoopSpec, Trajectory


def _require_linear(spec: LoopSpec) -> None:
    stage, motion = spec.stage, spec.motion_controller
    nonlinear = {
        "stage friction": stage.has_friction,
        "command limit": math.isfinite(stage.command_limit),
        "stage travel": math.isfinite(stage.travel_min) or math.isfinite(stage.travel_max),
        "one-sided contact": spec.membrane.one_sided,
        "friction compensation": motion.friction_compensation,
        "sliding mode": motion.sliding_mode,
        "force sensor": (spec.force_sensor.noise_std, spec.force_sensor.resolution) != (0, 0),
        "encoder": (spec.encoder.noise_std, spec.encoder.resolution) != (0, 0),
        "reference limit": math.isfinite(spec.force_controller.out_max),
    }
    active = [name for name, on in nonlinear.items() if on]
    if active:
        raise ValueError(f"dlsim needs the linear (ideal) loop; nonlinear here: {active}")


def lifted_plant(spec: LoopSpec) -> ct.StateSpace:
    """The plant over one control period as a discrete ``ss``.

    Inputs ``u, d0, ..., dS`` (the head at the S + 1 sub-step instants), outputs ``x, F``.
    """
    h, n_sub = spec.substep_s, spec.substeps
    a, b = spec.stage.continuous()
    sa, sb, _, _, _ = scipy.signal.cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), h, "zoh")
    ma, mb, mc, md, _ = scipy.signal.cont2discrete(
        scipy.signal.tf2ss(list(spec.membrane.numerator), list(spec.membrane.denominator)),
        h,
        "zoh",
    )
    n_m = ma.shape[0]
    n = 2 + n_m
    n_inputs = 1 + n_sub + 1
    mb = mb.reshape(-1)
    # one sub-step j: z' = M z + N_j w
    m = np.zeros((n, n))
    m[:2, :2] = sa
    stage_drive = np.zeros((2, n_inputs))
    stage_drive[:, 0] = sb[:, 0] * spec.stage.gain
    m[2:, 2:] = ma
    # mean indentation = 0.5 (x - d_j + x' - d_{j+1}), x' = row 0 of the stage update
    x_row = np.zeros(n)
    x_row[0] = 1.0
    mean_z = 0.5 * (x_row + m[0])
    m[2:, :] += np.outer(mb, mean_z)
    phi = np.eye(n)
    gamma = np.zeros((n, n_inputs))
    for j in range(n_sub):
        n_j = np.zeros((n, n_inputs))
        n_j[:2] = stage_drive
        mean_w = 0.5 * stage_drive[0].copy()
        mean_w[1 + j] -= 0.5
        mean_w[2 + j] -= 0.5
        n_j[2:] = np.outer(mb, mean_w)
        phi = m @ phi
        gamma = m @ gamma + n_j
    c = np.zeros((2, n))
    d = np.zeros((2, n_inputs))
    c[0, 0] = 1.0
    c[1, 2:] = mc.reshape(-1)
    c[1, 0] = md.item()
    d[1, 1] = -md.item()
    head_inputs = [f"d{j}" for j in range(n_sub + 1)]
    return ct.ss(
        phi,
        gamma,
        c,
        d,
        spec.control_period_s,
        inputs=["u", *head_inputs],
        outputs=["x", "F"],
        name="plant",
    )


def closed_loop(spec: LoopSpec) -> ct.StateSpace:
    """The closed loop from ``[F_ref, d0, ..., dS]`` to ``[x, F, d_hat]``."""
    _require_linear(spec)
    ts = spec.control_period_s
    z = ct.tf([1.0, 0.0], [1.0], ts)
    f, mc = spec.force_controller, spec.motion_controller
    # the PIDF's Tustin derivative y = a y_prev + b (e - e_prev) is b (z - 1)/(z - a)
    force_pidf = (
        f.kp + f.ki * ts / 2 * (z + 1) / (z - 1) + f.derivative_b * (z - 1) / (z - f.derivative_a)
    )
    motion_pid = (
        mc.kp + mc.ki * ts / 2 * (z + 1) / (z - 1) + mc.kd * mc.rate_b * (z - 1) / (z - mc.rate_a)
    )
    obs = spec.observer
    method = "tustin" if obs.method == "tustin" else "zoh"
    q = ct.c2d(ct.tf(list(obs.q_numerator), list(obs.q_denominator)), ts, method)
    q_inverse = ct.c2d(
        ct.tf(list(obs.q_inverse_numerator), list(obs.q_inverse_denominator)), ts, method
    )
    plant = lifted_plant(spec)
    head_inputs = [name for name in plant.input_labels if name.startswith("d")]
    blocks = [
        plant,
        ct.ss(q, inputs="x", outputs="q_x", name="q_position"),
        ct.ss(q_inverse, inputs="F", outputs="q_f", name="q_force"),
        ct.summing_junction(["q_x", "-q_f"], "d_hat", dt=ts),
        ct.summing_junction(["F_ref", "-F"], "e_f", dt=ts),
        ct.ss(force_pidf, inputs="e_f", outputs="u_f", name="force_controller"),
        ct.summing_junction(["u_f", "d_hat"], "x_ref", dt=ts),
        ct.summing_junction(["x_ref", "-x"], "e_m", dt=ts),
        ct.ss(motion_pid, inputs="e_m", outputs="u", name="motion_controller"),
    ]
    return ct.interconnect(
        blocks, inputs=["F_ref", *head_inputs], outputs=["x", "F", "d_hat"], name="linear_loop"
    )


class DlsimLoop:
    """The linear loop's matrices, its equilibrium start and the head-motion input table."""

    def __init__(self, spec: LoopSpec) -> None:
        self.spec = spec
        loop = closed_loop(spec)
        self.a = np.asarray(loop.A)
        self.b = np.asarray(loop.B)
        self.c = np.asarray(loop.C)
        self.d = np.asarray(loop.D)
        rest = np.zeros(self.b.shape[1])
        rest[0] = spec.desired_force_n
        self.initial_state = np.linalg.solve(np.eye(self.a.shape[0]) - self.a, self.b @ rest)
        if np.max(np.abs(np.linalg.eigvals(self.a))) >= 1.0:
            raise RuntimeError("the linear closed loop is unstable")

    def inputs(self, n_steps: int) -> NDArray[np.float64]:
        """``(n_steps, 1 + S + 1)``: F_ref and the head at every sub-step instant."""
        ts, h = self.spec.control_period_s, self.spec.substep_s
        k = np.arange(n_steps)[:, None]
        j = np.arange(self.spec.substeps + 1)[None, :]
        times = k * ts + j * h
        head = np.full(times.shape, self.spec.head.offset_mm)
        for amplitude, omega, phase in self.spec.head.terms:
            head += amplitude * np.sin(omega * times + phase)
        return np.hstack([np.full((n_steps, 1), self.spec.desired_force_n), head])

    def run(self, inputs: NDArray[np.float64]) -> Trajectory:
        """Simulate one row of ``inputs`` per control step with ``scipy.signal.dlsim``."""
        _, outputs, _ = scipy.signal.dlsim(
            (self.a, self.b, self.c, self.d, self.spec.control_period_s),
            inputs,
            x0=self.initial_state,
        )
        return Trajectory(position_mm=outputs[:, 0].copy(), force_measured_n=outputs[:, 1].copy())
