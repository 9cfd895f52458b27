"""What every peer shares: the loop's numbers and the nonlinear block math in plain Python.

The spec of every block is the headmotion kernel (``headmotion.sim.kernel`` and the blocks it
calls). The peers re-implement it here in plain Python floats, line by line, so that the
comparison measures each library's simulation machinery and not different physics:

* the plant over one control period: the stage (ZOH on the command, asymmetric Coulomb friction
  with a Stribeck rise, Karnopp-style stiction, saturation, travel limits) and the one-sided
  membrane driven by the mean indentation of each sub-step, ``substeps`` sub-steps per period;
* the sensors: ``quantise(true + bias + std * n)``;
* the PIDF force controller with conditional-integration anti-windup;
* the composite motion controller (LQR-tuned PID, Coulomb compensation, adaptive sliding mode).

What is *not* here is left to each peer's own primitives: the discretisation of the linear
blocks (stage, membrane, the DOB's Q and Q P_fn^-1), the DOB filters themselves, the summing
junctions, the wiring and the time loop.

Gains and limits are read from the scenario's packed parameter vectors, so both sides use
bit-identical numbers; the equilibrium start is read from the scenario's initial state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.control import cascade, friction, motion, pid
from headmotion.control.dob import DisturbanceObserver
from headmotion.layout import span
from headmotion.plant import head as head_program
from headmotion.plant.contact import MembraneModel
from headmotion.plant.noise import normal_pair
from headmotion.plant.sensors import SensorModel
from headmotion.plant.stage import StageModel
from headmotion.sim import plant
from headmotion.sim.scenario import ScenarioArrays

Matrix = tuple[tuple[float, ...], ...]
Vector = tuple[float, ...]


@dataclass(frozen=True)
class Trajectory:
    """What a run returns, one entry per control step k (time k Ts, before the update)."""

    position_mm: NDArray[np.float64]
    force_measured_n: NDArray[np.float64]

    def force_error_rms_n(self, desired_force_n: float) -> float:
        """RMS of the measured force error over the whole run, N."""
        error = self.force_measured_n - desired_force_n
        return float(np.sqrt(np.mean(error * error)))


@dataclass(frozen=True)
class SineHead:
    """The head motion ``offset + sum_i A_i sin(w_i t + phi_i)``, from the kernel's program."""

    offset_mm: float
    terms: tuple[tuple[float, float, float], ...]  # (amplitude, angular frequency, phase)

    @classmethod
    def from_program(cls, head_p: NDArray[np.float64]) -> SineHead:
        """Read a ``SINES`` program; recorded head motion is not supported by the peers."""
        if head_p[head_program.PARAMS.kind] != head_program.SINES:
            raise ValueError("the peers only run sine head motion")
        terms = []
        for i in range(int(head_p[head_program.PARAMS.length])):
            base = head_program.PARAMS.terms + 3 * i
            terms.append((float(head_p[base]), float(head_p[base + 1]), float(head_p[base + 2])))
        return cls(float(head_p[head_program.PARAMS.offset]), tuple(terms))

    def position(self, t: float) -> float:
        """d(t) in mm."""
        d = self.offset_mm
        for amplitude, omega, phase in self.terms:
            d += amplitude * math.sin(omega * t + phase)
        return d


def quantise(value: float, step: float) -> float:
    """Round to the nearest multiple of ``step`` (no-op for ``step == 0``)."""
    if step > 0.0:
        return step * math.floor(value / step + 0.5)
    return value


@dataclass(frozen=True)
class Sensor:
    """``reading = quantise(true + bias + std * n)`` with ``n`` a standard normal draw."""

    noise_std: float
    resolution: float
    bias: float

    @classmethod
    def from_model(cls, model: SensorModel) -> Sensor:
        return cls(model.noise_std, model.resolution, model.bias)

    def read(self, true_value: float, standard_normal: float) -> float:
        """The reading for one sample."""
        return quantise(true_value + self.bias + self.noise_std * standard_normal, self.resolution)


