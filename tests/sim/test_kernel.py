"""The batch kernel against the single-scenario kernel; threads and chunking do not matter."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from headmotion.config import with_overrides
from headmotion.control.cascade import Mode
from headmotion.layout import stack_batch
from headmotion.plant.head import sine
from headmotion.sim import kernel
from headmotion.sim.scenario import build_scenario, simulate, window_steps

DURATION = 5.0


def batch_inputs(config, n: int):
    scenarios = []
    for i in range(n):
        varied = with_overrides(config, {"membrane": {"stiffness_ratio": 0.6 + 0.1 * (i % 5)}})
        mode = (Mode.FORCE, Mode.FORCE_DOB, Mode.NONE)[i % 3]
        scenarios.append((varied, mode, sine(0.05 + 0.05 * (i % 4), 0.5 + 0.25 * (i % 3)), 100 + i))
    arrays = [build_scenario(c, m, h, seed) for c, m, h, seed in scenarios]
    return scenarios, arrays


def run_batch(config, n: int, threads: int | None = None, rows: slice = slice(None)) -> np.ndarray:
    _, arrays = batch_inputs(config, n)
    n_steps, first = window_steps(config, DURATION, 1.0)
    batch = stack_batch(arrays[rows])
    metrics = np.zeros((len(batch.mode), kernel.N_METRICS))
    previous = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(threads)
    try:
        kernel.run_batch(batch, n_steps, first, metrics)
    finally:
        numba.set_num_threads(previous)
    return metrics


def test_batch_equals_single_scenarios(paper_config) -> None:
    scenarios, _ = batch_inputs(paper_config, 6)
    metrics = run_batch(paper_config, 6)
    for row, (config, mode, motion, seed) in zip(metrics, scenarios, strict=True):
        single = simulate(config, mode, motion, DURATION, 1.0, seed=seed).metrics
        m = kernel.METRIC
        assert row[m.force_error_sq] > 0.0
        n = row[m.window_steps]
        assert np.sqrt(row[m.force_error_sq] / n) == single.rms_force_error_n
        assert row[m.estimate_error_max] * 1000 == single.max_estimation_error_um
        assert (
            row[m.contact_lost_steps] * paper_config.simulation.control_period_s
            == single.contact_lost_s
        )


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
def test_results_do_not_depend_on_threads_or_chunking(paper_config) -> None:
    one_thread = run_batch(paper_config, 8, threads=1)
    two_threads = run_batch(paper_config, 8, threads=2)
    np.testing.assert_array_equal(one_thread, two_threads)
    chunks = np.concatenate(
        [run_batch(paper_config, 8, rows=slice(0, 3)), run_batch(paper_config, 8, rows=slice(3, 8))]
    )
    np.testing.assert_array_equal(one_thread, chunks)


def test_seeds_change_only_the_noise(paper_config) -> None:
    a = simulate(paper_config, Mode.FORCE_DOB, sine(0.1, 1.0), DURATION, 1.0, seed=1).metrics
    b = simulate(paper_config, Mode.FORCE_DOB, sine(0.1, 1.0), DURATION, 1.0, seed=2).metrics
    assert a.rms_force_error_n != b.rms_force_error_n
    assert a.rms_force_error_n == pytest.approx(b.rms_force_error_n, rel=0.1)


def test_contact_loss_is_counted_and_force_never_negative(paper_config) -> None:
    result = simulate(paper_config, Mode.NONE, sine(0.1, 1.0), 20.0, 0.0, record=True)
    true_force = result.column("force_true_n")
    contact = result.column("contact")
    assert true_force.min() == 0.0
    assert np.all(contact[true_force == 0.0] == 0.0)
    lost_s = np.sum(contact == 0.0) * paper_config.simulation.control_period_s
    assert result.metrics.contact_lost_s == pytest.approx(lost_s)
    # the stage is held while the head moves 1 mm away: contact is lost about half of the time
    assert 0.4 * 20 < lost_s < 0.6 * 20


def test_equilibrium_start_without_head_motion(paper_config) -> None:
    quiet = with_overrides(paper_config, {"force_sensor": {"noise_std_n": 0.0}})
    result = simulate(quiet, Mode.FORCE_DOB, sine(0.1, 1e-12), 2.0, 0.0, record=True)
    np.testing.assert_allclose(result.column("force_true_n"), 0.04, rtol=1e-6)
    assert np.ptp(result.column("x_mm")) < 1e-9
