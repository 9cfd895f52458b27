"""Design checks in frequency: margins, the paper's Remarks 1-2, noise gain, Q-filter proposals.

All numbers come from :class:`~headmotion.analysis.loops.LoopModels` built from the config the
simulator uses.

f_gmc of Remark 2
    The paper calls f_gmc "the gain crossover frequency of G_m" and uses it as the edge of the
    band where G_m(j w) ≈ 1. G_m is a closed loop, so its magnitude does not cross 0 dB the way
    an open loop does; the frequency where it stops being ≈ 1 is its -3 dB bandwidth. headmotion
    therefore takes **f_gmc = the -3 dB bandwidth of G_m**, and reports beside it the open-loop
    crossover of C_m P_m (the classical gain crossover, a few per cent above the bandwidth for
    this well-damped loop) and the stricter band where |1 - G_m| stays below
    ``design.tracking_tolerance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from headmotion.analysis.loops import LoopModels
from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.control.dob import DisturbanceObserver, QFilter
from headmotion.lti import StateSpace


@dataclass(frozen=True)
class Margins:
    """Stability margins of an open loop (``None`` where a margin is infinite)."""

    crossover_hz: float | None
    phase_margin_deg: float | None
    gain_margin_db: float | None
    phase_crossover_hz: float | None

    @classmethod
    def of(cls, loop: ct.LTI) -> Margins:
        """Margins from ``control.stability_margins``."""
        gm, pm, _, wpc, wgc, _ = ct.stability_margins(loop)

        def finite(value: float) -> float | None:
            return float(value) if math.isfinite(value) else None

        gain_margin = 20.0 * math.log10(gm) if math.isfinite(gm) and gm > 0 else None
        return cls(
            crossover_hz=finite(wgc / (2.0 * math.pi)),
            phase_margin_deg=finite(pm),
            gain_margin_db=gain_margin,
            phase_crossover_hz=finite(wpc / (2.0 * math.pi)),
        )

    def as_dict(self) -> dict[str, float | None]:
        """The JSON form."""
        return {
            "crossover_hz": self.crossover_hz,
            "phase_margin_deg": self.phase_margin_deg,
            "gain_margin_db": self.gain_margin_db,
        }


def frequency_grid(config: Config) -> NDArray[np.float64]:
    """The log-spaced Bode grid of ``config.design``, Hz."""
    d = config.design
    return np.logspace(
        math.log10(d.frequency_min_hz), math.log10(d.frequency_max_hz), d.frequency_points
    )


def gm_bandwidth_hz(models: LoopModels) -> float:
    """The -3 dB bandwidth of G_m, Hz: the f_gmc of Remark 2."""
    return float(ct.bandwidth(models.inner_closed_loop) / (2.0 * math.pi))


def tracking_band_hz(models: LoopModels, tolerance: float, grid: NDArray[np.float64]) -> float:
    """The highest frequency below which |1 - G_m(j w)| stays within ``tolerance``."""
    error = np.abs(1.0 - models.responses(grid)["G_m"])
    beyond = np.nonzero(error > tolerance)[0]
    if beyond.size == 0:
        return float(grid[-1])
    if beyond[0] == 0:
        return 0.0
    low, high = grid[beyond[0] - 1], grid[beyond[0]]
    for _ in range(60):  # bisection between the two grid points that bracket the edge
        mid = math.sqrt(low * high)
        if abs(1.0 - models.responses(mid)["G_m"][0]) > tolerance:
            high = mid
        else:
            low = mid
    return float(low)


def closed_loop_poles(models: LoopModels, mode: Mode) -> NDArray[np.complex128]:
    """Poles of the whole loop in ``mode`` (the disconnected force integrator excluded)."""
    if mode == Mode.NONE:
        raise ValueError("mode none has no outer loop")
    system = models.closed_loop(mode)
    return np.asarray(np.linalg.eigvals(system.A))


def is_stable(models: LoopModels, mode: Mode) -> tuple[bool, float]:
    """Whether the loop is asymptotically stable, and its rightmost pole's real part."""
    rightmost = float(np.max(closed_loop_poles(models, mode).real))
    return rightmost < 0.0, rightmost


def white_noise_gain(system: StateSpace) -> float:
    """RMS output per unit-variance white input of a discrete system (its H2 norm)."""
    if system.dt is None:
        raise ValueError("the H2 norm here is for a discrete system")
    gramian = scipy.linalg.solve_discrete_lyapunov(system.A, np.outer(system.B, system.B))
    return float(math.sqrt(system.C @ gramian @ system.C + system.D**2))


def noise_gains(config: Config, models: LoopModels) -> dict[str, float]:
    """Force-sensor noise to the position reference, through Q P_fn^-1 and the closed loops."""
    observer = DisturbanceObserver.from_config(config)
    ts = config.simulation.control_period_s
    grid = frequency_grid(config)
    q_inverse = observer.q_inverse_discrete()
    num, den = observer.q_inverse_coefficients()
    peak = float(np.max(np.abs(ct.tf(num, den)(2j * math.pi * grid))))
    sigma = config.force_sensor.noise_std_n
    gains: dict[str, float] = {
        "q_inverse_peak_mm_per_n": peak,
        "q_inverse_rms_mm_per_n": white_noise_gain(q_inverse),
    }
    for mode in FORCE_MODES:
        path = models.closed_loop(mode)[1, 1]  # n -> x_ref
        discrete = ct.sample_system(ct.ss(path), ts, method="tustin")
        gain = white_noise_gain(
            StateSpace(
                np.asarray(discrete.A),
                np.asarray(discrete.B).ravel(),
                np.asarray(discrete.C).ravel(),
                float(np.asarray(discrete.D).ravel()[0]),
                ts,
            )
        )
        gains[f"closed_loop_rms_mm_per_n_{mode.label}"] = gain
        gains[f"x_ref_rms_um_{mode.label}"] = 1000.0 * gain * sigma
    return gains


