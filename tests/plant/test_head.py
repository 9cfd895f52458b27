"""Head-motion sources: sine programs, CSV records and their errors."""

from __future__ import annotations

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
