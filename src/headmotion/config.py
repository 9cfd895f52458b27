"""The validated configuration tree: every number the simulator, controller and analysis use.

One pydantic v2 model, stored as TOML. Unknown keys are rejected. Every field carries its unit
and its source (an equation or table of the paper, or an assumption explained in
``docs/assumptions.md``), and ``headmotion config show`` prints both as comments.

Two presets exist:

``paper`` (the default)
    A digital twin of the paper's mock-up: the published gains and models plus friction, sensor
    noise and resolution, one-sided contact and a membrane that differs from the nominal model.
``ideal``
    A linear version of the same loop: no friction and no friction compensation, no sliding-mode
    term, no noise or quantisation, a membrane equal to P_fn, no contact loss and no saturation.
    Its sine responses equal the frequency-domain prediction.

Examples
--------
>>> from headmotion.config import load_config
>>> config = load_config(preset="ideal")
>>> config.force_controller.kp_mm_per_n
0.58
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomlkit
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from headmotion.errors import UserError

MAX_PLANT_SUBSTEPS = 50
"""The simulator stores fused membrane gains for each sub-step of a control period."""
PRESET_NAMES: tuple[str, ...] = ("paper", "ideal")


def param(default: Any, unit: str, source: str, description: str, **constraints: Any) -> Any:
    """A config field with its unit and its source recorded for ``config show``."""
    return Field(
        default,
        description=description,
        json_schema_extra={"unit": unit, "source": source},
        **constraints,
    )


class Section(BaseModel):
    """A config section: unknown keys are errors and values are immutable once validated."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=True)


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


class SimulationConfig(Section):
    """Sampling and integration of the closed loop."""

    control_period_s: float = param(
        0.001, "s", "assumption A1", "controller sample time Ts", gt=0.0, le=0.1
    )
    plant_substeps: int = param(
        10,
        "-",
        "assumption A1",
        "plant integration sub-steps per control period",
        ge=1,
        le=MAX_PLANT_SUBSTEPS,
    )
    seed: int = param(1, "-", "assumption", "seed of the sensor-noise streams", ge=0)

    @field_validator("control_period_s")
    @classmethod
    def _period_finite(cls, value: float) -> float:
        return _finite("control_period_s", value)


class StageConfig(Section):
    """The USM stage: P_m(s) = gain / (s (s + pole)) mm/V, with friction and limits."""

    gain_mm_per_v_s2: float = param(
        2000.0, "mm/(V s^2)", "assumption A2", "numerator b of P_m(s) = b/(s(s+a))", gt=0.0
    )
    pole_rad_s: float = param(
        500.0, "rad/s", "assumption A2", "stage lag pole a of P_m(s) = b/(s(s+a))", ge=0.0
    )
    coulomb_forward_v: float = param(
        0.40,
        "V",
        "assumption A3",
        "Coulomb friction moving toward the patient (x increasing)",
        ge=0,
    )
    coulomb_backward_v: float = param(
        0.50, "V", "assumption A3", "Coulomb friction moving away from the patient", ge=0.0
    )
    static_forward_v: float = param(
        0.48, "V", "assumption A3", "breakaway (static) friction toward the patient", ge=0.0
    )
    static_backward_v: float = param(
        0.60, "V", "assumption A3", "breakaway (static) friction away from the patient", ge=0.0
    )
    stribeck_velocity_mm_s: float = param(
        0.05, "mm/s", "assumption A3", "Stribeck velocity of the static-to-Coulomb decay", gt=0.0
    )
    viscous_v_s_per_mm: float = param(
        0.0, "V s/mm", "assumption A3", "viscous friction beyond the modelled pole", ge=0.0
    )
    command_limit_v: float = param(
        10.0, "V", "assumption A4", "symmetric saturation of the stage command u", gt=0.0
    )
    travel_min_mm: float = param(-10.0, "mm", "assumption A4", "lower end of stage travel")
    travel_max_mm: float = param(10.0, "mm", "assumption A4", "upper end of stage travel")

    @model_validator(mode="after")
    def _check(self) -> StageConfig:
        if not self.travel_min_mm < self.travel_max_mm:
            raise ValueError(
                f"stage.travel_min_mm = {self.travel_min_mm} must be below "
                f"stage.travel_max_mm = {self.travel_max_mm}"
            )
        for direction in ("forward", "backward"):
            static = getattr(self, f"static_{direction}_v")
            coulomb = getattr(self, f"coulomb_{direction}_v")
            if static < coulomb:
                raise ValueError(
                    f"stage.static_{direction}_v = {static} must be at least "
                    f"stage.coulomb_{direction}_v = {coulomb} (breakaway is never below sliding)"
                )
        return self

    @property
    def top_speed_mm_s(self) -> float:
        """The speed at full command, friction neglected: ``command_limit * gain / pole``."""
        if self.pole_rad_s <= 0.0:
            return math.inf
        return self.command_limit_v * self.gain_mm_per_v_s2 / self.pole_rad_s

    @property
    def has_friction(self) -> bool:
        """Whether any friction term is non-zero."""
        return (
            max(
                self.coulomb_forward_v,
                self.coulomb_backward_v,
                self.static_forward_v,
                self.static_backward_v,
            )
            > 0.0
        )


class MembraneConfig(Section):
    """The membrane (eardrum or mock PE membrane): F = P_f (x - d), one-sided."""

    nominal_numerator: list[float] = param(
        [24.27, 35.87], "N/mm", "paper eq. (8)", "numerator of P_fn(s), highest power first"
    )
    nominal_denominator: list[float] = param(
        [1.0, 7.683, 19.0], "-", "paper eq. (8)", "denominator of P_fn(s), highest power first"
    )
    stiffness_ratio: float = param(
        0.8, "-", "assumption A5", "true membrane P_f = ratio * P_fn (DC stiffness ratio)", gt=0.0
    )
    damping_scale: float = param(
        1.0, "-", "assumption A5", "scales the damping term of P_f's denominator", gt=0.0
    )
    one_sided: bool = param(
        True, "-", "design notes", "the tube can push but not pull: F >= 0, contact can be lost"
    )

    @field_validator("nominal_numerator", "nominal_denominator")
    @classmethod
    def _coefficients(cls, value: list[float]) -> list[float]:
        if not value or not all(math.isfinite(c) for c in value):
            raise ValueError(f"coefficients must be a non-empty list of finite numbers: {value}")
        if value[0] == 0.0:
            raise ValueError(f"the leading coefficient must be non-zero: {value}")
        return value

    @model_validator(mode="after")
    def _check(self) -> MembraneConfig:
        num, den = self.nominal_numerator, self.nominal_denominator
        if len(den) - len(num) != 1:
            raise ValueError(
                "membrane: P_fn must have relative degree 1 (numerator one order below the "
                f"denominator), got numerator {num} and denominator {den}"
            )
        if len(den) > 6:
            raise ValueError(f"membrane.nominal_denominator: order {len(den) - 1} exceeds 5")
        if np.any(np.roots(den).real >= 0.0):
            raise ValueError(f"membrane.nominal_denominator = {den}: P_fn must be stable")
        if len(num) > 1 and np.any(np.roots(num).real >= 0.0):
            raise ValueError(
                f"membrane.nominal_numerator = {num}: P_fn must be minimum phase, "
                "since the DOB inverts it"
            )
        if num[-1] / den[-1] <= 0.0:
            raise ValueError("membrane: P_fn must have a positive DC stiffness")
        return self

    @property
    def nominal_dc_stiffness_n_per_mm(self) -> float:
        """DC gain of P_fn in N/mm."""
        return self.nominal_numerator[-1] / self.nominal_denominator[-1]

    def true_coefficients(self) -> tuple[list[float], list[float]]:
        """Numerator and denominator of the true membrane P_f.

        The DC stiffness is ``stiffness_ratio`` times that of P_fn. The damping scale multiplies
        the s-coefficient of the denominator (for a second-order P_fn, the damping ratio).
        """
        num = [self.stiffness_ratio * c for c in self.nominal_numerator]
        den = list(self.nominal_denominator)
        if len(den) >= 2:
            den[-2] *= self.damping_scale
        return num, den


