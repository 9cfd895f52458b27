"""Excitation signals against scipy and closed forms; the contact check against the simulator;
the open-loop stage run against python-control's zero-order-hold model."""

from __future__ import annotations

from pathlib import Path

import control as ct
import numpy as np
import pytest
import scipy.signal

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.experiments.excitation import (
    check_membrane_excitation,
    check_stage_excitation,
    chirp,
    contact_margin,
    fade,
    multisine,
    read_command_csv,
    stage_open_loop_log,
    write_command_csv,
    write_head_motion_csv,
)
from headmotion.plant.head import RecordedMotion, read_head_motion_csv
from headmotion.sim.kernel import RECORD_COLUMNS
from headmotion.sim.scenario import simulate


@pytest.mark.parametrize(("sweep", "method"), [("log", "logarithmic"), ("linear", "linear")])
def test_chirp_matches_scipy(sweep: str, method: str) -> None:
    signal = chirp(0.5, 0.1, 20.0, 30.0, 1000.0, sweep=sweep)
    t = np.arange(30001) / 1000.0
    expected = 0.5 * scipy.signal.chirp(t, 0.1, 30.0, 20.0, method=method, phi=-90.0)
    np.testing.assert_allclose(signal.times_s, t)
    np.testing.assert_allclose(signal.values, expected, atol=1e-9)
    assert signal.values[0] == 0.0
    assert signal.crest_factor == pytest.approx(np.sqrt(2.0), rel=0.01)


def test_multisine_lines_amplitudes_and_schroeder_phases() -> None:
    signal = multisine(1.0, 0.5, 20.0, 0.5, 4.0, 1000.0)  # two periods of 2 s
    lines = 0.5 * np.arange(1, 41)
    np.testing.assert_allclose(signal.lines_hz, lines)
    assert signal.peak == pytest.approx(1.0)
    one_period = signal.values[:2000]
    spectrum = np.fft.rfft(one_period) / 1000.0
    bins = np.arange(1, 41)
    magnitudes = np.abs(spectrum[bins])
    np.testing.assert_allclose(magnitudes, magnitudes[0], rtol=1e-9)
    off = np.delete(np.abs(spectrum), bins)
    assert np.max(off) < 1e-9 * magnitudes[0]
    k = np.arange(1, 41)
    schroeder = -np.pi * k * (k - 1) / 40
    phase = np.angle(spectrum[bins] * np.exp(-1j * schroeder))
    np.testing.assert_allclose(np.unwrap(phase), 0.0, atol=1e-9)
    np.testing.assert_allclose(signal.values[2000:4000], one_period, atol=1e-12)  # periodic
    assert signal.crest_factor < 2.0  # random phases give about 3 for 40 lines


def test_fade_is_a_raised_cosine() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    envelope = fade(t, 2.0)
    np.testing.assert_allclose(envelope[t <= 2.0], np.sin(np.pi * t[t <= 2.0] / 4.0) ** 2)
    assert envelope[0] == 0.0 and envelope[-1] == pytest.approx(0.0, abs=1e-15)
    assert np.all(envelope[(t > 2.0) & (t < 8.0)] == 1.0)


@pytest.mark.parametrize(
    ("call", "fragment"),
    [
        (lambda: chirp(0.0, 0.1, 10, 30, 1000), "--amplitude 0: must be a positive"),
        (lambda: chirp(1.0, 0.1, 600, 30, 1000), "below the Nyquist frequency 500 Hz"),
        (lambda: chirp(1.0, 5.0, 1.0, 30, 1000), "--f-max 1: must be above --f-min 5"),
        (lambda: chirp(1.0, 0.01, 10, 30, 1000), "needs at least one period of it, 100 s"),
        (lambda: chirp(1.0, 0.1, 10, 30, 1000, sweep="cubic"), "unknown sweep"),
        (lambda: chirp(1.0, 0.1, 10, 30, 1000, fade_s=20), "--fade 20: the two ramps"),
        (lambda: multisine(1.0, 0.1, 10, 0.1, 25, 1000), "whole number of periods"),
        (lambda: multisine(1.0, 0.3, 0.35, 0.2, 10, 1000), "no multiple of it lies"),
        (lambda: multisine(1.0, 0.001, 100, 0.001, 1000, 1000), "more than the limit"),
    ],
)
def test_bad_parameters(call, fragment: str) -> None:
    with pytest.raises(UserError, match=fragment):
        call()


