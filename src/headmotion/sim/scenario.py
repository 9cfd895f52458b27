"""Closed-loop scenarios: build the kernel's arrays from a config, run, and read the metrics.

A scenario starts in equilibrium contact: the stage at rest with the membrane indented so the
sensor reads the desired force, every controller state settled, the DOB estimate equal to its
steady value. Any later transient is caused by the head motion alone.

Examples
--------
>>> from headmotion.config import load_config
>>> from headmotion.control.cascade import Mode
>>> from headmotion.plant.head import sine
>>> from headmotion.sim.scenario import simulate
>>> result = simulate(load_config(preset="ideal"), Mode.FORCE_DOB, sine(0.1, 1.0))
>>> round(result.metrics.rms_force_error_n, 4)
0.0023
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.control.cascade import Cascade, Mode
from headmotion.plant import sensors
from headmotion.plant.contact import MembraneModel
from headmotion.plant.head import HeadMotion
from headmotion.plant.sensors import SensorModel
from headmotion.plant.stage import StageModel
from headmotion.sim import kernel


@dataclass(frozen=True)
class Metrics:
    """Steady-state metrics of one run, as the paper defines them (max |e| and RMS(e)).

    Force errors are ``F - F_desired``; the estimation error is ``d_hat - d``.
    """

    mode: str
    window_s: tuple[float, float]
    rms_force_error_n: float
    max_force_error_n: float
    mean_force_error_n: float
    rms_true_force_error_n: float
    max_true_force_error_n: float
    rms_estimation_error_um: float
    max_estimation_error_um: float
    contact_lost_s: float

    def summary(self) -> dict[str, Any]:
        """The metrics printed by ``headmotion simulate --json``."""
        return {
            "mode": self.mode,
            "rms_force_error_n": self.rms_force_error_n,
            "max_force_error_n": self.max_force_error_n,
            "rms_true_force_error_n": self.rms_true_force_error_n,
            "rms_estimation_error_um": self.rms_estimation_error_um,
            "contact_lost_s": self.contact_lost_s,
        }


@dataclass
class SimulationResult:
    """Metrics and, when recorded, the time series of one run."""

    metrics: Metrics
    timeseries: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, kernel.N_RECORD)))

    def column(self, name: str) -> NDArray[np.float64]:
        """One recorded column by name (see :data:`~headmotion.sim.kernel.RECORD_COLUMNS`)."""
        return self.timeseries[:, kernel.RECORD_COLUMNS.index(name)]


@dataclass(frozen=True)
class ScenarioArrays:
    """Everything :func:`~headmotion.sim.kernel.run_scenario` needs, as plain arrays."""

    control_p: NDArray[np.float64]
    control_s: NDArray[np.float64]
    plant_p: NDArray[np.float64]
    plant_s: NDArray[np.float64]
    head_p: NDArray[np.float64]
    head_samples: NDArray[np.float64]
    mode: int
    seed: int


def plant_params(config: Config) -> NDArray[np.float64]:
    """The packed plant parameters: stage, membrane, force sensor and encoder."""
    p = np.zeros(kernel.N_PLANT_PARAMS)
    p[kernel.CONTROL_PERIOD] = config.simulation.control_period_s
    p[kernel.SUBSTEPS] = config.simulation.plant_substeps
    p[kernel.STAGE : kernel.CONTACT] = StageModel.from_config(config).params()
    p[kernel.CONTACT : kernel.FORCE_SENSOR] = MembraneModel.from_config(config).params()
    p[kernel.FORCE_SENSOR : kernel.ENCODER] = SensorModel.force_sensor(config).params()
    p[kernel.ENCODER : kernel.N_PLANT_PARAMS] = SensorModel.encoder(config).params()
    return p


def build_scenario(
    config: Config, mode: Mode, head_motion: HeadMotion, seed: int | None = None
) -> ScenarioArrays:
    """Arrays for one scenario, in equilibrium contact at the desired force."""
    membrane = MembraneModel.from_config(config)
    stage_model = StageModel.from_config(config)
    controller = Cascade.from_config(config, mode)
    force_sensor = SensorModel.force_sensor(config)
    encoder = SensorModel.encoder(config)

    head_p, head_samples = head_motion.program(config.simulation.control_period_s)
    head0 = float(head_motion.position(np.zeros(1))[0])
    # The loop regulates the *measured* force, so a sensor bias shifts the true preload.
    true_force0 = controller.desired_force - force_sensor.bias
    indentation0 = true_force0 / membrane.dc_stiffness
    position0 = head0 + indentation0

    plant_s = np.zeros(kernel.N_PLANT_STATE)
    plant_s[kernel.STAGE_STATE : kernel.CONTACT_STATE] = stage_model.initial_state(position0)
    plant_s[kernel.CONTACT_STATE : kernel.N_PLANT_STATE] = membrane.initial_state(indentation0)
    measured_position = float(sensors.sensor_reading(encoder.params(), position0, 0.0))
    measured_force = float(sensors.sensor_reading(force_sensor.params(), true_force0, 0.0))
    control_s = controller.initial_state(mode, measured_position, measured_force)
    return ScenarioArrays(
        control_p=controller.params(),
        control_s=control_s,
        plant_p=plant_params(config),
        plant_s=plant_s,
        head_p=head_p,
        head_samples=head_samples,
        mode=int(mode),
        seed=config.simulation.seed if seed is None else seed,
    )


def window_steps(config: Config, duration_s: float, window_start_s: float) -> tuple[int, int]:
    """Number of control steps and the first step of the metrics window."""
    ts = config.simulation.control_period_s
    n_steps = round(duration_s / ts)
    return n_steps, min(round(window_start_s / ts), max(n_steps - 1, 0))


def metrics_from_sums(
    sums: NDArray[np.float64], mode: Mode, ts: float, window: tuple[float, float]
) -> Metrics:
    """Turn the kernel's window sums into :class:`Metrics`."""
    n = max(sums[kernel.WINDOW_STEPS], 1.0)
    return Metrics(
        mode=mode.label,
        window_s=window,
        rms_force_error_n=math.sqrt(sums[kernel.FORCE_ERROR_SQ] / n),
        max_force_error_n=float(sums[kernel.FORCE_ERROR_MAX]),
        mean_force_error_n=float(sums[kernel.FORCE_ERROR_SUM] / n),
        rms_true_force_error_n=math.sqrt(sums[kernel.TRUE_FORCE_ERROR_SQ] / n),
        max_true_force_error_n=float(sums[kernel.TRUE_FORCE_ERROR_MAX]),
        rms_estimation_error_um=1000.0 * math.sqrt(sums[kernel.ESTIMATE_ERROR_SQ] / n),
        max_estimation_error_um=1000.0 * float(sums[kernel.ESTIMATE_ERROR_MAX]),
        contact_lost_s=float(sums[kernel.CONTACT_LOST_STEPS] * ts),
    )


