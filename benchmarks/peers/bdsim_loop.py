"""The force+dob loop in bdsim: a block diagram on one 1 ms clock, run with ``BDSim.run``.

========================  =====================================================================
block                     bdsim primitive
========================  =====================================================================
``plant``                 custom ``SampledBlock``: stage + membrane + head over one period, 10
                          sub-steps (bdsim has no discretisation, so scipy's ZOH is used)
``noise``                 ``FUNCTION`` of ``TIME``: the sensor-noise table, one row per tick
``force_sensor``          ``FUNCTION``: bias, noise, quantisation
``encoder``               ``FUNCTION``
``q_position``            ``LTI_SS_S``: Q discretised with scipy (Tustin)
``q_force``               ``LTI_SS_S``: Q P_fn^-1 discretised with scipy (Tustin)
``observer``              ``SUM("+-")``: d_hat = Q x - Q P_fn^-1 F
``force_error``           ``CONSTANT`` and ``SUM("+-")``: e_f = F_ref - F
``force_controller``      custom ``SampledBlock`` with feedthrough: PIDF, limit, anti-windup
``motion_controller``     custom ``SampledBlock`` with feedthrough: PID + Coulomb + sliding mode
========================  =====================================================================

A continuous plant (bdsim's natural style, integrated by ``solve_ivp`` between ticks) cannot hold
the Karnopp stiction of the spec, so the plant is sampled like the controller. bdsim evaluates
tick n (at t = n Ts) from the state of sample n - 1, so blocks that read time use ``t - Ts``.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from .common import (
    ForceController,
    LoopSpec,
    MembraneDynamics,
    MotionController,
    Plant,
    StageDynamics,
    Trajectory,
)

try:
    import bdsim
    from bdsim.components import SampledBlock
except ImportError:  # an optional peer: the harness reports it as unavailable
    bdsim = None
    SampledBlock = object


def available() -> bool:
    """Whether bdsim can be imported."""
    return bdsim is not None


def version() -> str | None:
    """The installed bdsim version, if any."""
    if bdsim is None:
        return None
    from importlib.metadata import version as package_version

    return package_version("bdsim")


class PlantBlock(SampledBlock):  # type: ignore[misc,valid-type]
    """Stage, membrane and head, advanced one control period per tick."""

    nin = 1
    nout = 2

    def __init__(self, clock: Any, plant: Plant, x0: list[float], **blockargs: Any) -> None:
        super().__init__(clock=clock, x0=x0, nin=1, nout=2, **blockargs)
        self.plant = plant
        self.ts = plant.control_period_s

    def sample_time(self, t: float) -> float:
        """t_k of the state being held at bdsim time ``t`` (tick n = k + 1)."""
        return (round(t / self.ts) - 1) * self.ts

    def output(self, t: float, u: list[Any], x: NDArray[np.float64]) -> list[Any]:
        return list(self.plant.outputs(self.sample_time(t), x.tolist()))

    def next(self, t: float, u: list[Any], x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.array(self.plant.advance(self.sample_time(t), x.tolist(), float(u[0])))


class ControllerBlock(SampledBlock):  # type: ignore[misc,valid-type]
    """A two-input sampled controller: the PIDF (e_f, d_hat -> x_ref) or the composite motion
    controller (x_ref, x_meas -> u). ``controller.step(state, a, b)`` returns (output, state)."""

    nin = 2
    nout = 1

    def __init__(
        self,
        clock: Any,
        controller: ForceController | MotionController,
        x0: tuple[float, ...],
        **blockargs: Any,
    ) -> None:
        super().__init__(clock=clock, x0=x0, nin=2, nout=1, feedthrough=True, **blockargs)
        self.controller = controller

    def output(self, t: float, u: list[Any], x: NDArray[np.float64]) -> list[Any]:
        return [self.controller.step(x.tolist(), float(u[0]), float(u[1]))[0]]

    def next(self, t: float, u: list[Any], x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.array(self.controller.step(x.tolist(), float(u[0]), float(u[1]))[1])


def discretise(
    num: tuple[float, ...], den: tuple[float, ...], dt: float, method: str
) -> tuple[NDArray[np.float64], ...]:
    """``(A, B, C, D)`` of a continuous transfer function discretised by scipy."""
    a, b, c, d, _ = scipy.signal.cont2discrete(
        scipy.signal.tf2ss(list(num), list(den)), dt, method=method
    )
    return np.atleast_2d(a), np.atleast_2d(b), np.atleast_2d(c), np.atleast_2d(d)


def build_plant(spec: LoopSpec) -> Plant:
    """The plant with scipy's ZOH discretisation at the sub-step."""
    h = spec.substep_s
    a, b = spec.stage.continuous()
    ad, bd_, _, _, _ = scipy.signal.cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), h, "zoh")
    ma, mb, mc, md = discretise(spec.membrane.numerator, spec.membrane.denominator, h, "zoh")
    return Plant(
        StageDynamics(spec.stage, ad, bd_),
        MembraneDynamics(spec.membrane, ma, mb, mc, float(md.item())),
        spec.head,
        spec.control_period_s,
        spec.substeps,
    )