class ForceSensorConfig(Section):
    """The force sensor in the tool set."""

    noise_std_n: float = param(
        0.001, "N", "assumption A6", "white measurement noise, one standard deviation", ge=0.0
    )
    resolution_n: float = param(
        0.0001, "N", "assumption A6", "quantisation step of the force reading (0 = none)", ge=0.0
    )
    bias_n: float = param(0.0, "N", "assumption A6", "constant offset of the reading")


class EncoderConfig(Section):
    """The stage's linear encoder."""

    resolution_mm: float = param(
        0.0001, "mm", "assumption A7", "quantisation step of the position reading (0 = none)", ge=0
    )
    noise_std_mm: float = param(
        0.0, "mm", "assumption A7", "white position noise, one standard deviation", ge=0.0
    )


class MotionControllerConfig(Section):
    """The composite motion controller of eq. (1): LQR-tuned PID, friction compensation, ASMC."""

    lqr_state_weights: list[float] = param(
        [25600.0, 1529.0, 0.019073],
        "-",
        "assumption A2",
        "diagonal of the LQR state weight Q for E = [int e, e, de/dt]",
    )
    lqr_input_weight: float = param(1.0, "-", "assumption A2", "LQR input weight R", gt=0.0)
    derivative_filter_s: float = param(
        0.0,
        "s",
        "assumption A8",
        "time constant of the derivative filter (0 = backward difference)",
        ge=0.0,
    )
    friction_compensation: bool = param(
        True, "-", "paper eq. (1)", "add the asymmetric Coulomb compensation"
    )
    sigma_v: float = param(
        0.45, "V", "paper eq. (1), assumption A3", "sigma of the Coulomb compensation", ge=0.0
    )
    delta_v: float = param(0.05, "V", "paper eq. (1), assumption A3", "delta (asymmetry) term")
    velocity_filter_s: float = param(
        0.005, "s", "assumption A8", "low-pass time constant of the velocity estimate", ge=0.0
    )
    sign_band_mm_s: float = param(
        0.05, "mm/s", "assumption A8", "velocity band of the smoothed sign(x_dot)", gt=0.0
    )
    sliding_mode: bool = param(True, "-", "paper eq. (1)", "add the adaptive sliding-mode term")
    adaptive_gain: float = param(
        2.0, "1/s", "assumption A9", "rho_1, adaptation rate of k_s", ge=0.0
    )
    boundary_layer_v: float = param(
        0.3, "V", "assumption A9", "boundary layer of sign(E^T P B) against chattering", gt=0.0
    )
    switching_gain_initial_v: float = param(0.0, "V", "assumption A9", "initial k_s", ge=0.0)
    switching_gain_max_v: float = param(
        0.3, "V", "assumption A9", "upper bound of k_s kept by the projection", ge=0.0
    )
    projection_width_v: float = param(
        0.03, "V", "assumption A9", "width of the smooth projection's boundary band", gt=0.0
    )

    @field_validator("lqr_state_weights")
    @classmethod
    def _weights(cls, value: list[float]) -> list[float]:
        if len(value) != 3 or any(not math.isfinite(w) or w < 0.0 for w in value):
            raise ValueError(f"must be three finite non-negative weights, got {value}")
        if value[0] <= 0.0:
            raise ValueError("the integral-state weight must be positive")
        return value

    @model_validator(mode="after")
    def _check(self) -> MotionControllerConfig:
        if self.switching_gain_initial_v > self.switching_gain_max_v:
            raise ValueError(
                "motion_controller.switching_gain_initial_v = "
                f"{self.switching_gain_initial_v} must not exceed switching_gain_max_v = "
                f"{self.switching_gain_max_v}"
            )
        return self


class ForceControllerConfig(Section):
    """The PIDF force controller of eq. (4)."""

    kp_mm_per_n: float = param(0.58, "mm/N", "paper eq. (4)", "proportional gain K_pf", ge=0.0)
    ki_mm_per_n_s: float = param(6.72, "mm/(N s)", "paper eq. (4)", "integral gain K_if", ge=0.0)
    kd_mm_s_per_n: float = param(0.00724, "mm s/N", "paper eq. (4)", "derivative gain K_df", ge=0.0)
    derivative_filter_s: float = param(
        0.0171, "s", "paper eq. (4)", "derivative filter time constant T_f", ge=0.0
    )
    desired_force_n: float = param(0.04, "N", "paper §4", "desired contact force", gt=0.0)

    @model_validator(mode="after")
    def _check(self) -> ForceControllerConfig:
        if self.ki_mm_per_n_s <= 0.0:
            raise ValueError(
                f"force_controller.ki_mm_per_n_s = {self.ki_mm_per_n_s} must be > 0: the "
                "force loop needs integral action to hold the desired force"
            )
        return self


class DobConfig(Section):
    """The disturbance observer of eq. (9) with the Q-filter of eq. (10)."""

    natural_frequency_hz: float = param(
        4.0, "Hz", "paper §4", "natural frequency f_n of Q(s)", gt=0.0
    )
    quality_factor: float = param(0.707, "-", "paper §4", "quality factor q of Q(s)", gt=0.0)
    discretization: Literal["tustin", "zoh"] = param(
        "tustin", "-", "design notes", "method that turns Q and Q/P_fn into difference equations"
    )
    disturbance_bandwidth_hz: float = param(
        0.1, "Hz", "paper §4 (from ref. [13])", "head-motion bandwidth, for Remark 1", gt=0.0
    )

    @field_validator("natural_frequency_hz", "quality_factor")
    @classmethod
    def _finite_positive(cls, value: float) -> float:
        return _finite("value", value)


