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
from headmotion.plant.contact import MembraneModel
from headmotion.plant.head import HeadMotion
from headmotion.plant.sensors import SensorModel
from headmotion.sim import kernel, plant
from headmotion.sim.kernel import ScenarioArrays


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
        """The metrics printed by ``headmotion simulate --json``.

        Returns
        -------
        dict
            The mode and the main metrics.
        """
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
        """One recorded column by name.

        Parameters
        ----------
        name
            One of :data:`~headmotion.sim.kernel.RECORD_COLUMNS`.

        Returns
        -------
        numpy.ndarray
            The column.
        """
        return self.timeseries[:, kernel.RECORD_COLUMNS.index(name)]


def build_scenario(
    config: Config, mode: Mode, head_motion: HeadMotion, seed: int | None = None
) -> ScenarioArrays:
    """The kernel's bundle for one scenario, in equilibrium contact at the desired force.

    Parameters
    ----------
    config
        The configuration.
    mode
        The compensation mode.
    head_motion
        The membrane motion d(t).
    seed
        Noise seed; defaults to ``config.simulation.seed``.

    Returns
    -------
    ScenarioArrays
        The bundle.
    """
    membrane = MembraneModel.from_config(config)
    controller = Cascade.from_config(config, mode)
    force_sensor = SensorModel.force_sensor(config)

    head0 = float(head_motion.position(np.zeros(1))[0])
    # The loop regulates the *measured* force, so a sensor bias shifts the true preload.
    true_force0 = controller.desired_force - force_sensor.bias
    indentation0 = true_force0 / membrane.dc_stiffness
    position0 = head0 + indentation0
    rig = plant.build_plant(config, head_motion, position0, indentation0)
    measured_position = plant.encoder_reading(rig.params, rig.state)
    measured_force = plant.force_reading(rig.params, true_force0)
    control_s = controller.initial_state(mode, measured_position, measured_force)
    return ScenarioArrays(
        control_p=controller.params(),
        control_s=control_s,
        plant_p=rig.params,
        plant_s=rig.state,
        head_samples=rig.head_samples,
        mode=int(mode),
        seed=config.simulation.seed if seed is None else seed,
    )


def window_steps(config: Config, duration_s: float, window_start_s: float) -> tuple[int, int]:
    """Number of control steps and the first step of the metrics window.

    Parameters
    ----------
    config
        The configuration (the control period).
    duration_s, window_start_s
        The run's length and the window's start, s.

    Returns
    -------
    n_steps, first
        Control steps in the run, and the window's first step (within the run).
    """
    ts = config.simulation.control_period_s
    n_steps = round(duration_s / ts)
    return n_steps, min(round(window_start_s / ts), max(n_steps - 1, 0))


def metrics_from_sums(
    sums: NDArray[np.float64], mode: Mode, ts: float, window: tuple[float, float]
) -> Metrics:
    """Turn the kernel's window sums into :class:`Metrics`.

    Parameters
    ----------
    sums
        One scenario's :class:`~headmotion.sim.kernel.MetricSums`.
    mode
        Its mode.
    ts
        The control period, s.
    window
        The window's start and end, s.

    Returns
    -------
    Metrics
        The metrics.
    """
    m = kernel.METRIC
    n = max(sums[m.window_steps], 1.0)
    return Metrics(
        mode=mode.label,
        window_s=window,
        rms_force_error_n=math.sqrt(sums[m.force_error_sq] / n),
        max_force_error_n=float(sums[m.force_error_max]),
        mean_force_error_n=float(sums[m.force_error_sum] / n),
        rms_true_force_error_n=math.sqrt(sums[m.true_force_error_sq] / n),
        max_true_force_error_n=float(sums[m.true_force_error_max]),
        rms_estimation_error_um=1000.0 * math.sqrt(sums[m.estimate_error_sq] / n),
        max_estimation_error_um=1000.0 * float(sums[m.estimate_error_max]),
        contact_lost_s=float(sums[m.contact_lost_steps] * ts),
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
        Any compensation mode (:class:`~headmotion.control.cascade.Mode`).
    head_motion
        The membrane motion d(t).
    duration_s, window_start_s
        Length of the run and start of the metrics window; default to ``config.experiment``.
    record, record_every
        Whether to keep the time series, and the decimation of the recording.
    seed
        Noise seed; defaults to ``config.simulation.seed``.

    Returns
    -------
    SimulationResult
        The metrics and, with ``record``, the time series.
    """
    duration = config.experiment.duration_s if duration_s is None else duration_s
    window_start = config.experiment.window_start_s if window_start_s is None else window_start_s
    n_steps, first = window_steps(config, duration, window_start)
    arrays = build_scenario(config, mode, head_motion, seed)
    rows = (n_steps + record_every - 1) // record_every if record else 0
    timeseries = np.zeros((rows, kernel.N_RECORD))
    sums = np.zeros(kernel.N_METRICS)
    kernel.run_scenario(arrays, n_steps, first, sums, timeseries, record_every)
    ts = config.simulation.control_period_s
    metrics = metrics_from_sums(sums, mode, ts, (first * ts, n_steps * ts))
    return SimulationResult(metrics, timeseries)
