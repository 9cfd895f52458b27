"""The loops of Fig. 3 as python-control transfer functions, built from the same config.

The linear part of every block comes from the same objects the simulator packs
(:class:`~headmotion.plant.stage.StageModel`, the LQR gains, the PIDF, the estimators and
feed-forwards of :mod:`headmotion.control.compensators`, P_fn and the true P_f), so the
frequency-domain predictions and the time-domain simulation cannot drift apart. Friction, its
compensation, the sliding-mode term, noise, quantisation, saturation and contact loss are
outside this linear picture; the adaptive canceller is analysed frozen at
``[compensators] afc_nominal_hz``, where it is the linear filter ``sum g s/(s^2 + (h w)^2)``
in parallel with C_f.

With ``F = P_f (x - d)``, ``x = G_m x_ref``, ``L = C_f G_m P_f`` and, in a compensating mode,
``d_hat = E_x x - E_F F`` fed forward through ``H``, the disturbance-to-force responses are::

    none        F/D = -P_f
    force       F/D = -P_f / (1 + L)
    compensating
                F/D = -P_f (1 - G_m H E_x) / (1 - G_m H E_x + P_f G_m (C_f + H E_F))

which for the paper's DOB (``E_x = Q``, ``E_F = Q/P_fn``, ``H = 1``) is
``-P_f (1 - G_m Q) / (1 - G_m Q + P_f G_m (C_f + Q P_fn^-1))``, and equals
``-P_f (1 - G_m Q) / (1 + L)`` when ``P_f = P_fn``.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import control as ct
import numpy as np
from numpy.typing import ArrayLike, NDArray

from headmotion.config import Config
from headmotion.control.cascade import Cascade, Mode
from headmotion.control.dob import QFilter
from headmotion.control.motion import MotionController, closed_motion_loop
from headmotion.control.pid import PIDF
from headmotion.plant.stage import StageModel

Complex = NDArray[np.complex128]
MEMO_SIZE = 16
"""Configurations whose loop models are kept (:func:`_per_configuration`)."""
TRUE_MEMBRANE = {"stiffness_ratio", "damping_scale"}
"""The ``[membrane]`` fields that make the true P_f: nothing else in the loops depends on them."""
_MEMO: OrderedDict[tuple[str, bool], LoopModels] = OrderedDict()


def _per_configuration(build: Callable[..., LoopModels]) -> Callable[..., LoopModels]:
    """Build :class:`LoopModels` once per configuration (one build solves the LQR about seven
    times and realises every mode's blocks: about 0.5 s).

    The memo is keyed by the configuration's JSON without the true membrane, which is put on
    the models afresh at every call: the controller is built from the nominal P_fn, so no
    block but P_f depends on it, and the robustness map, which varies only P_f, builds the
    blocks once.
    """

    @functools.wraps(build)
    def from_config(
        cls: type[LoopModels], config: Config, with_compensators: bool = True
    ) -> LoopModels:
        key = (config.model_dump_json(exclude={"membrane": TRUE_MEMBRANE}), with_compensators)
        models = _MEMO.get(key)
        if models is None:
            models = build(cls, config, with_compensators)
            _MEMO[key] = models
            if len(_MEMO) > MEMO_SIZE:
                _MEMO.popitem(last=False)
        else:
            _MEMO.move_to_end(key)
        num, den = config.membrane.true_coefficients()
        return models.with_membrane(ct.tf(num, den))

    return from_config


@dataclass(frozen=True)
class CompensatorBlocks:
    """The linear blocks of a compensating mode: ``d_hat = E_x x - E_F F``, ``H`` on the
    estimate, and any extra controller in parallel with C_f on the force error."""

    position_filter: ct.TransferFunction
    force_filter: ct.TransferFunction
    feedforward: ct.TransferFunction
    learning: ct.TransferFunction | None = None


@dataclass(frozen=True)
class LoopModels:
    """Continuous transfer functions of every linear block in the cascade."""

    stage: ct.TransferFunction
    motion_controller: ct.TransferFunction
    force_controller: ct.TransferFunction
    nominal_membrane: ct.TransferFunction
    membrane: ct.TransferFunction
    q_filter: ct.TransferFunction
    compensators: dict[Mode, CompensatorBlocks] = field(default_factory=dict)

    @classmethod
    @_per_configuration
    def from_config(cls, config: Config, with_compensators: bool = True) -> LoopModels:
        """The linear loop models of ``config`` (true membrane with its stiffness ratio).

        Every block is the transfer function its own model gives (the stage's, the motion
        controller's, the PIDF's, the estimators' and feed-forwards'), so the analysis and the
        simulator read one set of models.

        Parameters
        ----------
        config
            The configuration.
        with_compensators
            Also build the blocks of every compensating mode (the paper's DOB among them);
            without, only ``force+dob`` can be analysed.

        Returns
        -------
        LoopModels
            The models.
        """
        force = config.force_controller
        force_controller = PIDF(
            kp=force.kp_mm_per_n,
            ki=force.ki_mm_per_n_s,
            kd=force.kd_mm_s_per_n,
            tf=force.derivative_filter_s,
            ts=config.simulation.control_period_s,
        )
        num, den = config.membrane.true_coefficients()
        q = QFilter(config.dob.natural_frequency_hz, config.dob.quality_factor)
        nominal = ct.tf(config.membrane.nominal_numerator, config.membrane.nominal_denominator)
        models = cls(
            stage=StageModel.from_config(config).transfer_function(),
            motion_controller=MotionController.from_config(config).pid_transfer_function(),
            force_controller=force_controller.transfer_function(),
            nominal_membrane=nominal,
            membrane=ct.tf(num, den),
            q_filter=q.transfer_function(),
            compensators={
                Mode.FORCE_DOB: CompensatorBlocks(
                    q.transfer_function(),
                    ct.minreal(q.transfer_function() / nominal, verbose=False),
                    ct.tf([1.0], [1.0]),
                )
            },
        )
        if not with_compensators:
            return models
        motion_loop = models.inner_closed_loop
        blocks = {}
        for mode in Mode:
            if not mode.compensates:
                continue
            cascade = Cascade.from_config(config, mode, motion_loop=motion_loop)
            position_filter, force_filter = cascade.observer.transfer_functions()
            blocks[mode] = CompensatorBlocks(
                position_filter,
                force_filter,
                ct.tf(list(cascade.feedforward[0]), list(cascade.feedforward[1])),
                cascade.canceller.transfer_function(config.compensators.afc_nominal_hz)
                if cascade.canceller is not None
                else None,
            )
        return replace(models, compensators=blocks)

    def with_membrane(self, membrane: ct.TransferFunction) -> LoopModels:
        """The same loops acting on a different true membrane."""
        return replace(self, membrane=membrane)

    def blocks(self, mode: Mode) -> CompensatorBlocks:
        """The blocks of compensating ``mode``."""
        try:
            return self.compensators[mode]
        except KeyError:
            raise ValueError(f"mode {mode.label} has no compensator blocks here") from None

    def effective_force_controller(self, mode: Mode) -> ct.TransferFunction:
        """C_f, plus the canceller frozen at its nominal frequency in ``force+dob3+lead+afc``."""
        if mode.compensates and self.blocks(mode).learning is not None:
            return self.force_controller + self.blocks(mode).learning
        return self.force_controller

    @property
    def inner_open_loop(self) -> ct.TransferFunction:
        """C_m P_m."""
        return ct.minreal(self.motion_controller * self.stage, verbose=False)

    @property
    def inner_closed_loop(self) -> ct.TransferFunction:
        """G_m = C_m P_m / (1 + C_m P_m), eq. (2)."""
        return closed_motion_loop(self.motion_controller, self.stage)

    @property
    def outer_open_loop(self) -> ct.TransferFunction:
        """L = C_f G_m P_f (force control without the DOB)."""
        return ct.minreal(
            self.force_controller * self.inner_closed_loop * self.membrane, verbose=False
        )

    def position_reference_loop(self, mode: Mode) -> ct.TransferFunction:
        """The return ratio of the outer loop broken at the position reference x_ref.

        ``force``: C_f P_f G_m. Compensating: ``G_m (C_f P_f + H E_F P_f - H E_x)``, which
        holds the estimator's internal positive-feedback path (for the DOB: ``G_m (C_f P_f +
        Q P_f / P_fn - Q)``); it reduces to the force-only loop when the estimator's model is
        exact (``E_F P_f = E_x``), and differs from it by ``G_m H (E_F P_f - E_x)`` otherwise.
        """
        gm = self.inner_closed_loop
        if mode == Mode.FORCE:
            loop = self.force_controller * self.membrane
        elif mode.compensates:
            blocks = self.blocks(mode)
            loop = (
                self.effective_force_controller(mode) * self.membrane
                + blocks.feedforward * blocks.force_filter * self.membrane
                - blocks.feedforward * blocks.position_filter
            )
        else:
            raise ValueError("the outer loop exists only in the force modes")
        return ct.minreal(gm * loop, verbose=False)

    def closed_loop(self, mode: Mode) -> ct.StateSpace:
        """The whole loop as one state-space system, built block by block.

        Inputs ``[d, n]`` (head motion, mm; force-sensor noise, N); outputs ``[F, x_ref,
        estimate_error]`` (true force, N; position reference, mm; d_hat - d, mm). The
        estimator runs in every mode (the paper's DOB outside the compensating modes); it
        feeds x_ref only in a compensating mode.
        """
        blocks = self.blocks(mode if mode.compensates else Mode.FORCE_DOB)
        feedforward = 1.0 if mode.compensates else 0.0
        force_gain = 0.0 if mode == Mode.NONE else 1.0
        controller = (
            self.effective_force_controller(mode) if mode.compensates else (self.force_controller)
        )
        parts = [
            ct.ss(self.inner_closed_loop, inputs="x_ref", outputs="x"),
            ct.ss(controller, inputs="force_error", outputs="u_f"),
            ct.ss(self.membrane, inputs="indentation", outputs="F"),
            ct.ss(blocks.position_filter, inputs="x", outputs="q_x"),
            ct.ss(blocks.force_filter, inputs="F_measured", outputs="q_f"),
            ct.ss(blocks.feedforward, inputs="d_hat", outputs="u_ff"),
            ct.summing_junction(["x", "-d"], "indentation"),
            ct.summing_junction(["F", "n"], "F_measured"),
            ct.summing_junction(["-F_measured"], "force_error"),
            ct.summing_junction(["q_x", "-q_f"], "d_hat"),
            ct.summing_junction(["d_hat", "-d"], "estimate_error"),
            ct.ss([], [], [], [[force_gain, feedforward]], inputs=["u_f", "u_ff"], outputs="x_ref"),
        ]
        return ct.interconnect(parts, inputs=["d", "n"], outputs=["F", "x_ref", "estimate_error"])

    def responses(self, frequency_hz: ArrayLike) -> dict[str, Complex]:
        """Frequency responses of every block at ``frequency_hz``."""
        jw = 2j * math.pi * np.atleast_1d(np.asarray(frequency_hz, dtype=float))
        cm_pm = np.asarray(self.motion_controller(jw) * self.stage(jw))
        return {
            "P_m": np.asarray(self.stage(jw)),
            "C_m": np.asarray(self.motion_controller(jw)),
            "G_m": cm_pm / (1.0 + cm_pm),
            "C_f": np.asarray(self.force_controller(jw)),
            "P_fn": np.asarray(self.nominal_membrane(jw)),
            "P_f": np.asarray(self.membrane(jw)),
            "Q": np.asarray(self.q_filter(jw)),
        }

    def disturbance_to_force(self, mode: Mode, frequency_hz: ArrayLike) -> Complex:
        """F/D(j w) for ``mode``, N/mm."""
        r = self.responses(frequency_hz)
        pf, gm, cf = r["P_f"], r["G_m"], r["C_f"]
        if mode == Mode.NONE:
            return -pf
        if mode == Mode.FORCE:
            return -pf / (1.0 + cf * gm * pf)
        ex, ef, h, cf = self._compensator_responses(mode, frequency_hz)
        residual = 1.0 - gm * h * ex
        return -pf * residual / (residual + pf * gm * (cf + h * ef))

    def _compensator_responses(
        self, mode: Mode, frequency_hz: ArrayLike
    ) -> tuple[Complex, Complex, Complex, Complex]:
        jw = 2j * math.pi * np.atleast_1d(np.asarray(frequency_hz, dtype=float))
        blocks = self.blocks(mode)
        return (
            np.asarray(blocks.position_filter(jw)),
            np.asarray(blocks.force_filter(jw)),
            np.asarray(blocks.feedforward(jw)),
            np.asarray(self.effective_force_controller(mode)(jw)),
        )

    def estimation_error(self, frequency_hz: ArrayLike, mode: Mode = Mode.FORCE_DOB) -> Complex:
        """(d_hat - d)/D(j w) with ``mode`` compensating (default ``force+dob``)."""
        r = self.responses(frequency_hz)
        gm = r["G_m"]
        ex, ef, h, cf = self._compensator_responses(mode, frequency_hz)
        force = self.disturbance_to_force(mode, frequency_hz)
        position = -gm * (cf + h * ef) * force / (1.0 - gm * h * ex)
        return ex * position - ef * force - 1.0

    def sine_rms(self, mode: Mode, frequency_hz: float, amplitude_mm: float) -> float:
        """Steady-state RMS force error for a sine head motion: ``|F/D| A / sqrt(2)``, N."""
        gain = abs(self.disturbance_to_force(mode, frequency_hz)[0])
        return float(gain * amplitude_mm / math.sqrt(2.0))

    def estimation_rms_um(
        self, frequency_hz: float, amplitude_mm: float, mode: Mode = Mode.FORCE_DOB
    ) -> float:
        """Steady-state RMS of ``d_hat - d`` for a sine head motion, in µm."""
        gain = abs(self.estimation_error(frequency_hz, mode)[0])
        return float(1000.0 * gain * amplitude_mm / math.sqrt(2.0))