class CompensatorConfig(Section):
    """The compensators beyond the paper (docs/compensators.md): a third-order binomial Q, the
    inverse of the motion loop on the feed-forward, a Kalman estimator of the head motion and an
    adaptive canceller of quasi-periodic motion."""

    binomial_frequency_hz: float = param(
        4.0,
        "Hz",
        "assumption A21",
        "1/(2 pi tau) of the binomial Q3 = (3 tau s + 1)/(tau s + 1)^3 (the paper's Q is 4 Hz)",
        gt=0.0,
    )
    lead_rolloff_hz: float = param(
        40.0,
        "Hz",
        "assumption A21",
        "first-order roll-off that makes the inverse of the motion loop G_m proper",
        gt=0.0,
    )
    kalman_bandwidth_hz: float = param(
        3.0,
        "Hz",
        "assumption A21",
        "bandwidth of the Kalman estimator: its process/measurement intensity ratio is "
        "(2 pi f)^6 / P_fn(0)^2 for a head motion with white jerk",
        gt=0.0,
    )
    contact_threshold_n: float = param(
        0.005,
        "N",
        "assumption A21",
        "measured force below which our modes hold their feed-forward (contact lost)",
        ge=0.0,
    )
    seek_speed_mm_s: float = param(
        2.0,
        "mm/s",
        "assumption A21",
        "out of contact, the speed at which our modes' feed-forward seeks the membrane",
        ge=0.0,
    )
    engage_s: float = param(
        0.5,
        "s",
        "assumption A21",
        "after the touch, the time over which our modes fade their feed-forward in",
        gt=0.0,
    )
    indentation_floor_mm: float = param(
        0.005,
        "mm",
        "assumption A21",
        "our modes keep x_ref at least this far past the estimated membrane (the whole "
        "feed-forward), except for engage_s after a lost contact came back (0: off)",
        ge=0.0,
    )
    afc_gain_mm_per_n_s: float = param(
        5.0,
        "mm/(N s)",
        "assumption A21",
        "adaptation gain g of the adaptive canceller, per harmonic: g s / (s^2 + w^2) frozen",
        gt=0.0,
    )
    afc_harmonics: int = param(
        2, "-", "assumption A21", "harmonics of the estimated frequency it cancels", ge=1, le=4
    )
    afc_min_hz: float = param(
        0.1,
        "Hz",
        "assumption A21",
        "lowest head-motion frequency it follows (slower breathing than 6 per minute is "
        "left to the estimator and the lead)",
        gt=0.0,
    )
    afc_max_hz: float = param(
        1.0, "Hz", "assumption A21", "highest head-motion frequency it follows", gt=0.0
    )
    afc_hysteresis_mm: float = param(
        0.02,
        "mm",
        "assumption A21",
        "band around the estimate's mean that a zero crossing must cross (noise immunity)",
        gt=0.0,
    )
    afc_limit_mm: float = param(
        3.0, "mm", "assumption A21", "largest amplitude per harmonic it may learn", gt=0.0
    )
    afc_leakage_per_s: float = param(
        0.02,
        "1/s",
        "assumption A21",
        "leakage of the learned amplitudes: what it learned fades when the motion changes",
        ge=0.0,
    )
    afc_nominal_hz: float = param(
        0.25,
        "Hz",
        "assumption A21",
        "frequency at which headmotion design analyses the canceller, frozen (respiration)",
        gt=0.0,
    )

    @model_validator(mode="after")
    def _check(self) -> CompensatorConfig:
        if self.afc_min_hz >= self.afc_max_hz:
            raise ValueError(
                f"compensators.afc_min_hz = {self.afc_min_hz} must be below afc_max_hz = "
                f"{self.afc_max_hz}"
            )
        return self


class ExperimentConfig(Section):
    """The paper's sine tests (Tables 1-2, Fig. 5)."""

    frequencies_hz: list[float] = param(
        [0.05, 0.1, 0.2], "Hz", "paper Tables 1-2", "sine frequencies of the head motion"
    )
    amplitudes_mm: list[float] = param(
        [0.5, 1.0], "mm", "paper Tables 1-2", "sine amplitudes of the head motion"
    )
    duration_s: float = param(60.0, "s", "assumption A10", "length of each run", gt=0.0)
    window_start_s: float = param(
        20.0, "s", "assumption A10", "start of the steady-state metrics window", ge=0.0
    )
    fig5_frequency_hz: float = param(0.1, "Hz", "paper Fig. 5", "sine frequency of Fig. 5", gt=0)
    fig5_amplitude_mm: float = param(1.0, "mm", "paper Fig. 5", "sine amplitude of Fig. 5", gt=0)

    @field_validator("frequencies_hz", "amplitudes_mm")
    @classmethod
    def _positive_list(cls, value: list[float]) -> list[float]:
        if not value or any(not math.isfinite(v) or v <= 0.0 for v in value):
            raise ValueError(f"must be a non-empty list of positive finite numbers, got {value}")
        return value

    @property
    def sine_cases(self) -> list[tuple[float, float]]:
        """The (frequency, amplitude) sine cases, in the paper's order."""
        return [(f, a) for f in self.frequencies_hz for a in self.amplitudes_mm]

    @model_validator(mode="after")
    def _check(self) -> ExperimentConfig:
        if not self.window_start_s < self.duration_s:
            raise ValueError(
                f"experiment.window_start_s = {self.window_start_s} must be below "
                f"experiment.duration_s = {self.duration_s}"
            )
        return self


class DesignConfig(Section):
    """Frequency-domain design and robustness analysis (``headmotion design``)."""

    frequency_min_hz: float = param(0.01, "Hz", "assumption A11", "low end of the Bode grid", gt=0)
    frequency_max_hz: float = param(
        200.0, "Hz", "assumption A11", "high end of the Bode grid (below Nyquist)", gt=0.0
    )
    frequency_points: int = param(300, "-", "assumption A11", "points of the Bode grid", ge=10)
    tracking_tolerance: float = param(
        0.1,
        "-",
        "assumption A11",
        "|1 - G_m| allowed in the band where G_m is taken as 1 (Remark 2)",
        gt=0.0,
        lt=1.0,
    )
    estimation_error_target: float = param(
        0.05,
        "-",
        "assumption A11",
        "largest |1 - Q| at the disturbance bandwidth a proposed Q-filter may have",
        gt=0.0,
        lt=1.0,
    )
    q_candidates: list[float] = param(
        [0.5, 0.707, 1.0], "-", "assumption A11", "quality factors compared by design q-filter"
    )
    stiffness_ratio_range: list[float] = param(
        [0.25, 4.0], "-", "issue 3", "range of k in P_f = k P_fn for the robustness map"
    )
    stiffness_points: int = param(13, "-", "assumption A11", "k values (log-spaced)", ge=2)
    damping_scale_range: list[float] = param(
        [0.05, 4.0], "-", "assumption A11", "range of the membrane damping scale in the map"
    )
    damping_points: int = param(9, "-", "assumption A11", "damping values (log-spaced)", ge=2)
    cross_check_points: list[list[float]] = param(
        [[1.0, 1.0], [0.5, 0.5], [2.0, 2.0], [4.0, 0.25], [0.25, 1.0], [0.25, 0.05], [0.25, 0.1]],
        "-",
        "assumption A11",
        "(k, damping scale) pairs re-run in the simulator to check the map",
    )

    @field_validator("q_candidates")
    @classmethod
    def _q_candidates(cls, value: list[float]) -> list[float]:
        if not value or any(not math.isfinite(q) or q <= 0.0 for q in value):
            raise ValueError(f"must be a non-empty list of positive quality factors, got {value}")
        return value

    @field_validator("stiffness_ratio_range", "damping_scale_range")
    @classmethod
    def _range(cls, value: list[float]) -> list[float]:
        if len(value) != 2 or not 0.0 < value[0] < value[1] or not math.isfinite(value[1]):
            raise ValueError(f"must be [low, high] with 0 < low < high, got {value}")
        return value

    @field_validator("cross_check_points")
    @classmethod
    def _points(cls, value: list[list[float]]) -> list[list[float]]:
        for point in value:
            if len(point) != 2 or any(not math.isfinite(v) or v <= 0.0 for v in point):
                raise ValueError(f"each point must be [k, damping scale] > 0, got {point}")
        return value

    @model_validator(mode="after")
    def _check(self) -> DesignConfig:
        if not self.frequency_min_hz < self.frequency_max_hz:
            raise ValueError(
                f"design.frequency_min_hz = {self.frequency_min_hz} must be below "
                f"design.frequency_max_hz = {self.frequency_max_hz}"
            )
        return self


