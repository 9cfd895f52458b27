"""Head-motion sources: sine programs, CSV records and their errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from headmotion.errors import UserError
from headmotion.plant.head import (
    Multisine,
    head_position,
    parse_head_motion,
    read_head_motion_csv,
    sine,
)


def test_sine_program_matches_numpy() -> None:
    motion = Multisine((0.5, 0.2), (0.1, 0.37), (0.0, 1.0), offset_mm=0.3)
    p, samples = motion.program(0.001)
    t = np.linspace(0, 30, 777)
    ours = np.array([head_position(p, samples, float(x)) for x in t])
    expected = 0.3 + 0.5 * np.sin(2 * np.pi * 0.1 * t) + 0.2 * np.sin(2 * np.pi * 0.37 * t + 1.0)
    np.testing.assert_allclose(ours, expected, atol=1e-13)
    np.testing.assert_allclose(motion.position(t), expected, atol=1e-13)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "motion.csv"
    path.write_text(text)
    return path


def test_record_is_resampled_and_interpolated(tmp_path: Path) -> None:
    path = write(tmp_path, "time_s,displacement_mm\n10.0,0.0\n10.5,1.0\n11.25,-0.5\n")
    motion = read_head_motion_csv(path)
    assert motion.natural_duration_s == pytest.approx(1.25)
    p, samples = motion.program(0.001)
    assert len(samples) == 1251
    t = np.array([0.0, 0.25, 0.5, 0.8, 1.25, 1.2502, 3.0])
    ours = np.array([head_position(p, samples, float(x)) for x in t])
    np.testing.assert_allclose(ours, np.interp(t, [0.0, 0.5, 1.25], [0.0, 1.0, -0.5]), atol=1e-12)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("time,displacement\n0,0\n1,1\n", "line 1: header"),
        ("time_s,displacement_mm\n0,0\n1,abc\n", "line 3: displacement_mm = 'abc' is not a number"),
        ("time_s,displacement_mm\n0,0\n1,nan\n", "line 3: displacement_mm = nan is not finite"),
        ("time_s,displacement_mm\n0,0\ninf,1\n", "line 3: time_s = inf is not finite"),
        ("time_s,displacement_mm\n0,0\n1,1\n1,2\n", "line 4: time_s = 1 does not increase"),
        ("time_s,displacement_mm\n0,0\n1,1,3\n", "line 3: expected 2 columns"),
        ("time_s,displacement_mm\n0,0\n", "needs at least 2 samples"),
        ("", "line 1: header"),
    ],
)
def test_bad_records_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(UserError, match=message.replace("(", r"\(")):
        read_head_motion_csv(write(tmp_path, text))


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("sine:0.1", "expected sine:FREQ_HZ:AMP_MM"),
        ("sine:x:1", "FREQ_HZ = 'x' is not a number"),
        ("sine:0.1:-1", "AMP_MM = -1 must be positive"),
        ("missing.csv", "cannot read it"),
    ],
)
def test_bad_specs(spec: str, message: str) -> None:
    with pytest.raises(UserError, match=message):
        parse_head_motion(spec)


def test_sine_spec() -> None:
    assert parse_head_motion("sine:0.2:0.5") == sine(0.2, 0.5)


def amplitude_at(signal: np.ndarray, t: np.ndarray, frequency_hz: float) -> float:
    """The least-squares amplitude of the tone at ``frequency_hz``."""
    w = 2 * np.pi * frequency_hz
    columns = np.column_stack([np.ones_like(t), np.sin(w * t), np.cos(w * t)])
    coefficients, *_ = np.linalg.lstsq(columns, signal, rcond=None)
    return float(np.hypot(coefficients[1], coefficients[2]))


def test_multisine_spec_has_its_tones_and_schroeder_phases() -> None:
    motion = parse_head_motion("multisine:0.1:0.5,0.2:0.3,0.4:0.2")
    assert isinstance(motion, Multisine)
    t = np.arange(0, 100, 0.01)
    d = motion.position(t)
    for f, a in ((0.1, 0.5), (0.2, 0.3), (0.4, 0.2)):
        assert amplitude_at(d, t, f) == pytest.approx(a, rel=1e-9)
    n = 3
    np.testing.assert_allclose(motion.phases_rad, [-np.pi * k * (k - 1) / n for k in (1, 2, 3)])
    # Schroeder phases: a lower peak than the same tones all in phase (cosines: peak 2 mm)
    in_phase = Multisine((0.5, 0.5, 0.5, 0.5), (0.1, 0.2, 0.3, 0.4), (np.pi / 2,) * 4)
    schroeder = parse_head_motion("multisine:0.1:0.5,0.2:0.5,0.3:0.5,0.4:0.5")
    assert np.max(np.abs(schroeder.position(t))) < 0.8 * np.max(np.abs(in_phase.position(t)))


def test_band_limited_noise_has_its_rms_band_and_seed() -> None:
    motion = parse_head_motion("noise:0.5:0.4:7")
    t = np.arange(0, 600, 0.01)
    d = motion.position(t)
    assert np.std(d) == pytest.approx(0.4, rel=0.02)
    spectrum = np.abs(np.fft.rfft(d - d.mean())) ** 2
    frequency = np.fft.rfftfreq(d.size, 0.01)
    # a 4th-order Butterworth at 0.5 Hz: almost no power an octave and more above the corner
    assert spectrum[frequency > 1.0].sum() < 0.01 * spectrum.sum()
    again = parse_head_motion("noise:0.5:0.4:7").position(t)
    other = parse_head_motion("noise:0.5:0.4:8").position(t)
    np.testing.assert_array_equal(d, again)
    assert not np.allclose(d, other)


@pytest.mark.parametrize(("preset", "breath_hz"), [("calm", 0.25), ("deep", 0.2)])
def test_physiological_breathing_is_at_the_breath_rate(preset: str, breath_hz: float) -> None:
    motion = parse_head_motion(f"physio:{preset}")
    t = np.arange(0, 300, 0.005)
    d = motion.position(t)
    assert d[0] == 0.0  # the membrane starts at rest at the touch point
    spectrum = np.abs(np.fft.rfft(d - d.mean()))
    frequency = np.fft.rfftfreq(d.size, 0.005)
    band = frequency > 0.1  # above the drift
    peak = frequency[band][np.argmax(spectrum[band])]
    assert peak == pytest.approx(breath_hz, rel=0.1)


def test_startle_moves_millimetres_within_the_rise_time() -> None:
    motion = parse_head_motion("physio:startle")
    quiet = parse_head_motion("physio:calm")  # the same seed: the same breathing
    t = np.arange(20, 40, 0.001)
    event = motion.position(t) - quiet.position(t)
    assert np.max(event) == pytest.approx(2.0, rel=1e-3)
    rise = t[np.argmax(event)] - t[np.argmax(event > 0.0)]
    assert 0.1 <= rise <= 0.3
    assert 0.14 <= rise <= 0.16  # the preset's 150 ms


def test_physiological_parameters_and_their_errors() -> None:
    t = np.arange(0, 120, 0.01)
    deeper = parse_head_motion("physio:calm,breath_mm=1.5,drift_mm=0,cardiac_mm=0")
    calm = parse_head_motion("physio:calm,drift_mm=0,cardiac_mm=0")
    # the same seed, so the same wander of rate and depth: three times the breath
    np.testing.assert_allclose(deeper.position(t), 3 * calm.position(t), rtol=1e-9, atol=1e-12)
    for spec, message in (
        ("physio:panic", "unknown preset 'panic'"),
        ("physio:calm,tempo=2", "unknown parameter 'tempo'"),
        ("physio:calm,breath_hz=0", "breath_hz must be positive"),
        ("physio:calm,breath_mm", "expected KEY=VALUE"),
        ("physio:calm,breath_mm=x", "is not a number"),
        ("noise:0.5:0.1:x", "SEED = 'x' must be a whole number"),
        ("noise:0.5", "expected noise:BANDWIDTH_HZ:RMS_MM[:SEED]"),
        ("multisine:0.1:0.5,0.2", "expected multisine:F1:A1"),
        ("multisine:0.1:-1", "AMP_MM = -1 must be positive"),
    ):
        with pytest.raises(UserError, match=re.escape(message)):
            parse_head_motion(spec)
