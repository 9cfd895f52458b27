"""The loops of Fig. 3 as python-control transfer functions, built from the same config.

The linear part of every block comes from the same objects the simulator packs
(:class:`~headmotion.plant.stage.StageModel`, the LQR gains, the PIDF, the Q-filter, P_fn and
the true P_f), so the frequency-domain predictions and the time-domain simulation cannot drift
apart. Friction, its compensation, the sliding-mode term, noise, quantisation, saturation and
contact loss are outside this linear picture.

With ``F = P_f (x - d)``, ``x = G_m x_ref`` and ``L = C_f G_m P_f``, the disturbance-to-force
responses are::

    none        F/D = -P_f
    force       F/D = -P_f / (1 + L)
    force+dob   F/D = -P_f (1 - G_m Q) / (1 - G_m Q + P_f G_m (C_f + Q P_fn^-1))

and the last equals ``-P_f (1 - G_m Q) / (1 + L)`` when ``P_f = P_fn``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np
from numpy.typing import ArrayLike, NDArray

from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.control.dob import QFilter
from headmotion.control.tuning import motion_gains

Complex = NDArray[np.complex128]


@dataclass(frozen=True)
class LoopModels:
    """Continuous transfer functions of every linear block in the cascade."""

    stage: ct.TransferFunction
    motion_controller: ct.TransferFunction
    force_controller: ct.TransferFunction
    nominal_membrane: ct.TransferFunction
    membrane: ct.TransferFunction
    q_filter: ct.TransferFunction

    @classmethod
    def from_config(cls, config: Config) -> LoopModels:
        """The linear loop models of ``config`` (true membrane with its stiffness ratio)."""
        s = ct.tf("s")
        stage = config.stage
        pole = stage.pole_rad_s + stage.gain_mm_per_v_s2 * stage.viscous_v_s_per_mm
        gains = motion_gains(config)
        tau = config.motion_controller.derivative_filter_s
        derivative = gains.kd * s / (tau * s + 1.0) if tau > 0.0 else gains.kd * s
        force = config.force_controller
        tf = force.derivative_filter_s
        force_derivative = (
            force.kd_mm_s_per_n * s / (tf * s + 1.0) if tf > 0.0 else force.kd_mm_s_per_n * s
        )
        num, den = config.membrane.true_coefficients()
        q = QFilter(config.dob.natural_frequency_hz, config.dob.quality_factor)
        return cls(
            stage=ct.tf([stage.gain_mm_per_v_s2], [1.0, pole, 0.0]),
            motion_controller=gains.kp + gains.ki / s + derivative,
            force_controller=force.kp_mm_per_n + force.ki_mm_per_n_s / s + force_derivative,
            nominal_membrane=ct.tf(
                config.membrane.nominal_numerator, config.membrane.nominal_denominator
            ),
            membrane=ct.tf(num, den),
            q_filter=q.transfer_function(),
        )

    def with_membrane(self, membrane: ct.TransferFunction) -> LoopModels:
        """The same loops acting on a different true membrane."""
        return LoopModels(
            self.stage,
            self.motion_controller,
            self.force_controller,
            self.nominal_membrane,
            membrane,
            self.q_filter,
        )

    @property
    def inner_open_loop(self) -> ct.TransferFunction:
        """C_m P_m."""
        return ct.minreal(self.motion_controller * self.stage, verbose=False)

    @property
    def inner_closed_loop(self) -> ct.TransferFunction:
        """G_m = C_m P_m / (1 + C_m P_m), eq. (2)."""
        return ct.feedback(self.inner_open_loop, 1)

    @property
    def outer_open_loop(self) -> ct.TransferFunction:
        """L = C_f G_m P_f (force control without the DOB)."""
        return ct.minreal(
            self.force_controller * self.inner_closed_loop * self.membrane, verbose=False
        )

    def position_reference_loop(self, mode: Mode) -> ct.TransferFunction:
        """The return ratio of the outer loop broken at the position reference x_ref.

        ``force``: C_f P_f G_m. ``force+dob``: G_m (C_f P_f + Q P_f / P_fn - Q), which holds the
        DOB's internal positive-feedback path; it reduces to the force-only loop when
        P_f = P_fn, and differs from it by ``G_m Q (P_f/P_fn - 1)`` otherwise.
        """
        gm = self.inner_closed_loop
        loop = self.force_controller * self.membrane
        if mode == Mode.FORCE_DOB:
            loop = loop + self.q_filter * self.membrane / self.nominal_membrane - self.q_filter
        elif mode != Mode.FORCE:
            raise ValueError("the outer loop exists only in modes force and force+dob")
        return ct.minreal(gm * loop, verbose=False)

    def closed_loop(self, mode: Mode) -> ct.StateSpace:
        """The whole loop as one state-space system, built block by block.

        Inputs ``[d, n]`` (head motion, mm; force-sensor noise, N); outputs ``[F, x_ref,
        estimate_error]`` (true force, N; position reference, mm; d_hat - d, mm). The DOB runs
        in every mode; it feeds x_ref only in ``force+dob``.
        """
        feedforward = 1.0 if mode == Mode.FORCE_DOB else 0.0
        force_gain = 0.0 if mode == Mode.NONE else 1.0
        blocks = [
            ct.ss(self.inner_closed_loop, inputs="x_ref", outputs="x"),
            ct.ss(self.force_controller, inputs="force_error", outputs="u_f"),
            ct.ss(self.membrane, inputs="indentation", outputs="F"),
            ct.ss(self.q_filter, inputs="x", outputs="q_x"),
            ct.ss(
                ct.minreal(self.q_filter / self.nominal_membrane, verbose=False),
                inputs="F_measured",
                outputs="q_f",
            ),
            ct.summing_junction(["x", "-d"], "indentation"),
            ct.summing_junction(["F", "n"], "F_measured"),
            ct.summing_junction(["-F_measured"], "force_error"),
            ct.summing_junction(["q_x", "-q_f"], "d_hat"),
            ct.summing_junction(["d_hat", "-d"], "estimate_error"),
            ct.ss(
                [], [], [], [[force_gain, feedforward]], inputs=["u_f", "d_hat"], outputs="x_ref"
            ),
        ]
        return ct.interconnect(blocks, inputs=["d", "n"], outputs=["F", "x_ref", "estimate_error"])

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
        pf, gm, cf, q, pfn = r["P_f"], r["G_m"], r["C_f"], r["Q"], r["P_fn"]
        if mode == Mode.NONE:
            return -pf
        if mode == Mode.FORCE:
            return -pf / (1.0 + cf * gm * pf)
        residual = 1.0 - gm * q
        return -pf * residual / (residual + pf * gm * (cf + q / pfn))

    def estimation_error(self, frequency_hz: ArrayLike) -> Complex:
        """(d_hat - d)/D(j w) with the DOB compensating (mode ``force+dob``)."""
        r = self.responses(frequency_hz)
        gm, cf, q, pfn = r["G_m"], r["C_f"], r["Q"], r["P_fn"]
        force = self.disturbance_to_force(Mode.FORCE_DOB, frequency_hz)
        position = -gm * (cf + q / pfn) * force / (1.0 - gm * q)
        return q * position - q * force / pfn - 1.0

    def sine_rms(self, mode: Mode, frequency_hz: float, amplitude_mm: float) -> float:
        """Steady-state RMS force error for a sine head motion: ``|F/D| A / sqrt(2)``, N."""
        gain = abs(self.disturbance_to_force(mode, frequency_hz)[0])
        return float(gain * amplitude_mm / math.sqrt(2.0))

    def estimation_rms_um(self, frequency_hz: float, amplitude_mm: float) -> float:
        """Steady-state RMS of ``d_hat - d`` for a sine head motion, in µm."""
        gain = abs(self.estimation_error(frequency_hz)[0])
        return float(1000.0 * gain * amplitude_mm / math.sqrt(2.0))