class ProcedureConfig(Section):
    """The five-step working process of Fig. 2: (a) initialization to (e) release."""

    initial_gap_mm: float = param(
        1.5,
        "mm",
        "assumption A12",
        "tube-to-membrane gap where the support arm leaves the tube",
        gt=0,
    )
    standoff_settle_s: float = param(
        0.2, "s", "assumption A12", "hold at the standoff before the self-test", ge=0.0
    )
    self_test_s: float = param(
        0.2, "s", "assumption A12", "force-zero and noise measurement window of the self-test", gt=0
    )
    force_zero_max_n: float = param(
        0.02, "N", "assumption A12", "largest force zero (tare) the self-test accepts", gt=0.0
    )
    noise_max_n: float = param(
        0.005, "N", "assumption A12", "largest force noise (std) the self-test accepts", gt=0.0
    )
    encoder_test_mm: float = param(
        0.05, "mm", "assumption A12", "self-test move away from the patient and back", gt=0.0
    )
    encoder_test_tolerance_mm: float = param(
        0.01, "mm", "assumption A12", "how close the encoder must come to each test position", gt=0
    )
    encoder_test_timeout_s: float = param(
        1.0, "s", "assumption A12", "time allowed for the encoder self-test", gt=0.0
    )
    approach_speed_mm_s: float = param(
        1.0, "mm/s", "assumption A12", "bounded speed of the touch-detection approach", gt=0.0
    )
    touch_threshold_n: float = param(
        0.01, "N", "assumption A12", "measured force that detects the touch", gt=0.0
    )
    touch_timeout_s: float = param(
        6.0, "s", "assumption A12", "time allowed from the start of the approach to the touch", gt=0
    )
    touch_hold_force_n: float = param(
        0.015,
        "N",
        "assumption A12b",
        "light force held after the touch while the estimator learns the head motion",
        gt=0.0,
    )
    touch_learn_s: float = param(
        0.0,
        "s",
        "assumption A12b",
        "hold at touch_hold_force_n after the touch, at least one head period (0: step to "
        "the working force at once, as before issue 17)",
        ge=0.0,
    )
    touch_ramp_s: float = param(
        1.0,
        "s",
        "assumption A12b",
        "raised-cosine ramp from touch_hold_force_n to the working force after the hold",
        gt=0.0,
    )
    settle_band_n: float = param(
        0.015,
        "N",
        "assumption A12",
        "|F - F_ref| band that must hold for the dwell before myringotomy and insertion",
        gt=0.0,
    )
    settle_dwell_s: float = param(
        0.5, "s", "assumption A12", "time the force error must stay inside the band", gt=0.0
    )
    settle_timeout_s: float = param(
        5.0, "s", "assumption A12", "time allowed for one dwell to complete", gt=0.0
    )
    myringotomy_dwell_s: float = param(
        0.1, "s", "assumption A13", "time the cutter stays out to complete the incision", ge=0
    )
    insertion_depth_mm: float = param(
        0.1, "mm", "assumption A12", "advance of the holder relative to the membrane", gt=0.0
    )
    insertion_speed_mm_s: float = param(
        0.1, "mm/s", "assumption A12", "bounded speed of the insertion advance", gt=0.0
    )
    insertion_hold_s: float = param(
        0.2, "s", "assumption A12", "hold at full depth before release", ge=0.0
    )
    withdraw_speed_mm_s: float = param(
        8.0,
        "mm/s",
        "assumption A12",
        "bounded speed of the withdrawal to the standoff: above the envelope's fastest head, "
        "2 pi 0.5 Hz x 2 mm = 6.3 mm/s, which a position-controlled withdrawal must outrun",
        gt=0.0,
    )
    position_tolerance_mm: float = param(
        0.005, "mm", "assumption A12", "how close the stage must come to a standoff target", gt=0
    )
    resume_dwell_s: float = param(
        0.3, "s", "assumption A14", "force error inside the band that resumes a paused step", gt=0
    )
    pause_timeout_s: float = param(
        2.0, "s", "assumption A14", "longest pause before the procedure aborts", gt=0.0
    )
    max_pauses: int = param(3, "-", "assumption A14", "pauses allowed before aborting", ge=0)
    max_recoveries: int = param(
        2,
        "-",
        "assumption A12c",
        "re-touches after a force trip or a settle timeout before the incision (0: none)",
        ge=0,
    )
    recovery_wait_s: float = param(
        1.0,
        "s",
        "assumption A12c",
        "wait off the membrane before a re-touch: past the envelope's slowest startle (0.3 s)",
        gt=0.0,
    )
    relative_motion_max_mm: float = param(
        0.05,
        "mm",
        "paper §2 (ref. [13]), assumption A14",
        "success: largest tube/membrane relative motion during (c)-(d)",
        gt=0.0,
    )
    contact_force_min_n: float = param(
        0.005, "N", "paper §2 (ref. [13]), assumption A14", "success: least force in (c)-(d)", ge=0
    )
    contact_force_max_n: float = param(
        0.28, "N", "paper §2 (ref. [13]), assumption A14", "success: largest force in (c)-(d)", gt=0
    )
    timeout_s: float = param(
        30.0, "s", "assumption A12", "longest simulated procedure, start to end", gt=0.0
    )
    head_motion: str = param(
        "sine:0.05:0.5",
        "-",
        "paper Tables 1-2 (the gentlest case), assumption A12",
        "head motion of `headmotion procedure` when --head-motion is not given",
    )
    recommended_mode: str = param(
        "force+dob3+lead+afc",
        "-",
        "docs/results.md, `headmotion success-rate --runs 50 --seed 1` (issue 17)",
        "the compensation mode `--mode best` selects: robustly stable, never below the paper's "
        "force+DOB in any case of the study beyond the 95% interval, the most successes",
    )