@dataclass(frozen=True)
class StageSpec:
    """The stage's continuous model and its nonlinear terms (see ``headmotion.plant.stage``).

    The linear part is ``[x, v]' = A [x, v] + B w`` with the acceleration drive
    ``w = b (u - f(v))``; each peer discretises it (ZOH) with its own tools.
    """

    gain: float
    pole: float  # including viscous friction
    coulomb_forward: float
    coulomb_backward: float
    static_forward: float
    static_backward: float
    stribeck_velocity: float
    command_limit: float
    travel_min: float
    travel_max: float
    has_friction: bool

    @classmethod
    def from_model(cls, model: StageModel) -> StageSpec:
        has_friction = (
            max(
                model.coulomb_forward,
                model.coulomb_backward,
                model.static_forward,
                model.static_backward,
            )
            > 0.0
        )
        return cls(
            model.gain,
            model.effective_pole,
            model.coulomb_forward,
            model.coulomb_backward,
            model.static_forward,
            model.static_backward,
            model.stribeck_velocity,
            model.command_limit,
            model.travel_min,
            model.travel_max,
            has_friction,
        )

    def continuous(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``A`` and ``B`` of the linear part, input the acceleration drive."""
        return np.array([[0.0, 1.0], [0.0, -self.pole]]), np.array([[0.0], [1.0]])


class StageDynamics:
    """The stage sub-step, with the peer's ZOH matrices ``Ad`` (2x2) and ``Bd`` (2x1)."""

    def __init__(self, spec: StageSpec, ad: NDArray[np.float64], bd: NDArray[np.float64]) -> None:
        self.spec = spec
        self.a00, self.a01 = float(ad[0, 0]), float(ad[0, 1])
        self.a11 = float(ad[1, 1])
        self.b0, self.b1 = float(bd[0, 0]), float(bd[1, 0])

    def friction_voltage(self, v: float) -> float:
        """Sliding friction at ``v != 0`` as the voltage that cancels it."""
        s = self.spec
        ratio = v / s.stribeck_velocity
        stribeck = math.exp(-ratio * ratio)
        if v > 0.0:
            return s.coulomb_forward + (s.static_forward - s.coulomb_forward) * stribeck
        return -(s.coulomb_backward + (s.static_backward - s.coulomb_backward) * stribeck)

    def substep(self, x: float, v: float, command: float) -> tuple[float, float]:
        """One plant sub-step with the command held: the new ``(x, v)``."""
        s = self.spec
        u = min(max(command, -s.command_limit), s.command_limit)
        if s.has_friction:
            if v == 0.0:
                if -s.static_backward <= u <= s.static_forward:
                    return x, v  # stuck: friction balances the command
                friction_v = s.static_forward if u > 0.0 else -s.static_backward
            else:
                friction_v = self.friction_voltage(v)
            drive = s.gain * (u - friction_v)
        else:
            drive = s.gain * u
        v_new = self.a11 * v + self.b1 * drive
        x_new = self.a00 * x + self.a01 * v + self.b0 * drive
        if s.has_friction and v * v_new < 0.0:
            v_new = 0.0  # the velocity reversed inside the sub-step: the stage sticks
        if x_new > s.travel_max:
            return s.travel_max, 0.0
        if x_new < s.travel_min:
            return s.travel_min, 0.0
        return x_new, v_new


@dataclass(frozen=True)
class MembraneSpec:
    """The true membrane P_f(s) = num/den (N/mm) and whether contact can be lost."""

    numerator: tuple[float, ...]
    denominator: tuple[float, ...]
    one_sided: bool

    @classmethod
    def from_model(cls, model: MembraneModel) -> MembraneSpec:
        return cls(model.numerator, model.denominator, model.one_sided)


class MembraneDynamics:
    """The membrane at the sub-step, from the peer's discrete realisation ``(A, B, C, D)``."""

    def __init__(
        self,
        spec: MembraneSpec,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        c: NDArray[np.float64],
        d: float,
    ) -> None:
        self.one_sided = spec.one_sided
        self.a: Matrix = tuple(tuple(float(v) for v in row) for row in np.atleast_2d(a))
        self.b: Vector = tuple(float(v) for v in np.ravel(b))
        self.c: Vector = tuple(float(v) for v in np.ravel(c))
        self.d = float(d)
        self._a_matrix = np.atleast_2d(np.asarray(a, dtype=float))
        self._b_vector = np.ravel(np.asarray(b, dtype=float))

    @property
    def order(self) -> int:
        return len(self.b)

    def equilibrium(self, indentation: float) -> list[float]:
        """The state at rest under a constant indentation."""
        n = self.order
        x = np.linalg.solve(np.eye(n) - self._a_matrix, self._b_vector * indentation)
        return [float(v) for v in x]

    def force(self, state: list[float], indentation: float) -> float:
        """The contact force for the current state, clipped at zero when one-sided."""
        load = max(indentation, 0.0) if self.one_sided else indentation
        force = self.d * load
        for c_i, s_i in zip(self.c, state, strict=True):
            force += c_i * s_i
        if self.one_sided and (force < 0.0 or indentation <= 0.0):
            return 0.0
        return force

    def advance(self, state: list[float], indentation: float) -> list[float]:
        """One sub-step with the indentation held."""
        load = max(indentation, 0.0) if self.one_sided else indentation
        return [
            b_i * load + sum(a_ij * s_j for a_ij, s_j in zip(row, state, strict=True))
            for row, b_i in zip(self.a, self.b, strict=True)
        ]


class Plant:
    """Stage, membrane and head over one control period, as the kernel integrates them.

    The state is ``[x, v, membrane states...]``; the command is held over the period.
    """

    def __init__(
        self,
        stage: StageDynamics,
        membrane: MembraneDynamics,
        head: SineHead,
        control_period_s: float,
        substeps: int,
    ) -> None:
        self.stage = stage
        self.membrane = membrane
        self.head = head
        self.control_period_s = control_period_s
        self.substeps = substeps
        self.substep_s = control_period_s / substeps

    def outputs(self, t: float, state: list[float]) -> tuple[float, float]:
        """``(x, F_true)`` at the start of the period beginning at ``t``."""
        x = state[0]
        return x, self.membrane.force(state[2:], x - self.head.position(t))

    def advance(self, t: float, state: list[float], command: float) -> list[float]:
        """The state at ``t + Ts``, with ``command`` held from ``t``."""
        x, v = state[0], state[1]
        membrane_state = state[2:]
        head = self.head.position(t)
        h = self.substep_s
        for j in range(self.substeps):
            indentation_start = x - head
            x, v = self.stage.substep(x, v, command)
            head = self.head.position(t + (j + 1) * h)
            indentation_end = x - head
            membrane_state = self.membrane.advance(
                membrane_state, 0.5 * (indentation_start + indentation_end)
            )
        return [x, v, *membrane_state]


def limit_with_antiwindup(
    output: float, ki: float, integral_old: float, integral_new: float, low: float, high: float
) -> tuple[float, float]:
    """Limit ``output`` and hold the integral when it would wind further past the limit."""
    growth = ki * (integral_new - integral_old)
    if output > high:
        if growth > 0.0:
            output -= growth
            integral_new = integral_old
        output = min(output, high)
    elif output < low:
        if growth < 0.0:
            output -= growth
            integral_new = integral_old
        output = max(output, low)
    return output, integral_new


@dataclass(frozen=True)
class ForceController:
    """The PIDF of eq. (4), Tustin term by term, output limited with anti-windup.

    State: ``(integral of e, filtered derivative term, previous e)``.
    """

    kp: float
    ki: float
    derivative_a: float
    derivative_b: float
    ts: float
    out_min: float
    out_max: float

    @classmethod
    def from_params(cls, p: NDArray[np.float64]) -> ForceController:
        return cls(
            float(p[pid.PARAMS.kp]),
            float(p[pid.PARAMS.ki]),
            float(p[pid.PARAMS.derivative_a]),
            float(p[pid.PARAMS.derivative_b]),
            float(p[pid.PARAMS.ts]),
            float(p[pid.PARAMS.out_min]),
            float(p[pid.PARAMS.out_max]),
        )

    def step(
        self, state: list[float], error: float, feedforward: float
    ) -> tuple[float, list[float]]:
        """The limited ``feedforward + C_f(z) e`` and the next state."""
        integral_old, derivative_old, previous_error = state
        integral = integral_old + 0.5 * self.ts * (error + previous_error)
        derivative = self.derivative_a * derivative_old + self.derivative_b * (
            error - previous_error
        )
        output = feedforward + self.kp * error + self.ki * integral + derivative
        output, integral = limit_with_antiwindup(
            output, self.ki, integral_old, integral, self.out_min, self.out_max
        )
        return output, [integral, derivative, error]


@dataclass(frozen=True)
class MotionController:
    """The composite motion controller of eq. (1).

    State: ``(integral of e, rate, previous e, previous position, velocity estimate, k_s)``.
    """

    kp: float
    ki: float
    kd: float
    rate_a: float
    rate_b: float
    ts: float
    command_limit: float
    velocity_a: float
    friction_compensation: bool
    sigma: float
    delta: float
    sign_band: float
    sliding_mode: bool
    rho: float
    boundary: float
    k_max: float
    projection_width: float
    w_integral: float
    w_error: float
    w_rate: float

    @classmethod
    def from_params(cls, p: NDArray[np.float64]) -> MotionController:
        f = p[span(motion.MotionParams, "friction")]
        return cls(
            float(p[motion.PARAMS.kp]),
            float(p[motion.PARAMS.ki]),
            float(p[motion.PARAMS.kd]),
            float(p[motion.PARAMS.rate_a]),
            float(p[motion.PARAMS.rate_b]),
            float(p[motion.PARAMS.ts]),
            float(p[motion.PARAMS.command_limit]),
            float(p[motion.PARAMS.velocity_pole]),
            bool(f[friction.PARAMS.coulomb_enabled]),
            float(f[friction.PARAMS.sigma]),
            float(f[friction.PARAMS.delta]),
            1.0 / float(f[friction.PARAMS.inverse_sign_band]),
            bool(f[friction.PARAMS.sliding_enabled]),
            float(f[friction.PARAMS.rho]),
            float(f[friction.PARAMS.boundary]),
            float(f[friction.PARAMS.k_max]),
            float(f[friction.PARAMS.projection_width]),
            float(f[friction.PARAMS.weight_integral]),
            float(f[friction.PARAMS.weight_error]),
            float(f[friction.PARAMS.weight_rate]),
        )

    def coulomb_compensation(self, velocity: float) -> float:
        """``sigma sign(x') - delta |sign(x')|`` with sign ramped over the band."""
        if not self.friction_compensation:
            return 0.0
        direction = min(max(velocity / self.sign_band, -1.0), 1.0)
        return self.sigma * direction - self.delta * abs(direction)

    def sliding_mode_term(
        self, k_hat: float, integral: float, error: float, rate: float
    ) -> tuple[float, float]:
        """``k_s sat(s/phi)`` and the adapted ``k_s`` (dead zone, smooth projection)."""
        if not self.sliding_mode:
            return 0.0, k_hat
        s = self.w_integral * integral + self.w_error * error + self.w_rate * rate
        output = k_hat * min(max(s / self.boundary, -1.0), 1.0)
        excess = abs(s) - self.boundary
        if excess > 0.0:
            update = self.rho * excess
            if k_hat > self.k_max and update > 0.0:
                update *= max(0.0, 1.0 - (k_hat - self.k_max) / self.projection_width)
            elif k_hat < 0.0 and update < 0.0:
                update *= max(0.0, 1.0 + k_hat / self.projection_width)
            k_hat = min(k_hat + self.ts * update, self.k_max + self.projection_width)
        return output, k_hat

    def step(
        self, state: list[float], reference: float, position: float
    ) -> tuple[float, list[float]]:
        """The stage command (V) and the next state."""
        integral_old, rate_old, previous_error, previous_position, velocity_old, k_hat = state
        error = reference - position
        integral = integral_old + 0.5 * self.ts * (error + previous_error)
        rate = self.rate_a * rate_old + self.rate_b * (error - previous_error)
        raw_velocity = (position - previous_position) / self.ts
        velocity = self.velocity_a * velocity_old + (1.0 - self.velocity_a) * raw_velocity
        command = self.kp * error + self.ki * integral + self.kd * rate
        command += self.coulomb_compensation(velocity)
        switching, k_hat = self.sliding_mode_term(k_hat, integral, error, rate)
        command += switching
        command, integral = limit_with_antiwindup(
            command, self.ki, integral_old, integral, -self.command_limit, self.command_limit
        )
        return command, [integral, rate, error, position, velocity, k_hat]


@dataclass(frozen=True)
class ObserverSpec:
    """The DOB's two continuous filters, Q and Q P_fn^-1, and how to discretise them."""

    q_numerator: tuple[float, ...]
    q_denominator: tuple[float, ...]
    q_inverse_numerator: tuple[float, ...]
    q_inverse_denominator: tuple[float, ...]
    method: str  # "tustin" or "zoh"

    @classmethod
    def from_observer(cls, observer: DisturbanceObserver) -> ObserverSpec:
        num, den = observer.q_inverse_coefficients()
        return cls(
            tuple(observer.q_filter.numerator),
            tuple(observer.q_filter.denominator),
            tuple(num),
            tuple(den),
            observer.method,
        )


@dataclass(frozen=True)
class LoopSpec:
    """One scenario of the force+dob loop, as the peers need it."""

    control_period_s: float
    substeps: int
    desired_force_n: float
    stage: StageSpec
    membrane: MembraneSpec
    observer: ObserverSpec
    force_sensor: Sensor
    encoder: Sensor
    force_controller: ForceController
    motion_controller: MotionController
    head: SineHead
    seed: int
    # the equilibrium start
    position0_mm: float
    indentation0_mm: float
    measured_position0_mm: float
    measured_force0_n: float
    force_state0: tuple[float, ...]
    motion_state0: tuple[float, ...]

    @property
    def substep_s(self) -> float:
        return self.control_period_s / self.substeps

    @classmethod
    def from_scenario(cls, config: Config, arrays: ScenarioArrays) -> LoopSpec:
        """The spec of a scenario built by ``headmotion.sim.scenario.build_scenario``."""
        if arrays.mode != int(cascade.Mode.FORCE_DOB):
            raise ValueError("the peers implement the force+dob mode only")
        p, s = arrays.control_p, arrays.control_s
        head = SineHead.from_program(arrays.plant_p[span(plant.PlantParams, "head")])
        position0 = float(arrays.plant_s[plant.POSITION])
        force_state0 = s[span(cascade.CascadeState, "force")]
        desired_force = float(p[cascade.PARAMS.desired_force])
        return cls(
            control_period_s=config.simulation.control_period_s,
            substeps=config.simulation.plant_substeps,
            desired_force_n=desired_force,
            stage=StageSpec.from_model(StageModel.from_config(config)),
            membrane=MembraneSpec.from_model(MembraneModel.from_config(config)),
            observer=ObserverSpec.from_observer(DisturbanceObserver.from_config(config)),
            force_sensor=Sensor.from_model(SensorModel.force_sensor(config)),
            encoder=Sensor.from_model(SensorModel.encoder(config)),
            force_controller=ForceController.from_params(p[span(cascade.CascadeParams, "force")]),
            motion_controller=MotionController.from_params(
                p[span(cascade.CascadeParams, "motion")]
            ),
            head=head,
            seed=arrays.seed,
            position0_mm=position0,
            indentation0_mm=position0 - head.position(0.0),
            # the scenario starts the controller from these readings (see Cascade.initial_state)
            measured_position0_mm=float(s[cascade.STATE.hold_position]),
            measured_force0_n=desired_force - float(force_state0[pid.STATE.previous_error]),
            force_state0=tuple(float(v) for v in force_state0),
            motion_state0=tuple(float(v) for v in s[span(cascade.CascadeState, "motion")]),
        )


def noise_table(seed: int, n_steps: int) -> NDArray[np.float64]:
    """The kernel's sensor-noise draws, ``(n_steps, 2)``: force sensor, encoder.

    The peers receive these as an exogenous signal, computed before the timed run.
    """
    table = np.empty((n_steps, 2))
    for k in range(n_steps):
        table[k] = normal_pair(seed, k)
    return table
