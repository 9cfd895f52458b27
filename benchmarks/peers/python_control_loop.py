"""The force+dob loop in python-control: ``control.nlsys`` and ``control.ss`` blocks, connected
by signal name with ``control.interconnect`` and run with ``control.input_output_response``.

python-control cannot interconnect a continuous plant with a discrete controller ("Systems have
incompatible timebases"), so every block is discrete at the control period Ts = 1 ms:

========================  =====================================================================
block                     python-control primitive
========================  =====================================================================
``plant``                 ``nlsys``: stage + membrane + head over one period, 10 sub-steps; the
                          stage and membrane matrices come from ``control.c2d(..., "zoh")``
``force_sensor``          ``nlsys`` without state: bias, noise (an exogenous input), quantisation
``encoder``               ``nlsys`` without state
``q_position``            ``ss``: ``control.c2d(Q, Ts, "tustin")``
``q_force``               ``ss``: ``control.c2d(Q P_fn^-1, Ts, "tustin")``
``observer``              ``summing_junction``: d_hat = Q x - Q P_fn^-1 F
``force_error``           ``summing_junction``: e_f = F_ref - F
``force_controller``      ``nlsys``: PIDF with limit and anti-windup, x_ref = C_f e_f + d_hat
``motion_controller``     ``nlsys``: PID + Coulomb compensation + adaptive sliding mode
========================  =====================================================================

The sub-steps live inside the plant block because the membrane is driven by the stage position
*within* the period, which blocks that only meet at the control rate cannot exchange.
"""

from __future__ import annotations

from typing import Any, Protocol

import control as ct
import numpy as np
from numpy.typing import NDArray

from .common import LoopSpec, MembraneDynamics, Plant, Sensor, StageDynamics, Trajectory


def _equilibrium(system: ct.StateSpace, u: float) -> NDArray[np.float64]:
    """The state of a discrete ``ss`` block at rest under a constant input."""
    a = np.asarray(system.A)
    b = np.asarray(system.B).reshape(-1)
    return np.linalg.solve(np.eye(a.shape[0]) - a, b * u)


def build_plant(spec: LoopSpec) -> Plant:
    """The plant with python-control's ZOH discretisation at the sub-step."""
    h = spec.substep_s
    a, b = spec.stage.continuous()
    stage_d = ct.c2d(ct.ss(a, b, np.eye(2), np.zeros((2, 1))), h, "zoh")
    membrane_tf = ct.tf(list(spec.membrane.numerator), list(spec.membrane.denominator))
    membrane_d = ct.c2d(ct.ss(membrane_tf), h, "zoh")
    return Plant(
        StageDynamics(spec.stage, np.asarray(stage_d.A), np.asarray(stage_d.B)),
        MembraneDynamics(
            spec.membrane,
            np.asarray(membrane_d.A),
            np.asarray(membrane_d.B),
            np.asarray(membrane_d.C),
            float(np.asarray(membrane_d.D).item()),
        ),
        spec.head,
        spec.control_period_s,
        spec.substeps,
    )


class SteppedController(Protocol):
    """A discrete block with two inputs: ``step(state, a, b) -> (output, next state)``."""

    def step(self, state: list[float], a: float, b: float, /) -> tuple[float, list[float]]: ...


def controller_block(
    controller: SteppedController,
    inputs: list[str],
    output: str,
    n_states: int,
    ts: float,
    name: str,
) -> ct.NonlinearIOSystem:
    """An ``nlsys`` around a stepped controller.

    python-control asks for the state update and the output as two functions, so the
    controller's step runs in both.
    """

    def update(t: float, x: NDArray[np.float64], u: NDArray[np.float64], params: Any) -> Any:
        return controller.step(x.tolist(), float(u[0]), float(u[1]))[1]

    def output_of(t: float, x: NDArray[np.float64], u: NDArray[np.float64], params: Any) -> Any:
        return [controller.step(x.tolist(), float(u[0]), float(u[1]))[0]]

    return ct.nlsys(
        update, output_of, inputs=inputs, outputs=[output], states=n_states, dt=ts, name=name
    )