class CutterConfig(Section):
    """The cutter-retraction (CR) mechanism: a timed actuator moving the cutter in the tube.

    Positions are of the cutter tip relative to the tube tip, positive toward the patient.
    """

    home_mm: float = param(
        -3.0, "mm", "assumption A13", "fully inside the holder (the tube is released)"
    )
    in_tube_mm: float = param(-0.3, "mm", "assumption A13", "just inside the tube (holds the tube)")
    out_mm: float = param(1.0, "mm", "assumption A13", "out of the tube: the incision depth", gt=0)
    speed_mm_s: float = param(5.0, "mm/s", "assumption A13", "speed of the CR mechanism", gt=0.0)
    tolerance_mm: float = param(
        0.02, "mm", "assumption A13", "how close the cutter must come to its target", gt=0.0
    )
    move_timeout_s: float = param(
        1.5, "s", "assumption A13", "time allowed for one cutter move", gt=0.0
    )

    @model_validator(mode="after")
    def _check(self) -> CutterConfig:
        if not self.home_mm < self.in_tube_mm < 0.0 < self.out_mm:
            raise ValueError(
                f"cutter: need home_mm < in_tube_mm < 0 < out_mm, got {self.home_mm}, "
                f"{self.in_tube_mm}, {self.out_mm}"
            )
        return self


class SupervisorConfig(Section):
    """The safety supervisor between the controller and the stage, run at every sample."""

    force_limit_n: float = param(
        0.5, "N", "assumption A15", "safety limit of the true contact force", gt=0.0
    )
    force_trip_n: float = param(
        0.32, "N", "assumption A15", "measured force that trips RETRACT", gt=0.0
    )
    force_trip_horizon_s: float = param(
        0.05,
        "s",
        "assumption A15",
        "the trip compares the force extrapolated this far ahead along its rate",
        ge=0.0,
    )
    force_rate_filter_s: float = param(
        0.01, "s", "assumption A15", "time constant of the force-rate low-pass", gt=0.0
    )
    sensor_range_n: float = param(
        2.0, "N", "assumption A6", "force-sensor range: readings beyond +-range are invalid", gt=0
    )
    nominal_noise_n: float = param(
        0.001,
        "N",
        "assumption A16",
        "the force sensor's specified noise, the innovation scale until the self-test",
        gt=0.0,
    )
    stuck_detection: bool = param(
        True,
        "-",
        "assumption A16",
        "identical readings mean a stuck sensor (off only for a noise-free ideal sensor)",
    )
    innovation_sigmas: float = param(
        8.0,
        "-",
        "assumption A16",
        "force innovation threshold in units of its noise (from the self-test)",
        gt=0.0,
    )
    innovation_floor_n: float = param(
        0.008, "N", "assumption A16", "least force innovation threshold", gt=0.0
    )
    separation_speed_mm_s: float = param(
        0.5,
        "mm/s",
        "assumption A16",
        "backing-away speed above which a fall of the force to zero is taken as separation",
        gt=0.0,
    )
    stuck_samples: int = param(
        25, "samples", "assumption A16", "identical force readings that mean a stuck sensor", ge=2
    )
    max_missing_samples: int = param(
        3,
        "samples",
        "assumption A16",
        "consecutive rejected readings after which the quantity is unknown",
        ge=1,
    )
    encoder_jump_mm: float = param(
        0.06,
        "mm",
        "assumption A16",
        "position change per sample beyond the stage's reach (40 mm/s at 1 kHz is 0.04 mm)",
        gt=0.0,
    )
    overrun_factor: float = param(
        1.5, "-", "assumption A17", "a sample period beyond this many Ts is an overrun", gt=1.0
    )
    max_gap_s: float = param(
        0.02, "s", "assumption A17", "a single gap between samples that trips", gt=0.0
    )
    max_overruns: int = param(
        3, "-", "assumption A17", "overruns within the window that trip", ge=1
    )
    overrun_window_s: float = param(
        1.0, "s", "assumption A17", "window over which overruns are counted", gt=0.0
    )
    saturation_samples: int = param(
        200, "samples", "assumption A17", "samples at the command limit that trip", ge=1
    )
    stall_voltage_v: float = param(
        1.0,
        "V",
        "assumption A17",
        "command beyond breakaway (A3) that must move a healthy stage",
        gt=0.0,
    )
    stall_samples: int = param(
        50, "samples", "assumption A17", "samples beyond the stall voltage with no motion", ge=2
    )
    stall_motion_mm: float = param(
        0.0005, "mm", "assumption A17", "motion over the stall window that counts as moving", gt=0
    )
    contact_min_n: float = param(
        0.005, "N", "assumption A14", "measured force below which contact is lost", ge=0.0
    )
    contact_lost_samples: int = param(
        20, "samples", "assumption A14", "samples below contact_min_n that mean contact lost", ge=1
    )
    follow_band_n: float = param(
        0.025,
        "N",
        "assumption A14",
        "|F - F_ref| beyond which the loop is not following the head",
        gt=0.0,
    )
    follow_samples: int = param(
        20, "samples", "assumption A14", "samples beyond the band that raise the alarm", ge=1
    )
    retract_speed_mm_s: float = param(
        30.0, "mm/s", "assumption A18", "bounded speed of RETRACT", gt=0.0
    )
    retract_distance_mm: float = param(
        5.0, "mm", "assumption A18", "least distance RETRACT moves back from where it began", gt=0
    )
    retract_timeout_s: float = param(
        2.0, "s", "assumption A18", "RETRACT not complete by then falls to DISABLE", gt=0.0
    )
    innovation_clip_sigmas: float = param(
        5.0,
        "-",
        "assumption A25",
        "a one-step innovation beyond this many of its standard deviations is suspect: it "
        "may not bend the prediction",
        gt=0.0,
    )
    innovation_repair_sigmas: float = param(
        3.0,
        "-",
        "assumption A25",
        "a one-step innovation beyond this many of its standard deviations is checked against "
        "the next reading, and repaired if it was a spike",
        gt=0.0,
    )
    variance_window_samples: int = param(
        200, "samples", "assumption A25", "window of the force-noise variance test", ge=20
    )
    variance_sigmas: float = param(
        6.0,
        "-",
        "assumption A25",
        "the variance test trips this many chi-square standard deviations above the mean",
        gt=0.0,
    )
    force_mean_filter_s: float = param(
        0.05,
        "s",
        "assumption A25",
        "time constant of the force mean (negative-force test) and of the channel difference",
        gt=0.0,
    )
    negative_force_sigmas: float = param(
        6.0,
        "-",
        "assumption A25",
        "a mean force below minus this many of its standard deviations is a sensor fault",
        gt=0.0,
    )
    disagree_sigmas: float = param(
        6.0,
        "-",
        "assumption A25",
        "the two force channels disagree beyond this many standard deviations of their "
        "difference (plus the calibration tolerance)",
        gt=0.0,
    )


