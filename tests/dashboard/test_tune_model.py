"""The Tune tab's computation without a browser: the numbers of independent python-control
loops and of ``headmotion design``, the config's own messages for invalid inputs, and an export
the CLI reads back."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from headmotion.analysis.design import design_summary, frequency_grid
from headmotion.analysis.loops import LoopModels
from headmotion.config import load_config
from headmotion.control.cascade import MODE_LABELS, Mode
from headmotion.dashboard.tune import (
    RESPONSE_MAX_S,
    TuneInputs,
    Tuner,
    case_motion,
    head_motion_cases,
    margins_lines,
    mode_labels,
)
from headmotion.errors import UserError
from tests.reference import independent_blocks, loop_opened_at_reference


@pytest.fixture(scope="module")
def tuner() -> Tuner:
    return Tuner()


def inputs(tuner: Tuner, mode: str = "force+dob", **values: float | None) -> TuneInputs:
    base = tuner.defaults()
    return TuneInputs({**base.values, **values}, mode, base.case)


def test_defaults_are_the_config_and_every_mode_is_offered(tuner: Tuner) -> None:
    base = tuner.defaults()
    assert base.values == {
        "kp": 0.58,
        "ki": 6.72,
        "kd": 0.00724,
        "tf": 0.0171,
        "fn": 4.0,
        "q": 0.707,
    }
    assert base.case == "sine:0.1:1"  # the case of Fig. 5
    assert mode_labels() == [MODE_LABELS[mode] for mode in Mode]  # read at run time
    cases = head_motion_cases(tuner.base)
    assert "sine:0.2:0.5" in cases and "physio:startle" in cases
    assert case_motion("sine:0.05:1")[1] == 20.0  # one period
    assert case_motion("sine:2:0.1")[1] == 5.0  # at least 5 s
    assert case_motion("physio:calm")[1] == RESPONSE_MAX_S
    with pytest.raises(UserError, match="expected sine:, multisine:, noise: or physio:"):
        case_motion("chirp:1")
    with pytest.raises(UserError, match="reads no files"):
        case_motion("/etc/passwd")


def disturbance_to_force_reference(blocks: dict, with_dob: bool) -> ct.StateSpace:
    """F/D of the loop of Fig. 3 built from independent blocks (tests/reference.py)."""
    gm = ct.feedback(blocks["open_inner"], 1)
    parts = [
        ct.ss(gm, inputs="x_ref", outputs="x"),
        ct.ss(blocks["P_f"], inputs="indentation", outputs="F"),
        ct.ss(-blocks["C_f"], inputs="F", outputs="u_f"),
        ct.summing_junction(["x", "-d"], "indentation"),
    ]
    if with_dob:
        parts += [
            ct.ss(blocks["Q"], inputs="x", outputs="q_x"),
            ct.ss(blocks["Q"] / blocks["P_fn"], inputs="F", outputs="q_f"),
            ct.summing_junction(["u_f", "q_x", "-q_f"], "x_ref"),
        ]
    else:
        parts.append(ct.summing_junction(["u_f"], "x_ref"))
    return ct.interconnect(parts, inputs="d", outputs="F")


@pytest.mark.parametrize("preset", ["paper", "ideal"])
def test_the_numbers_match_independent_python_control_loops(preset: str) -> None:
    tuner = Tuner(preset=preset)
    values = {**tuner.defaults().values, "kp": 0.9, "ki": 8.0, "fn": 5.0, "q": 0.8}
    for mode, with_dob in (("force", False), ("force+dob", True)):
        result = tuner.evaluate(TuneInputs(values, mode, "sine:0.1:1"))
        blocks = independent_blocks(result.config)
        _, pm, _, _, wgc, _ = ct.stability_margins(blocks["open_inner"])
        inner = result.summary["inner_loop"]
        assert inner["crossover_hz"] == pytest.approx(wgc / (2 * math.pi), rel=1e-6)
        assert inner["phase_margin_deg"] == pytest.approx(pm, rel=1e-6)
        gm = ct.feedback(blocks["open_inner"], 1)
        bandwidth = ct.bandwidth(gm) / (2 * math.pi)
        assert result.summary["f_gmc_hz"] == pytest.approx(bandwidth, rel=1e-6)
        cutoff = result.summary["q_filter"]["cutoff_hz"]
        assert abs(blocks["Q"](2j * math.pi * cutoff)) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
        assert result.summary["remark1"]["ratio"] == pytest.approx(cutoff / 0.1)
        assert result.summary["remark2"]["ratio"] == pytest.approx(bandwidth / cutoff, rel=1e-6)
        loop = loop_opened_at_reference(blocks, with_dob)
        _, pm, _, _, wgc, _ = ct.stability_margins(loop)
        assert result.outer is not None
        assert result.outer["crossover_hz"] == pytest.approx(wgc / (2 * math.pi), rel=1e-5)
        assert result.outer["phase_margin_deg"] == pytest.approx(pm, rel=1e-5)
        poles = ct.poles(ct.feedback(loop, 1))
        assert result.outer["stable"] == bool(np.all(poles.real < 0))
        jw = 2j * math.pi * result.frequency_hz
        np.testing.assert_allclose(
            result.disturbance_to_force[mode],
            np.abs(disturbance_to_force_reference(blocks, with_dob)(jw)).ravel(),
            rtol=1e-6,
        )
        np.testing.assert_allclose(result.disturbance_to_force["none"], np.abs(blocks["P_f"](jw)))
        q = blocks["Q"](jw)
        np.testing.assert_allclose(result.q_db, 20 * np.log10(np.abs(q)), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(result.gm_db, 20 * np.log10(np.abs(gm(jw))), atol=1e-9)


def test_the_numbers_are_those_of_headmotion_design(tuner: Tuner) -> None:
    result = tuner.evaluate(inputs(tuner, kp=1.1, fn=6.0))
    config = load_config(
        overrides={"force_controller": {"kp_mm_per_n": 1.1}, "dob": {"natural_frequency_hz": 6.0}}
    )
    assert result.config == config
    expected = design_summary(config)
    for key in ("inner_loop", "f_gmc_hz", "q_filter", "remark1", "remark2"):
        assert result.summary[key] == expected[key]
    assert result.outer is not None
    assert result.outer == expected["outer_loop"]["force+dob"]
    models = LoopModels.from_config(config)
    grid = frequency_grid(config)
    for mode in (Mode.NONE, Mode.FORCE, Mode.FORCE_DOB):
        np.testing.assert_array_equal(
            result.disturbance_to_force[mode.label], np.abs(models.disturbance_to_force(mode, grid))
        )
    # every mode's |F/D| is what headmotion design writes
    for row_index in (0, 100, len(grid) - 1):
        row = expected["disturbance_to_force"][row_index]
        for label in mode_labels():
            assert result.disturbance_to_force[label][row_index] == row[label]
    text = dict((item, line) for item, line, _ in margins_lines(result))
    pm = expected["outer_loop"]["force+dob"]["phase_margin_deg"]
    assert f"PM {pm:.1f}°" in text["Outer loop, force+dob"]
    # the time response is the simulator's, over one period of the 0.1 Hz case
    assert result.metrics["duration_s"] == 10.0
    assert result.response["t_s"][-1] == pytest.approx(10.0, abs=0.02)
    assert np.all(np.isfinite(result.response["force_measured_n"]))


def test_mode_none_has_no_outer_loop(tuner: Tuner) -> None:
    result = tuner.evaluate(inputs(tuner, mode="none"))
    assert result.outer is None and "no outer loop" in result.outer_note


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (
            {"kp": -0.1},
            "force_controller.kp_mm_per_n = -0.1: Input should be greater than or equal to 0",
        ),
        ({"kd": -1e-3}, "force_controller.kd_mm_s_per_n = -0.001"),
        ({"ki": 0.0}, "needs integral action"),
        (
            {"fn": 500.0},
            "dob.natural_frequency_hz = 500.0 must be below the Nyquist frequency 500 Hz",
        ),
        ({"fn": 1e4}, "must be below the Nyquist frequency"),
        ({"q": 0.0}, "dob.quality_factor = 0.0: Input should be greater than 0"),
        ({"kp": None}, "K_pf (mm/N): enter a number"),
        ({"tf": float("nan")}, "T_f (s): enter a number"),
    ],
)
def test_invalid_inputs_give_the_config_message(tuner: Tuner, values: dict, message: str) -> None:
    with pytest.raises(UserError) as caught:
        tuner.evaluate(inputs(tuner, **values))
    assert message in str(caught.value)


def test_an_unknown_mode_or_case_is_refused(tuner: Tuner) -> None:
    with pytest.raises(UserError, match="mode 'turbo'"):
        tuner.config(inputs(tuner, mode="turbo"))
    with pytest.raises(UserError, match="expected sine"):
        tuner.config(TuneInputs(tuner.defaults().values, "force", "sine:x"))


def test_export_holds_the_changed_keys_and_the_base_file(tmp_path) -> None:
    base = tmp_path / "base.toml"
    base.write_text("[membrane]\nstiffness_ratio = 1.5\n")
    tuner = Tuner(path=base)
    assert tuner.base.membrane.stiffness_ratio == 1.5
    result = tuner.evaluate(inputs(tuner, q=0.9))
    exported = tmp_path / "tuned.toml"
    exported.write_text(tuner.export_toml(result))
    text = exported.read_text()
    assert "quality_factor = 0.9" in text and "stiffness_ratio = 1.5" in text
    assert "kp_mm_per_n" not in text  # unchanged from the preset
    assert load_config(path=exported) == result.config
