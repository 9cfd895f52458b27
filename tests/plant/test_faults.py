"""Fault specs and the device-side fault functions, sample by sample."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headmotion.config import FAULT_KINDS, load_config
from headmotion.errors import UserError
from headmotion.plant import faults
from headmotion.plant.faults import Fault, pack_faults, parse_fault

TS = 0.001


@pytest.fixture(scope="module")
def config():
    return load_config()


def packed(*fault_list: Fault) -> np.ndarray:
    return pack_faults(list(fault_list), TS)


@pytest.mark.parametrize(
    ("spec", "kind", "time_s", "magnitude"),
    [
        ("nan@2.5", "nan", 2.5, 26.0),  # the middle of [1, 50], whole samples
        ("spike@1:-0.2", "spike", 1.0, -0.2),
        ("stuck@0", "stuck", 0.0, 2.6),
        ("force-bias@3.25:0.05", "force-bias", 3.25, 0.05),
        ("startle@4", "startle", 4.0, -1.75),  # toward the device by default
        ("encoder-jump@1:-0.5", "encoder-jump", 1.0, -0.5),
    ],
)
def test_parse_fault(config, spec, kind, time_s, magnitude) -> None:
    fault = parse_fault(spec, config, 30.0)
    assert (fault.kind, fault.time_s) == (kind, time_s)
    assert fault.magnitude == pytest.approx(magnitude)


def test_startle_rise_defaults_to_the_middle_and_can_be_given(config) -> None:
    assert parse_fault("startle@1:-2", config).rise_s == pytest.approx(0.2)
    assert parse_fault("startle@1:-2:0.15", config).rise_s == pytest.approx(0.15)


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("nan", "expected KIND@TIME_S[:MAGNITUDE]"),
        ("smoke@1", "unknown kind 'smoke'"),
        ("nan@soon", "TIME_S = 'soon' is not a number"),
        ("nan@-1", "must be >= 0"),
        ("nan@31", "past the end of the run (30 s)"),
        ("nan@inf", "is not finite"),
        ("stuck@1:-2", "MAGNITUDE = -2 must be positive"),
        ("spike@1:0", "must be non-zero"),
        ("spike@1:big", "MAGNITUDE = 'big' is not a number"),
        ("nan@1:2:3", "only a startle takes a fourth field"),
        ("startle@1:-2:0", "RISE_S = 0 must be positive"),
    ],
)
def test_bad_specs_are_one_line_user_errors(config, spec, fragment) -> None:
    with pytest.raises(UserError) as info:
        parse_fault(spec, config, 30.0)
    message = str(info.value)
    assert fragment in message and "\n" not in message


def test_every_kind_parses_with_its_default(config) -> None:
    for kind in FAULT_KINDS:
        fault = parse_fault(f"{kind}@1", config)
        low, high = config.faults.magnitude_range(kind)
        assert low <= abs(fault.magnitude) <= high


def test_slots_start_and_end_in_control_steps() -> None:
    nan = Fault("nan", 1.0, 3.0).slot(TS)
    assert (nan[faults.SLOT.start], nan[faults.SLOT.end]) == (1000, 1003)
    stuck = Fault("stuck", 1.0, 0.25).slot(TS)
    assert stuck[faults.SLOT.end] == 1250
    bias = Fault("force-bias", 1.0, 0.1).slot(TS)
    assert bias[faults.SLOT.end] == faults.FOREVER


def test_too_many_faults_is_a_user_error() -> None:
    with pytest.raises(UserError, match="exceed the limit of 8"):
        pack_faults([Fault("nan", 1.0, 1.0)] * 9, TS)


def test_force_faults_sample_by_sample() -> None:
    p = packed(
        Fault("nan", 0.002, 2.0),
        Fault("spike", 0.005, 0.3),
        Fault("dropout", 0.007, 1.0),
        Fault("force-bias", 0.009, -0.05),
        Fault("stuck", 0.011, 0.003),
    )
    state = np.zeros(faults.N_STATE)
    readings = []
    for k in range(16):
        value, valid = faults.force_fault(p, state, k, 0.04 + 0.001 * k, 0.04 + 0.001 * k)
        readings.append((value, valid))
    true = [0.04 + 0.001 * k for k in range(16)]
    assert readings[1] == (pytest.approx(true[1]), True)
    assert math.isnan(readings[2][0]) and math.isnan(readings[3][0])
    assert readings[4][0] == pytest.approx(true[4])
    assert readings[5][0] == pytest.approx(true[5] + 0.3)
    assert readings[7][1] is False and readings[8][1] is True
    assert readings[9][0] == pytest.approx(true[9] - 0.05)
    # stuck from step 11 for 3 steps at its value then, with the bias in it
    frozen = true[11] - 0.05
    assert [r[0] for r in readings[11:14]] == pytest.approx([frozen] * 3)
    assert readings[14][0] == pytest.approx(true[14] - 0.05)


def test_inf_takes_the_sign_of_its_magnitude() -> None:
    p = packed(Fault("inf", 0.0, -2.0))
    value, _ = faults.force_fault(p, np.zeros(faults.N_STATE), 1, 0.04, 0.04)
    assert value == -math.inf


def test_encoder_jump_stall_and_overrun() -> None:
    p = packed(
        Fault("encoder-jump", 0.003, 0.5),
        Fault("stall", 0.005, 0.002),
        Fault("overrun", 0.008, 5.0),
    )
    state = np.zeros(faults.N_STATE)
    assert faults.position_fault(p, state, 2, 1.0) == (1.0, True)
    assert faults.position_fault(p, state, 3, 1.0) == (1.5, True)
    assert [faults.stage_stalled(p, k) for k in range(4, 8)] == [False, True, True, False]
    assert faults.late_steps(p, 8, TS) == 5 and faults.late_steps(p, 9, TS) == 0


def test_startle_is_a_raised_cosine_step() -> None:
    p = packed(Fault("startle", 1.0, -2.0, 0.2))
    for t in (0.9, 1.0, 1.05, 1.1, 1.15, 1.2, 1.5):
        fraction = min(max((t - 1.0) / 0.2, 0.0), 1.0)
        expected = -2.0 * 0.5 * (1.0 - math.cos(math.pi * fraction))
        assert faults.head_offset(p, t) == pytest.approx(expected, abs=1e-15)


@pytest.mark.parametrize(
    ("spec", "kind", "magnitude"),
    [
        ("gain@1:0.4", "gain", 0.4),
        ("drift@1:-0.05", "drift", -0.05),
        ("stuck-noisy@1:2", "stuck-noisy", 2.0),
        ("noise@1:3", "noise", 3.0),
        ("encoder-dropout@1:4", "encoder-dropout", 4.0),
        ("encoder-scale@1:1.1", "encoder-scale", 1.1),
        ("encoder-drift@1:-0.5", "encoder-drift", -0.5),
    ],
)
def test_parse_the_kinds_of_issue_16(config, spec, kind, magnitude) -> None:
    fault = parse_fault(spec, config, 30.0)
    assert (fault.kind, fault.time_s, fault.magnitude) == (kind, 1.0, magnitude)


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("gain@1:-0.4", "MAGNITUDE = -0.4 must be positive"),
        ("noise@1:0", "MAGNITUDE = 0 must be positive"),
        ("encoder-scale@1:x", "MAGNITUDE = 'x' is not a number"),
        ("drift@1:0", "MAGNITUDE = 0 must be non-zero"),
        ("encoder-dropout@1:-3", "must be positive"),
        ("stuck-noisy@1:2:3", "only a startle takes a fourth field"),
    ],
)
def test_bad_specs_of_the_new_kinds(config, spec, fragment) -> None:
    with pytest.raises(UserError) as info:
        parse_fault(spec, config, 30.0)
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_gain_drift_and_noise_act_on_their_parts_of_the_reading() -> None:
    """Closed forms: gain scales the noise-free part, noise the noise, drift ramps per step."""
    p = packed(Fault("gain", 0.002, 0.4), Fault("drift", 0.004, -0.5), Fault("noise", 0.006, 3.0))
    state = np.zeros(faults.N_STATE)
    true, noise = 0.2, 0.001
    got = [faults.force_fault(p, state, k, true + noise, true)[0] for k in range(9)]
    assert got[1] == pytest.approx(true + noise)
    assert got[2] == pytest.approx(0.4 * true + noise)
    # faults act in list order: the drift (1 step old at step 5: -0.5 N/s x 1 ms) comes
    # after the gain, so the gain does not scale it
    assert got[5] == pytest.approx(0.4 * true + noise - 0.0005)
    assert got[8] == pytest.approx(0.4 * true - 4 * 0.0005 + 3.0 * noise)


def test_stuck_noisy_freezes_the_value_and_keeps_the_noise() -> None:
    p = packed(Fault("stuck-noisy", 0.003, 0.004))
    state = np.zeros(faults.N_STATE)
    rng = np.random.default_rng(1)
    out = []
    for k in range(9):
        true, noise = 0.04 + 0.01 * k, 0.001 * rng.standard_normal()
        out.append((faults.force_fault(p, state, k, true + noise, true)[0], true, noise))
    for k in (3, 4, 5, 6):
        assert out[k][0] == pytest.approx(0.07 + out[k][2])  # frozen at step 3's true value
    assert out[7][0] == pytest.approx(out[7][1] + out[7][2])


def test_encoder_dropout_scale_and_drift() -> None:
    p = packed(
        Fault("encoder-dropout", 0.002, 2.0),
        Fault("encoder-scale", 0.005, 1.1),
        Fault("encoder-drift", 0.007, 2.0),
    )
    state = np.zeros(faults.N_STATE)
    got = [faults.position_fault(p, state, k, 1.0 + 0.01 * k) for k in range(10)]
    assert [valid for _, valid in got[:5]] == [True, True, False, False, True]
    assert got[5][0] == pytest.approx(1.05)  # the scale anchors where it starts
    assert got[6][0] == pytest.approx(1.05 + 1.1 * 0.01)
    # from step 7 the drift adds 2 mm/s x 1 ms a step, after the scale (in list order)
    assert got[9][0] == pytest.approx(1.05 + 1.1 * 0.04 + 2 * 0.002)