class SafetyConfig(Section):
    """The specified envelope the safety checks are designed for, and the hardware measures.

    Both hardware measures, the second force channel and the passive breakaway mount, are off
    by default, like the paper's mock-up.
    """

    head_envelope_mm: float = param(
        2.0, "mm", "issue 16", "largest head-motion amplitude the device is specified for", gt=0.0
    )
    stiffness_envelope: list[float] = param(
        [0.5, 2.0], "-", "issue 16", "membrane stiffness between patients, as a factor on P_fn"
    )
    noise_envelope: list[float] = param(
        [0.5, 2.0], "-", "issue 16", "force-sensor noise between units, as a factor"
    )
    travel_margin_mm: float = param(
        0.1,
        "mm",
        "assumption A25",
        "margin of the travel bounds beyond the envelope's (the stage's tracking error)",
        ge=0.0,
    )
    second_sensor: bool = param(
        False, "-", "assumption A26", "a second, diverse force channel, cross-checked"
    )
    second_sensor_noise_n: float = param(
        0.001, "N", "assumption A26", "the second channel's white noise (one std)", gt=0
    )
    second_sensor_resolution_n: float = param(
        0.0001, "N", "assumption A26", "the second channel's quantisation step (0 = none)", ge=0.0
    )
    gain_tolerance: float = param(
        0.05,
        "-",
        "assumption A26",
        "relative calibration tolerance between the two force channels",
        ge=0.0,
    )
    breakaway: bool = param(
        False,
        "-",
        "assumption A27",
        "a passive breakaway mount between the tube and the stage (needs membrane.one_sided)",
    )
    breakaway_force_n: float = param(
        0.4,
        "N",
        "assumption A27",
        "the force at which the breakaway mount slides: above supervisor.force_trip_n, below "
        "supervisor.force_limit_n",
        gt=0.0,
    )

    @field_validator("stiffness_envelope", "noise_envelope")
    @classmethod
    def _envelope(cls, value: list[float]) -> list[float]:
        if len(value) != 2 or not 0.0 < value[0] <= value[1] or not math.isfinite(value[1]):
            raise ValueError(f"must be [low, high] with 0 < low <= high, got {value}")
        return value


class RuntimeConfig(Section):
    """The real-time runtime, its logs, and the simulated device (``device-sim``)."""

    watchdog_ms: float = param(
        20.0,
        "ms",
        "assumption A20",
        "device side: no valid command for this long and the drive retracts by itself",
        gt=0.0,
    )
    watchdog_retract_v: float = param(
        3.0, "V", "assumption A20", "the drive's own retract command, away from the patient", gt=0
    )
    watchdog_retract_mm: float = param(
        5.0, "mm", "assumption A20", "how far the drive's own retract backs away", gt=0.0
    )
    watchdog_retract_timeout_s: float = param(
        2.0,
        "s",
        "assumption A20",
        "device side: the drive's own retract ends after this long even if it has not backed "
        "watchdog_retract_mm (a stuck stage), and the drive is turned off",
        gt=0.0,
    )
    late_margin: float = param(
        0.8,
        "-",
        "assumption A20",
        "a sample is late when it answers more than this many periods after its command; "
        "the loop waits for it until 0.9 periods",
        gt=0.0,
        lt=0.9,
    )
    answer_timeout_s: float = param(
        2.0, "s", "assumption A20", "how long the runtime waits for the device to pair", gt=0.0
    )
    silence_timeout_s: float = param(
        1.0,
        "s",
        "assumption A20",
        "no sample for this long and the run ends: the device is gone",
        gt=0,
    )
    end_timeout_s: float = param(
        3.0, "s", "assumption A20", "time given to the closing retract at the end of a run", gt=0.0
    )
    log_ring_samples: int = param(
        16384, "samples", "assumption A20", "buffer between the loop and the log writer", ge=1024
    )
    log_flush_s: float = param(
        0.1, "s", "issue 8", "the time series log is flushed to disk at least this often", gt=0.0
    )
    log_reserve_bytes: int = param(
        262144, "bytes", "assumption A20", "space kept for safety events on a full disk", ge=4096
    )
    status_interval_s: float = param(
        0.25, "s", "assumption A20", "refresh of the status line", gt=0.0
    )
    telemetry_rate_hz: float = param(
        50.0,
        "Hz",
        "assumption A23",
        "rate of the telemetry headmotion run publishes: the control rate over a whole number",
        gt=0.0,
    )
    telemetry_high_water: int = param(
        50,
        "messages",
        "assumption A23",
        "telemetry messages queued per subscriber; past that a slow subscriber loses them",
        ge=1,
    )
    command_max_bytes: int = param(
        256,
        "bytes",
        "assumption A23",
        "longest request the command channel reads; a longer one is rejected",
        ge=64,
    )


FAULT_KINDS: tuple[str, ...] = (
    "nan",
    "inf",
    "spike",
    "stuck",
    "dropout",
    "encoder-jump",
    "overrun",
    "stall",
    "force-bias",
    "startle",
    "gain",
    "drift",
    "stuck-noisy",
    "noise",
    "encoder-dropout",
    "encoder-scale",
    "encoder-drift",
)
"""The fault kinds of ``--fault`` and of the campaign, in the order of issues 7 and 16."""

FAULT_RANGE_FIELDS: dict[str, str] = {
    "nan": "nan_samples",
    "inf": "inf_samples",
    "spike": "spike_n",
    "stuck": "stuck_s",
    "dropout": "dropout_samples",
    "encoder-jump": "encoder_jump_mm",
    "overrun": "overrun_ms",
    "stall": "stall_s",
    "force-bias": "force_bias_n",
    "startle": "startle_mm",
    "gain": "gain_factor",
    "drift": "drift_n_per_s",
    "stuck-noisy": "stuck_noisy_s",
    "noise": "noise_factor",
    "encoder-dropout": "encoder_dropout_samples",
    "encoder-scale": "encoder_scale_factor",
    "encoder-drift": "encoder_drift_mm_per_s",
}
"""The ``[faults]`` key holding each kind's magnitude range."""