def sensor_block(
    sensor: Sensor, inputs: list[str], output: str, ts: float, name: str
) -> ct.NonlinearIOSystem:
    """A static ``nlsys``: the reading from the true value and the noise draw."""

    def read(t: float, x: NDArray[np.float64], u: NDArray[np.float64], params: Any) -> Any:
        return [sensor.read(float(u[0]), float(u[1]))]

    return ct.nlsys(None, read, inputs=inputs, outputs=[output], dt=ts, name=name)


class PythonControlLoop:
    """The closed loop as one ``control.InterconnectedSystem``; build once, run many times."""

    inputs = ("F_ref", "noise_force", "noise_position")
    outputs = ("x", "F_meas")

    def __init__(self, spec: LoopSpec) -> None:
        self.spec = spec
        ts = spec.control_period_s
        plant = build_plant(spec)
        self.plant = plant
        force_sensor, encoder = spec.force_sensor, spec.encoder

        def sample_time(t: float) -> float:
            # the loop's own sample times k Ts, free of the accumulated rounding of t
            return round(t / ts) * ts

        plant_block = ct.nlsys(
            lambda t, x, u, params: plant.advance(sample_time(t), x.tolist(), float(u[0])),
            lambda t, x, u, params: plant.outputs(sample_time(t), x.tolist()),
            inputs=["u"],
            outputs=["x", "F_true"],
            states=2 + plant.membrane.order,
            dt=ts,
            name="plant",
        )
        force_sensor_block = sensor_block(
            force_sensor, ["F_true", "noise_force"], "F_meas", ts, "force_sensor"
        )
        encoder_block = sensor_block(encoder, ["x", "noise_position"], "x_meas", ts, "encoder")
        obs = spec.observer
        method = "tustin" if obs.method == "tustin" else "zoh"
        q_position = ct.ss(
            ct.c2d(ct.tf(list(obs.q_numerator), list(obs.q_denominator)), ts, method),
            inputs="x_meas",
            outputs="q_x",
            name="q_position",
        )
        q_force = ct.ss(
            ct.c2d(
                ct.tf(list(obs.q_inverse_numerator), list(obs.q_inverse_denominator)), ts, method
            ),
            inputs="F_meas",
            outputs="q_f",
            name="q_force",
        )
        observer = ct.summing_junction(["q_x", "-q_f"], "d_hat", name="observer", dt=ts)
        force_error = ct.summing_junction(["F_ref", "-F_meas"], "e_f", name="force_error", dt=ts)
        force_controller_block = controller_block(
            spec.force_controller, ["e_f", "d_hat"], "x_ref", 3, ts, "force_controller"
        )
        motion_controller_block = controller_block(
            spec.motion_controller, ["x_ref", "x_meas"], "u", 6, ts, "motion_controller"
        )
        # every sample, python-control re-evaluates all outputs, sweep after sweep, until the
        # feedthrough chain (plant -> sensors -> DOB -> PIDF -> motion controller) settles
        blocks: list[Any] = [
            plant_block,
            force_sensor_block,
            encoder_block,
            q_position,
            q_force,
            observer,
            force_error,
            force_controller_block,
            motion_controller_block,
        ]
        self.system = ct.interconnect(
            blocks, inputs=list(self.inputs), outputs=list(self.outputs), name="force_dob_loop"
        )
        self.initial_state = np.concatenate(
            [
                [spec.position0_mm, 0.0],
                plant.membrane.equilibrium(spec.indentation0_mm),
                _equilibrium(q_position, spec.measured_position0_mm),
                _equilibrium(q_force, spec.measured_force0_n),
                spec.force_state0,
                spec.motion_state0,
            ]
        )
        if self.initial_state.size != self.system.nstates:
            raise RuntimeError("state layout of the interconnection changed")

    def run(self, n_steps: int, noise: NDArray[np.float64]) -> Trajectory:
        """``n_steps`` control steps from the equilibrium start, with the given noise draws."""
        ts = self.spec.control_period_s
        timepts = np.arange(n_steps) * ts
        inputs = np.vstack(
            [np.full(n_steps, self.spec.desired_force_n), noise[:n_steps, 0], noise[:n_steps, 1]]
        )
        response = ct.input_output_response(
            self.system, timepts, inputs, self.initial_state, squeeze=False
        )
        outputs = np.asarray(response.outputs)
        return Trajectory(position_mm=outputs[0].copy(), force_measured_n=outputs[1].copy())