def test_contact_margin_matches_the_membrane_gain() -> None:
    """One steady tone of amplitude A: the force dips by |P_f(j w)| A below the preload."""
    config = load_config(preset="paper", overrides={"membrane": {"stiffness_ratio": 1.0}})
    amplitude, frequency = 0.005, 0.7
    signal = multisine(amplitude, frequency, 0.75, frequency, 30 / frequency, 1000.0, fade_s=5.0)
    assert signal.lines_hz.tolist() == [frequency]
    margin = contact_margin(signal, config)
    gain = abs(ct.tf([24.27, 35.87], [1.0, 7.683, 19.0])(2j * np.pi * frequency))
    assert margin.preload_n == pytest.approx(0.04)
    assert margin.indentation_mm == pytest.approx(0.04 / (35.87 / 19.0))
    assert 0.04 - margin.min_force_n == pytest.approx(gain * amplitude, rel=1e-3)
    assert margin.max_amplitude_mm == pytest.approx(0.04 / gain, rel=1e-3)
    assert margin.required_preload_n == pytest.approx(gain * amplitude, rel=1e-3)


def test_contact_check_agrees_with_the_simulator() -> None:
    config = load_config(preset="paper", overrides={"membrane": {"stiffness_ratio": 1.0}})
    shape = chirp(1.0, 0.2, 5.0, 10.0, 1000.0)
    limit = contact_margin(shape, config).max_amplitude_mm
    for factor, lost in ((0.9, False), (1.3, True)):
        signal = chirp(factor * limit, 0.2, 5.0, 10.0, 1000.0)
        motion = RecordedMotion(signal.times_s, signal.values)
        result = simulate(config, Mode.NONE, motion, 10.0, 0.0)
        assert (result.metrics.contact_lost_s > 0.0) is lost, factor
    with pytest.raises(UserError, match=r"contact would be lost .* use --amplitude <="):
        check_membrane_excitation(chirp(1.3 * limit, 0.2, 5.0, 10.0, 1000.0), config)
    _, warnings = check_membrane_excitation(chirp(0.9 * limit, 0.2, 5.0, 10.0, 1000.0), config)
    assert len(warnings) == 1 and "below 25 % of the 0.04 N preload" in warnings[0]
    _, warnings = check_membrane_excitation(chirp(0.5 * limit, 0.2, 5.0, 10.0, 1000.0), config)
    assert warnings == []


def test_larger_preload_allows_larger_motion() -> None:
    small = load_config(preset="paper")
    large = load_config(preset="paper", overrides={"force_controller": {"desired_force_n": 0.4}})
    shape = chirp(1.0, 0.1, 10.0, 20.0, 1000.0)
    ratio = (
        contact_margin(shape, large).max_amplitude_mm
        / contact_margin(shape, small).max_amplitude_mm
    )
    assert ratio == pytest.approx(10.0, rel=1e-6)


def test_stage_run_matches_python_control_and_quantises() -> None:
    config = load_config(preset="paper")
    signal = chirp(1.5, 1.0, 100.0, 2.0, 1000.0)
    log = stage_open_loop_log(config, signal.times_s, signal.values)
    column = RECORD_COLUMNS.index
    assert log.shape == (2001, len(RECORD_COLUMNS))
    model = ct.sample_system(ct.tf([2000.0], [1.0, 500.0, 0.0]), 0.001, method="zoh")
    x = ct.forced_response(model, inputs=signal.values).outputs
    measured = log[:, column("x_mm")]
    np.testing.assert_allclose(measured, x, atol=0.5e-4 + 1e-9)  # half an encoder step
    np.testing.assert_allclose(measured / 1e-4, np.round(measured / 1e-4), atol=1e-6)
    np.testing.assert_allclose(log[:, column("u_v")], signal.values)
    np.testing.assert_allclose(log[:, column("t_s")], signal.times_s)