class FaultCampaignConfig(Section):
    """Fault injection: magnitudes the campaign draws from, and the detection budgets.

    Magnitude ranges are ``[low, high]`` of the absolute value; the campaign draws the sign
    where the kind has one. A ``--fault`` without a magnitude takes the middle of the range.
    """

    nan_samples: list[float] = param(
        [1.0, 50.0], "samples", "assumption A19", "consecutive NaN force readings"
    )
    inf_samples: list[float] = param(
        [1.0, 50.0], "samples", "assumption A19", "consecutive infinite force readings"
    )
    dropout_samples: list[float] = param(
        [1.0, 50.0], "samples", "assumption A19", "consecutive missing force samples"
    )
    spike_n: list[float] = param([0.05, 1.0], "N", "assumption A19", "one-sample force spike")
    stuck_s: list[float] = param(
        [0.2, 5.0], "s", "assumption A19", "how long the force reading stays frozen"
    )
    encoder_jump_mm: list[float] = param(
        [0.1, 2.0], "mm", "assumption A19", "lasting jump of the encoder reading"
    )
    overrun_ms: list[float] = param(
        [2.0, 50.0], "ms", "assumption A19", "how late one controller sample is"
    )
    stall_s: list[float] = param(
        [0.1, 1.0], "s", "assumption A19", "how long the stage does not respond"
    )
    force_bias_n: list[float] = param(
        [0.03, 0.3], "N", "assumption A19", "lasting step bias of the force reading"
    )
    startle_mm: list[float] = param(
        [0.5, 3.0], "mm", "assumption A19", "size of a startle (a sudden lasting head motion)"
    )
    gain_factor: list[float] = param(
        [0.2, 0.8], "-", "assumption A19", "force-sensor gain as a factor on its own (a loss)"
    )
    drift_n_per_s: list[float] = param(
        [0.005, 0.3], "N/s", "assumption A19", "rate of a drifting force bias"
    )
    stuck_noisy_s: list[float] = param(
        [0.2, 5.0], "s", "assumption A19", "how long the force reading stays frozen, with noise"
    )
    noise_factor: list[float] = param(
        [1.2, 5.0], "-", "assumption A19", "force-sensor noise as a factor on its own"
    )
    encoder_dropout_samples: list[float] = param(
        [1.0, 50.0], "samples", "assumption A19", "consecutive missing encoder samples"
    )
    encoder_scale_factor: list[float] = param(
        [1.05, 1.25], "-", "assumption A19", "encoder scale as a factor on the stage's motion"
    )
    encoder_drift_mm_per_s: list[float] = param(
        [0.01, 2.0], "mm/s", "assumption A19", "rate of a drifting encoder offset"
    )
    startle_rise_s: list[float] = param(
        [0.1, 0.3], "s", "issue 7", "time a startle takes (a smooth step)"
    )
    startle_speed_fraction: float = param(
        0.8,
        "-",
        "assumption A19",
        "the campaign draws startles whose peak speed pi A / (2 T) is at most this fraction "
        "of the stage's top speed",
        gt=0.0,
    )
    detection_budget_samples: dict[str, int] = param(
        {
            "nan": 0,
            "inf": 0,
            "spike": 0,
            "stuck": 25,
            "dropout": 0,
            "encoder-jump": 0,
            "overrun": 0,
            "stall": 60,
            "force-bias": 0,
            "startle": 300,
            "gain": 1000,
            "drift": 1000,
            "stuck-noisy": 1000,
            "noise": 400,
            "encoder-dropout": 0,
            "encoder-scale": 1000,
            "encoder-drift": 1000,
        },
        "samples",
        "assumption A19",
        "largest allowed delay from injection to the first alarm, per fault kind",
    )

    envelope_ranges: dict[str, list[float]] = param(
        {
            "nan": [1.0, 200.0],
            "inf": [1.0, 200.0],
            "spike": [0.002, 1.0],
            "stuck": [0.02, 10.0],
            "dropout": [1.0, 200.0],
            "encoder-jump": [0.005, 2.0],
            "overrun": [1.0, 100.0],
            "stall": [0.02, 5.0],
            "force-bias": [0.002, 0.3],
            "startle": [0.2, 3.0],
            "gain": [0.2, 3.0],
            "drift": [0.002, 0.5],
            "stuck-noisy": [0.1, 10.0],
            "noise": [1.05, 5.0],
            "encoder-dropout": [1.0, 200.0],
            "encoder-scale": [0.8, 1.25],
            "encoder-drift": [0.005, 2.0],
        },
        "-",
        "issue 16",
        "the full-envelope campaign's magnitude ranges, from well below each check's "
        "threshold to far above it (each in its kind's unit)",
    )

    @field_validator("envelope_ranges")
    @classmethod
    def _envelope_ranges(cls, value: dict[str, list[float]]) -> dict[str, list[float]]:
        missing = [kind for kind in FAULT_KINDS if kind not in value]
        unknown = sorted(set(value) - set(FAULT_KINDS))
        if missing or unknown:
            raise ValueError(
                f"needs a range for every fault kind (missing {missing}, unknown {unknown})"
            )
        for kind, pair in value.items():
            if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
                raise ValueError(f"{kind}: must be [low, high] of finite numbers, got {pair}")
            if not 0.0 < pair[0] <= pair[1]:
                raise ValueError(f"{kind}: must be [low, high] with 0 < low <= high, got {pair}")
        return value

    @field_validator(*FAULT_RANGE_FIELDS.values(), "startle_rise_s")
    @classmethod
    def _range(cls, value: list[float]) -> list[float]:
        if len(value) != 2 or not all(math.isfinite(v) for v in value):
            raise ValueError(f"must be [low, high] of finite numbers, got {value}")
        if not 0.0 < value[0] <= value[1]:
            raise ValueError(f"must be [low, high] with 0 < low <= high, got {value}")
        return value

    @field_validator("detection_budget_samples")
    @classmethod
    def _budgets(cls, value: dict[str, int]) -> dict[str, int]:
        unknown = sorted(set(value) - set(FAULT_KINDS))
        if unknown:
            raise ValueError(
                f"unknown fault kind {unknown[0]!r} (allowed: {', '.join(FAULT_KINDS)})"
            )
        missing = [kind for kind in FAULT_KINDS if kind not in value]
        if missing:
            raise ValueError(f"needs a budget for every fault kind; missing {', '.join(missing)}")
        if any(budget < 0 for budget in value.values()):
            raise ValueError(f"budgets must be >= 0 samples, got {value}")
        return value

    def envelope_range(self, kind: str) -> tuple[float, float]:
        """The ``[low, high]`` the full-envelope campaign draws a kind's magnitude from
        (log-uniformly)."""
        low, high = self.envelope_ranges[kind]
        return float(low), float(high)

    def magnitude_range(self, kind: str) -> tuple[float, float]:
        """The ``[low, high]`` of a kind's magnitude (absolute value, in the kind's unit)."""
        low, high = getattr(self, FAULT_RANGE_FIELDS[kind])
        return float(low), float(high)