def _equilibrium(a: NDArray[np.float64], b: NDArray[np.float64], u: float) -> NDArray[np.float64]:
    """The state of a discrete system at rest under a constant input."""
    return np.linalg.solve(np.eye(a.shape[0]) - a, b.reshape(-1) * u)


class BdsimLoop:
    """The closed loop as one compiled bdsim block diagram; build once, run many times."""

    def __init__(self, spec: LoopSpec) -> None:
        if bdsim is None:
            raise RuntimeError("bdsim is not installed")
        self.spec = spec
        ts = spec.control_period_s
        self._noise = np.zeros((1, 2))
        # bdsim reads sys.argv unless told not to, and prints a banner and progress
        self.sim = bdsim.BDSim(
            sysargs=False,
            banner=False,
            graphics=False,
            animation=False,
            progress=False,
            quiet=True,
            toolboxes=False,
        )
        bd = self.sim.blockdiagram()
        clock = bd.clock(ts, unit="s")
        plant = build_plant(spec)
        self.plant = plant

        plant_block = PlantBlock(
            clock,
            plant,
            [spec.position0_mm, 0.0, *plant.membrane.equilibrium(spec.indentation0_mm)],
            bd=bd,
            name="plant",
        )

        def noise_at(t: float) -> list[float]:
            k = min(max(round(t / ts) - 1, 0), self._noise.shape[0] - 1)
            return [float(self._noise[k, 0]), float(self._noise[k, 1])]

        time_source = bd.TIME(name="time")
        noise = bd.FUNCTION(noise_at, nin=1, nout=2, name="noise")
        force_sensor = bd.FUNCTION(spec.force_sensor.read, nin=2, name="force_sensor")
        encoder = bd.FUNCTION(spec.encoder.read, nin=2, name="encoder")

        obs = spec.observer
        method = "bilinear" if obs.method == "tustin" else "zoh"
        qa, qb, qc, qd = discretise(obs.q_numerator, obs.q_denominator, ts, method)
        q_position = bd.LTI_SS_S(
            clock,
            A=qa,
            B=qb,
            C=qc,
            D=qd,
            x0=_equilibrium(qa, qb, spec.measured_position0_mm),
            name="q_position",
        )
        fa, fb, fc, fd = discretise(obs.q_inverse_numerator, obs.q_inverse_denominator, ts, method)
        q_force = bd.LTI_SS_S(
            clock,
            A=fa,
            B=fb,
            C=fc,
            D=fd,
            x0=_equilibrium(fa, fb, spec.measured_force0_n),
            name="q_force",
        )
        observer = bd.SUM("+-", name="observer")
        force_reference = bd.CONSTANT(spec.desired_force_n, name="force_reference")
        force_error = bd.SUM("+-", name="force_error")
        force_controller = ControllerBlock(
            clock, spec.force_controller, spec.force_state0, bd=bd, name="force_controller"
        )
        motion_controller = ControllerBlock(
            clock, spec.motion_controller, spec.motion_state0, bd=bd, name="motion_controller"
        )

        bd.connect(time_source, noise)
        bd.connect(plant_block[1], force_sensor[0])
        bd.connect(noise[0], force_sensor[1])
        bd.connect(plant_block[0], encoder[0])
        bd.connect(noise[1], encoder[1])
        bd.connect(encoder, q_position)
        bd.connect(force_sensor, q_force)
        bd.connect(q_position, observer[0])
        bd.connect(q_force, observer[1])
        bd.connect(force_reference, force_error[0])
        bd.connect(force_sensor, force_error[1])
        bd.connect(force_error, force_controller[0])
        bd.connect(observer, force_controller[1])
        bd.connect(force_controller, motion_controller[0])
        bd.connect(encoder, motion_controller[1])
        bd.connect(motion_controller, plant_block)
        with contextlib.redirect_stdout(io.StringIO()):
            bd.compile(report=False)
        self.diagram = bd
        self.watch = [plant_block[0], force_sensor[0]]

    def run(self, n_steps: int, noise: NDArray[np.float64]) -> Trajectory:
        """``n_steps`` control steps from the equilibrium start, with the given noise draws."""
        ts = self.spec.control_period_s
        self._noise = noise
        result = self.sim.run(self.diagram, T=n_steps * ts, watch=self.watch)
        times = np.asarray(result.t)
        watched = np.asarray(result.y)
        # one record per tick n = 1..N holds sample n - 1; drop the t = 0 pre-pass
        ticks = np.rint(times / ts).astype(int)
        rows = np.flatnonzero(np.r_[ticks[1:] != ticks[:-1], True] & (ticks >= 1))
        if rows.size != n_steps:
            raise RuntimeError(f"bdsim returned {rows.size} samples for {n_steps} steps")
        return Trajectory(
            position_mm=watched[rows, 0].astype(float),
            force_measured_n=watched[rows, 1].astype(float),
        )