def test_stage_run_encoder_noise_is_reproducible() -> None:
    config = load_config(
        preset="paper", overrides={"encoder": {"noise_std_mm": 0.001, "resolution_mm": 0.0}}
    )
    signal = chirp(1.0, 1.0, 100.0, 4.0, 1000.0)
    model = ct.sample_system(ct.tf([2000.0], [1.0, 500.0, 0.0]), 0.001, method="zoh")
    x = ct.forced_response(model, inputs=signal.values).outputs
    column = RECORD_COLUMNS.index("x_mm")
    noise = stage_open_loop_log(config, signal.times_s, signal.values, seed=3)[:, column] - x
    assert np.std(noise) == pytest.approx(0.001, rel=0.05)
    assert abs(np.mean(noise)) < 4 * 0.001 / np.sqrt(noise.size)
    again = stage_open_loop_log(config, signal.times_s, signal.values, seed=3)[:, column] - x
    other = stage_open_loop_log(config, signal.times_s, signal.values, seed=4)[:, column] - x
    np.testing.assert_array_equal(noise, again)
    assert abs(np.corrcoef(noise, other)[0, 1]) < 0.1


def test_stage_run_keeps_friction_when_asked() -> None:
    """Inside the breakaway band a stage with friction does not move; without it, it does."""
    config = load_config(preset="paper")
    t = np.arange(501) * 0.001
    command = np.full(t.size, 0.45)  # below static_forward_v = 0.48 V
    column = RECORD_COLUMNS.index("x_mm")
    stuck = stage_open_loop_log(config, t, command, friction=True)[:, column]
    assert np.all(stuck == 0.0)
    free = stage_open_loop_log(config, t, command)[:, column]
    # x = (b u / a) (t - (1 - exp(-a t)) / a) from rest, to the encoder step
    expected = 2000.0 * 0.45 / 500.0 * (t - (1.0 - np.exp(-500.0 * t)) / 500.0)
    np.testing.assert_allclose(free, expected, atol=0.5e-4 + 1e-9)


def test_stage_run_refusals() -> None:
    config = load_config(preset="paper")
    t = np.arange(1001) * 0.001
    with pytest.raises(UserError, match=r"exceeds stage\.command_limit_v = 10 V"):
        stage_open_loop_log(config, t, np.full(t.size, 12.0))
    with pytest.raises(UserError, match="reaches its travel limit"):
        stage_open_loop_log(config, t, np.full(t.size, 5.0))  # 20 mm/s for 1 s: past 10 mm


def test_stage_excitation_checks() -> None:
    config = load_config(preset="paper")
    with pytest.raises(UserError, match=r"above stage\.command_limit_v"):
        check_stage_excitation(chirp(11.0, 1.0, 200.0, 20.0, 1000.0), config)
    signal = chirp(0.5, 1.0, 200.0, 20.0, 1000.0)
    excursion, warnings = check_stage_excitation(signal, config)
    assert any("biases the linear fit" in w for w in warnings)
    x = ct.forced_response(ct.tf([2000.0], [1.0, 500.0, 0.0]), signal.times_s, signal.values)
    assert excursion.peak_mm == pytest.approx(np.max(np.abs(x.outputs)), rel=1e-3)
    assert excursion.peak_mm < 4.0 * 0.5 / np.pi  # below (b/a) A / (pi f_min)
    assert excursion.half_travel_mm == 10.0


def test_csv_round_trips(tmp_path: Path) -> None:
    signal = chirp(0.01, 0.1, 10.0, 20.0, 1000.0)
    head = tmp_path / "chirp.csv"
    write_head_motion_csv(head, signal)
    motion = read_head_motion_csv(head)
    np.testing.assert_allclose(motion.times_s, signal.times_s)
    np.testing.assert_allclose(motion.displacement_mm, signal.values, rtol=1e-8, atol=1e-15)
    command = tmp_path / "command.csv"
    write_command_csv(command, signal)
    times, values = read_command_csv(command)
    np.testing.assert_allclose(times, signal.times_s)
    np.testing.assert_allclose(values, signal.values, rtol=1e-8, atol=1e-15)
    assert command.read_text().startswith("time_s,command_v\n")
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("t,u\n0,0\n", "line 1: header is"),
        ("time_s,command_v\n0,0\n0.001,x\n", "line 3: command_v = 'x' is not a number"),
        ("time_s,command_v\n0,0\n0.001,inf\n", "line 3: command_v = inf is not finite"),
        ("time_s,command_v\n0,0\n0,1\n", "line 3: time_s = 0 does not increase"),
        ("time_s,command_v\n0,0\n", "needs at least 2 samples"),
    ],
)
def test_bad_command_files(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "command.csv"
    path.write_text(text)
    with pytest.raises(UserError, match=fragment):
        read_command_csv(path)