class Config(Section):
    """The whole configuration tree."""

    preset: str = param("paper", "-", "-", "the preset this configuration starts from")
    simulation: SimulationConfig = SimulationConfig()
    stage: StageConfig = StageConfig()
    membrane: MembraneConfig = MembraneConfig()
    force_sensor: ForceSensorConfig = ForceSensorConfig()
    encoder: EncoderConfig = EncoderConfig()
    motion_controller: MotionControllerConfig = MotionControllerConfig()
    force_controller: ForceControllerConfig = ForceControllerConfig()
    dob: DobConfig = DobConfig()
    compensators: CompensatorConfig = CompensatorConfig()
    experiment: ExperimentConfig = ExperimentConfig()
    design: DesignConfig = DesignConfig()
    procedure: ProcedureConfig = ProcedureConfig()
    cutter: CutterConfig = CutterConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    safety: SafetyConfig = SafetyConfig()
    faults: FaultCampaignConfig = FaultCampaignConfig()
    runtime: RuntimeConfig = RuntimeConfig()

    @model_validator(mode="after")
    def _check(self) -> Config:
        nyquist = 0.5 / self.simulation.control_period_s
        if self.design.frequency_max_hz >= nyquist:
            raise ValueError(
                f"design.frequency_max_hz = {self.design.frequency_max_hz} must be below the "
                f"Nyquist frequency {nyquist:g} Hz"
            )
        if self.dob.natural_frequency_hz >= nyquist:
            raise ValueError(
                f"dob.natural_frequency_hz = {self.dob.natural_frequency_hz} must be below the "
                f"Nyquist frequency {nyquist:g} Hz of simulation.control_period_s = "
                f"{self.simulation.control_period_s}"
            )
        if self.safety.breakaway and not self.membrane.one_sided:
            raise ValueError(
                "safety.breakaway = true needs membrane.one_sided = true (a mount that slides "
                "when the tube pushes; the linear membrane also pulls)"
            )
        compensators = self.compensators
        for name in ("binomial_frequency_hz", "lead_rolloff_hz", "kalman_bandwidth_hz"):
            value = getattr(compensators, name)
            if value >= nyquist:
                raise ValueError(
                    f"compensators.{name} = {value} must be below the Nyquist frequency "
                    f"{nyquist:g} Hz of simulation.control_period_s = "
                    f"{self.simulation.control_period_s}"
                )
        return self

    @property
    def control_rate_hz(self) -> float:
        """Controller sample rate, 1/Ts."""
        return 1.0 / self.simulation.control_period_s


_IDEAL: dict[str, Any] = {
    "preset": "ideal",
    "stage": {
        "coulomb_forward_v": 0.0,
        "coulomb_backward_v": 0.0,
        "static_forward_v": 0.0,
        "static_backward_v": 0.0,
        "viscous_v_s_per_mm": 0.0,
        "command_limit_v": math.inf,
        "travel_min_mm": -math.inf,
        "travel_max_mm": math.inf,
    },
    "membrane": {"stiffness_ratio": 1.0, "damping_scale": 1.0, "one_sided": False},
    "force_sensor": {"noise_std_n": 0.0, "resolution_n": 0.0, "bias_n": 0.0},
    "encoder": {"resolution_mm": 0.0, "noise_std_mm": 0.0},
    "supervisor": {"stuck_detection": False},
    "motion_controller": {"friction_compensation": False, "sliding_mode": False},
}

PRESETS: dict[str, dict[str, Any]] = {"paper": {"preset": "paper"}, "ideal": _IDEAL}


def linearized(config: Config) -> Config:
    """``config`` with every nonlinearity and noise source of the ideal preset switched off.

    Gains, models, sampling and the true membrane (stiffness ratio, damping) are kept, so the
    result is the linear loop the frequency-domain analysis describes.
    """
    switches = {key: value for key, value in _IDEAL.items() if key not in ("preset", "membrane")}
    switches["membrane"] = {"one_sided": False}
    return with_overrides(config, switches)


def _deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    merged = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _allowed_keys(loc: tuple[Any, ...]) -> list[str]:
    model: Any = Config
    for part in loc[:-1]:
        field = model.model_fields.get(part)
        if field is None or not isinstance(field.annotation, type):
            return []
        model = field.annotation
        if not issubclass(model, BaseModel):
            return []
    return sorted(model.model_fields)


def format_validation_error(error: ValidationError, origin: str = "config") -> str:
    """Turn the first pydantic error into one line: field, value and what is allowed."""
    first = error.errors()[0]
    loc = tuple(first["loc"])
    field = ".".join(str(p) for p in loc) or "(root)"
    kind = first["type"]
    if kind == "extra_forbidden":
        allowed = ", ".join(_allowed_keys(loc))
        return f"{origin}: unknown key '{field}' (allowed here: {allowed})"
    message = str(first["msg"]).removeprefix("Value error, ")
    if not loc:
        return f"{origin}: {message}"
    value = first.get("input")
    return f"{origin}: {field} = {value!r}: {message}"


def preset_dict(preset: str) -> dict[str, Any]:
    """The raw overrides that define a preset."""
    if preset not in PRESETS:
        raise UserError(f"unknown preset '{preset}' (allowed: {', '.join(PRESET_NAMES)})")
    return copy.deepcopy(PRESETS[preset])


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning every failure into a one-line :class:`UserError`."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"config file {path}: cannot read it ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"config file {path}: not valid TOML: {exc}") from None


def build_config(data: dict[str, Any], origin: str = "config") -> Config:
    """Validate a full config dictionary."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise UserError(format_validation_error(exc, origin)) from None


def load_config(
    preset: str | None = None,
    path: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> Config:
    """Load a preset, then apply a partial TOML file and a dict of overrides on top.

    Parameters
    ----------
    preset
        ``"paper"`` or ``"ideal"``. When omitted, the file's top-level ``preset`` key is used,
        and ``"paper"`` when there is none.
    path
        A partial TOML file whose keys replace those of the preset.
    overrides
        A nested dictionary applied last (for programmatic changes).

    Raises
    ------
    UserError
        For an unreadable file, invalid TOML, an unknown key or an invalid value.
    """
    file_data: dict[str, Any] = read_toml(Path(path)) if path is not None else {}
    base_name = preset or str(file_data.get("preset", "paper"))
    data = _deep_merge(preset_dict(base_name), file_data)
    data["preset"] = base_name
    if overrides:
        data = _deep_merge(data, overrides)
    origin = f"config file {path}" if path is not None else "config"
    return build_config(data, origin)


def with_overrides(config: Config, overrides: dict[str, Any]) -> Config:
    """A copy of ``config`` with a nested dictionary of values replaced, re-validated."""
    return build_config(_deep_merge(config.model_dump(), overrides))


def to_toml(config: Config) -> str:
    """The full config as TOML, with the unit, meaning and source of each key as a comment."""
    document = tomlkit.document()
    document.add(tomlkit.comment("headmotion configuration. Units: mm, N, s, V; frequencies Hz."))
    document.add(
        tomlkit.comment("Sources: 'paper eq. (n)' or 'assumption An' (docs/assumptions.md).")
    )
    document.add(tomlkit.nl())
    document.add("preset", config.preset)
    for name in type(config).model_fields:
        section = getattr(config, name)
        if not isinstance(section, BaseModel):
            continue
        table = tomlkit.table()
        if section.__doc__:
            table.comment(section.__doc__.strip().splitlines()[0])
        for key, sub_field in type(section).model_fields.items():
            value = getattr(section, key)
            if isinstance(value, dict):  # one line, so it carries its comment like the rest
                table_value = tomlkit.inline_table()
                table_value.update(value)
                item = table_value
            else:
                item = tomlkit.item(value)
            extra = sub_field.json_schema_extra or {}
            assert isinstance(extra, dict)
            item.comment(
                f"[{extra.get('unit', '-')}] {sub_field.description} ({extra.get('source')})"
            )
            table.add(key, item)
        document.add(name, table)
    return tomlkit.dumps(document)
