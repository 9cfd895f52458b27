"""The ideal preset against the frequency-domain prediction |T(jw)| A/sqrt(2).

The issue asks for 2%; the simulation agrees to about 2e-5, so the tests hold it to 0.1%.

The reference is built with python-control directly from the config numbers
(:mod:`tests.reference`: ``control.lqr`` for the motion gains; ``control.interconnect`` here for
the loop with the DOB's internal positive feedback), independently of ``headmotion.analysis``.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from headmotion.config import Config
from tests.reference import independent_blocks


def reference_loop(config: Config, with_dob: bool) -> ct.StateSpace:
    """Closed loop from the head motion d to [F, d_hat - d]."""
    blocks = independent_blocks(config)
    gain = 1.0 if with_dob else 0.0
    parts = [
        ct.ss(ct.feedback(blocks["open_inner"], 1), inputs="x_ref", outputs="x"),
        ct.ss(blocks["C_f"], inputs="e_f", outputs="u_f"),
        ct.ss(blocks["P_f"], inputs="delta", outputs="F"),
        ct.ss(blocks["Q"], inputs="x", outputs="q_x"),
        ct.ss(blocks["Q"] / blocks["P_fn"], inputs="F", outputs="q_f"),
        ct.summing_junction(["x", "-d"], "delta"),
        ct.summing_junction(["-F"], "e_f"),
        ct.summing_junction(["q_x", "-q_f"], "d_hat"),
        ct.ss([], [], [], [[1.0, gain]], inputs=["u_f", "d_hat"], outputs="x_ref"),
        ct.summing_junction(["d_hat", "-d"], "estimate_error"),
    ]
    return ct.interconnect(parts, inputs="d", outputs=["F", "estimate_error"])


@pytest.fixture(scope="module")
def predictions(ideal_config: Config) -> dict[str, ct.StateSpace]:
    return {
        "force_only": reference_loop(ideal_config, False),
        "with_dob": reference_loop(ideal_config, True),
    }


def gains(system: ct.StateSpace, frequency_hz: float) -> np.ndarray:
    return np.abs(system(2j * np.pi * frequency_hz)).ravel()


def test_reference_loops_are_stable(predictions: dict[str, ct.StateSpace]) -> None:
    for system in predictions.values():
        assert np.all(ct.poles(system).real < 0)


def test_table2_rms_matches_frequency_response(ideal_config, ideal_run, predictions) -> None:
    for row in ideal_run.tables["table2"]:
        f, a = row["frequency_hz"], row["amplitude_mm"]
        for key in ("force_only", "with_dob"):
            expected = gains(predictions[key], f)[0] * a / np.sqrt(2)
            assert row[key]["rms_n"] == pytest.approx(expected, rel=1e-3), (f, a, key)
            assert row[key]["rms_true_n"] == pytest.approx(expected, rel=1e-3)
        # no control: the stage is held, F = -P_f d
        membrane = ct.tf(
            ideal_config.membrane.nominal_numerator, ideal_config.membrane.nominal_denominator
        )
        expected = abs(membrane(2j * np.pi * f)) * a / np.sqrt(2)
        assert row["no_control"]["rms_n"] == pytest.approx(expected, rel=1e-3)


def test_table1_rms_matches_one_minus_q(ideal_run, predictions) -> None:
    for row in ideal_run.tables["table1"]:
        f, a = row["frequency_hz"], row["amplitude_mm"]
        expected_um = 1000 * gains(predictions["with_dob"], f)[1] * a / np.sqrt(2)
        assert row["rms_um"] == pytest.approx(expected_um, rel=1e-3), (f, a)


def test_ideal_preset_never_loses_contact(ideal_run) -> None:
    for row in ideal_run.tables["table2"]:
        for key in ("force_only", "with_dob", "no_control"):
            assert row[key]["contact_lost_s"] == 0.0