def remarks(q_filter: QFilter, disturbance_bandwidth_hz: float, f_gmc_hz: float) -> dict[str, Any]:
    """Remark 1 (f_c > disturbance bandwidth) and Remark 2 (f_c < f_gmc), with ratios > 1 = pass."""
    cutoff = q_filter.cutoff_hz()
    ratio1 = cutoff / disturbance_bandwidth_hz
    ratio2 = f_gmc_hz / cutoff
    return {
        "remark1": {"pass": bool(ratio1 > 1.0), "ratio": ratio1},
        "remark2": {"pass": bool(ratio2 > 1.0), "ratio": ratio2},
    }


def inner_loop(config: Config, models: LoopModels) -> dict[str, Any]:
    """Crossover, margins and bandwidths of the inner position loop."""
    margins = Margins.of(models.inner_open_loop)
    bandwidth = gm_bandwidth_hz(models)
    return {
        **margins.as_dict(),
        "bandwidth_hz": bandwidth,
        "tracking_band_hz": tracking_band_hz(
            models, config.design.tracking_tolerance, frequency_grid(config)
        ),
    }


FORCE_MODES = tuple(mode for mode in Mode if mode != Mode.NONE)
"""The modes with an outer (force) loop: the paper's two and ours."""


def design_summary(config: Config) -> dict[str, Any]:
    """Everything ``headmotion design`` reports (without the robustness map)."""
    models = LoopModels.from_config(config)
    q_filter = QFilter(config.dob.natural_frequency_hz, config.dob.quality_factor)
    inner = inner_loop(config, models)
    f_gmc = inner["bandwidth_hz"]
    outer: dict[str, Any] = {}
    for mode in FORCE_MODES:
        stable, rightmost = is_stable(models, mode)
        outer[mode.label] = {
            **Margins.of(models.position_reference_loop(mode)).as_dict(),
            "stable": stable,
            "rightmost_pole_real": rightmost,
        }
    grid = frequency_grid(config)
    responses = {mode: np.abs(models.disturbance_to_force(mode, grid)) for mode in Mode}
    gm_at_cutoff = abs(1.0 - models.responses(q_filter.cutoff_hz())["G_m"][0])
    return {
        "inner_loop": inner,
        "f_gmc_hz": f_gmc,
        "f_gmc_definition": "-3 dB bandwidth of G_m (the band where G_m ~ 1)",
        "gm_tracking_error_at_cutoff": gm_at_cutoff,
        "q_filter": {
            "fn_hz": q_filter.natural_frequency_hz,
            "q": q_filter.quality_factor,
            "cutoff_hz": q_filter.cutoff_hz(),
        },
        "disturbance_bandwidth_hz": config.dob.disturbance_bandwidth_hz,
        **remarks(q_filter, config.dob.disturbance_bandwidth_hz, f_gmc),
        "outer_loop": outer,
        "noise_gain": noise_gains(config, models),
        "disturbance_to_force": [
            {"frequency_hz": float(f), **{m.label: float(responses[m][i]) for m in Mode}}
            for i, f in enumerate(grid)
        ],
    }


def propose_q_filter(config: Config, disturbance_bandwidth_hz: float) -> dict[str, Any]:
    """Propose f_n and q for a disturbance bandwidth: both Remarks hold, the estimation error
    ``|1 - Q|`` at the disturbance bandwidth is within ``design.estimation_error_target``, and
    among those candidates the noise gain through Q P_fn^-1 is least.

    Returns the candidate table (one curve per q over an f_n grid, for the trade-off figure)
    and the proposal.
    """
    models = LoopModels.from_config(config)
    f_gmc = gm_bandwidth_hz(models)
    target = config.design.estimation_error_target
    natural = np.logspace(
        math.log10(disturbance_bandwidth_hz), math.log10(f_gmc), config.design.frequency_points // 3
    )
    ts = config.simulation.control_period_s
    candidates: list[dict[str, Any]] = []
    for q in config.design.q_candidates:
        for fn in natural:
            q_filter = QFilter(float(fn), q)
            observer = DisturbanceObserver(
                q_filter,
                tuple(config.membrane.nominal_numerator),
                tuple(config.membrane.nominal_denominator),
                ts,
                config.dob.discretization,
            )
            lag = abs(1.0 - q_filter.transfer_function()(2j * math.pi * disturbance_bandwidth_hz))
            checks = remarks(q_filter, disturbance_bandwidth_hz, f_gmc)
            candidates.append(
                {
                    "fn_hz": float(fn),
                    "q": q,
                    "cutoff_hz": q_filter.cutoff_hz(),
                    "estimation_error": float(lag),
                    "noise_gain_mm_per_n": white_noise_gain(observer.q_inverse_discrete()),
                    "remark1": checks["remark1"]["pass"],
                    "remark2": checks["remark2"]["pass"],
                    "feasible": bool(
                        checks["remark1"]["pass"] and checks["remark2"]["pass"] and lag <= target
                    ),
                }
            )
    feasible = [c for c in candidates if c["feasible"]]
    proposal = min(feasible, key=lambda c: c["noise_gain_mm_per_n"]) if feasible else None
    return {
        "disturbance_bandwidth_hz": disturbance_bandwidth_hz,
        "f_gmc_hz": f_gmc,
        "estimation_error_target": target,
        "proposal": proposal,
        "candidates": candidates,
    }
