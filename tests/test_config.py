"""The config tree: presets, TOML round trip and one-line errors for bad values."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from headmotion.config import Config, build_config, load_config, to_toml, with_overrides
from headmotion.errors import UserError


def test_paper_is_the_default_and_carries_published_numbers() -> None:
    config = load_config()
    assert config.preset == "paper"
    assert config.force_controller.kp_mm_per_n == 0.58
    assert config.force_controller.ki_mm_per_n_s == 6.72
    assert config.force_controller.kd_mm_s_per_n == 0.00724
    assert config.force_controller.derivative_filter_s == 0.0171
    assert config.membrane.nominal_numerator == [24.27, 35.87]
    assert config.membrane.nominal_denominator == [1.0, 7.683, 19.0]
    assert (config.dob.natural_frequency_hz, config.dob.quality_factor) == (4.0, 0.707)
    assert config.force_controller.desired_force_n == 0.04


def test_ideal_preset_is_linear() -> None:
    config = load_config(preset="ideal")
    assert not config.stage.has_friction
    assert math.isinf(config.stage.command_limit_v)
    assert math.isinf(config.stage.travel_max_mm)
    assert config.membrane.stiffness_ratio == 1.0 and not config.membrane.one_sided
    assert config.force_sensor.noise_std_n == 0.0 and config.encoder.resolution_mm == 0.0
    assert not config.motion_controller.friction_compensation
    assert not config.motion_controller.sliding_mode


@pytest.mark.parametrize("preset", ["paper", "ideal"])
def test_toml_round_trip(preset: str) -> None:
    config = load_config(preset=preset)
    assert build_config(tomllib.loads(to_toml(config))) == config


def test_show_names_unit_and_source_of_every_key() -> None:
    text = to_toml(load_config())
    for line in text.splitlines():
        if "=" in line and not line.startswith(("#", "preset", "[")):
            assert "# [" in line and "(" in line.split("#", 1)[1], line
    assert "kp_mm_per_n = 0.58 # [mm/N] proportional gain K_pf (paper eq. (4))" in text


def test_partial_file_over_preset(tmp_path: Path) -> None:
    path = tmp_path / "partial.toml"
    path.write_text('preset = "ideal"\n[force_controller]\nki_mm_per_n_s = 30.0\n')
    config = load_config(path=path)
    assert config.preset == "ideal"
    assert config.force_controller.ki_mm_per_n_s == 30.0
    assert config.force_controller.kp_mm_per_n == 0.58
    assert load_config(preset="paper", path=path).stage.has_friction


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        (
            "[stage]\nfoo = 1\n",
            "unknown key 'stage.foo' (allowed here: command_limit_v, coulomb_backward_v",
        ),
        ("[nonsense]\nx = 1\n", "unknown key 'nonsense'"),
        (
            "[force_controller]\nkp_mm_per_n = -0.5\n",
            "force_controller.kp_mm_per_n = -0.5: Input should be greater than or equal to 0",
        ),
        ("[force_controller]\nki_mm_per_n_s = -1\n", "force_controller.ki_mm_per_n_s = -1"),
        (
            "[dob]\nnatural_frequency_hz = 500.0\n",
            "dob.natural_frequency_hz = 500.0 must be below the Nyquist frequency 500 Hz",
        ),
        ("[dob]\nnatural_frequency_hz = 800.0\n", "must be below the Nyquist frequency"),
        (
            "[dob]\nquality_factor = 0.0\n",
            "dob.quality_factor = 0.0: Input should be greater than 0",
        ),
        ("[dob]\nquality_factor = -1.0\n", "dob.quality_factor = -1.0"),
        (
            "[simulation]\ncontrol_period_s = 0.0\n",
            "simulation.control_period_s = 0.0: Input should be greater than 0",
        ),
        ("[simulation]\ncontrol_period_s = -0.001\n", "simulation.control_period_s = -0.001"),
        (
            "[stage]\ntravel_min_mm = 5.0\ntravel_max_mm = 1.0\n",
            "stage.travel_min_mm = 5.0 must be below",
        ),
        ("[stage]\nstatic_forward_v = 0.1\n", "stage.static_forward_v = 0.1 must be at least"),
        ("[membrane]\nnominal_numerator = [-24.27, 35.87]\n", "minimum phase"),
        ("[membrane]\nnominal_denominator = [1.0, -7.0, 19.0]\n", "P_fn must be stable"),
        ('[force_controller]\nkp_mm_per_n = "big"\n', "force_controller.kp_mm_per_n = 'big'"),
        ('[dob]\ndiscretization = "euler"\n', "dob.discretization = 'euler'"),
        ("[stage\n", "not valid TOML"),
    ],
)
def test_bad_values_are_one_line_errors(tmp_path: Path, toml: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    with pytest.raises(UserError) as info:
        load_config(path=path)
    text = str(info.value)
    assert message in text
    assert "\n" not in text
    assert str(path) in text


def test_missing_file_and_unknown_preset() -> None:
    with pytest.raises(UserError, match="cannot read it"):
        load_config(path="/nonexistent/config.toml")
    with pytest.raises(UserError, match="unknown preset 'fancy' \\(allowed: paper, ideal\\)"):
        load_config(preset="fancy")


def test_with_overrides_revalidates() -> None:
    config = load_config()
    assert (
        with_overrides(config, {"membrane": {"stiffness_ratio": 2.0}}).membrane.stiffness_ratio
        == 2.0
    )
    with pytest.raises(UserError, match=r"membrane\.stiffness_ratio"):
        with_overrides(config, {"membrane": {"stiffness_ratio": 0.0}})


def test_config_is_immutable() -> None:
    config = Config()
    with pytest.raises(Exception):  # noqa: B017 - pydantic's frozen-instance error
        config.stage.pole_rad_s = 1.0  # type: ignore[misc]