def simulate(
    config: Config,
    mode: Mode,
    head_motion: HeadMotion,
    duration_s: float | None = None,
    window_start_s: float | None = None,
    record: bool = False,
    record_every: int = 1,
    seed: int | None = None,
) -> SimulationResult:
    """Run one closed-loop scenario.

    Parameters
    ----------
    config
        The configuration.
    mode
        ``Mode.NONE``, ``Mode.FORCE`` or ``Mode.FORCE_DOB``.
    head_motion
        The membrane motion d(t).
    duration_s, window_start_s
        Length of the run and start of the metrics window; default to ``config.experiment``.
    record, record_every
        Whether to keep the time series, and the decimation of the recording.
    seed
        Noise seed; defaults to ``config.simulation.seed``.
    """
    duration = config.experiment.duration_s if duration_s is None else duration_s
    window_start = config.experiment.window_start_s if window_start_s is None else window_start_s
    n_steps, first = window_steps(config, duration, window_start)
    arrays = build_scenario(config, mode, head_motion, seed)
    rows = (n_steps + record_every - 1) // record_every if record else 0
    timeseries = np.zeros((rows, kernel.N_RECORD))
    sums = np.zeros(kernel.N_METRICS)
    kernel.run_scenario(
        arrays.control_p,
        arrays.control_s,
        arrays.plant_p,
        arrays.plant_s,
        arrays.head_p,
        arrays.head_samples,
        arrays.mode,
        n_steps,
        arrays.seed,
        first,
        sums,
        timeseries,
        record_every,
    )
    ts = config.simulation.control_period_s
    metrics = metrics_from_sums(sums, mode, ts, (first * ts, n_steps * ts))
    return SimulationResult(metrics, timeseries)
