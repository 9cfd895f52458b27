"""Friction compensation and the adaptive sliding-mode term against closed form."""

from __future__ import annotations

import numpy as np
import pytest

from headmotion.control import friction
from headmotion.control.friction import coulomb_compensation, sliding_mode_step, smooth_projection


def params(**overrides: float) -> np.ndarray:
    p = np.zeros(friction.N_PARAMS)
    values = dict(
        coulomb_enabled=1.0,
        sigma=0.45,
        delta=0.05,
        inverse_sign_band=1 / 0.05,
        sliding_enabled=1.0,
        rho=2.0,
        boundary=0.3,
        inverse_boundary=1 / 0.3,
        k_max=0.3,
        projection_width=0.03,
        weight_integral=160.0,
        weight_error=40.5,
        weight_rate=0.0994,
        ts=0.001,
    )
    values.update(overrides)
    for name, value in values.items():
        p[getattr(friction.PARAMS, name)] = value
    return p


@pytest.mark.parametrize(
    ("velocity", "expected"), [(1.0, 0.40), (-1.0, -0.50), (0.0, 0.0), (0.025, 0.2)]
)
def test_asymmetric_coulomb_compensation(velocity: float, expected: float) -> None:
    # sigma sign(v) - delta |sign(v)|, with sign ramped over |v| < 0.05 mm/s
    assert coulomb_compensation(params(), velocity) == pytest.approx(expected)


def test_disabled_terms_are_zero() -> None:
    p = params(coulomb_enabled=0.0, sliding_enabled=0.0)
    assert coulomb_compensation(p, 3.0) == 0.0
    assert sliding_mode_step(p, np.array([0.2]), 1.0, 1.0, 1.0) == 0.0


def test_projection_passes_inside_and_stops_at_band_edge() -> None:
    assert smooth_projection(5.0, 0.1, 0.3, 0.03) == 5.0
    assert smooth_projection(5.0, 0.315, 0.3, 0.03) == pytest.approx(2.5)
    assert smooth_projection(5.0, 0.33, 0.3, 0.03) == 0.0
    assert smooth_projection(-5.0, 0.33, 0.3, 0.03) == -5.0


def test_switching_gain_adapts_and_stays_bounded() -> None:
    p = params(rho=10.0)
    state = np.array([0.0])
    outputs = [sliding_mode_step(p, state, 0.0, 0.05, 0.0) for _ in range(20000)]  # s = 2.0 V
    assert 0.3 < state[0] <= 0.3 + 0.03
    assert outputs[-1] == pytest.approx(state[0], rel=1e-3)  # saturated: k_s sat(s/phi) = k_s


def test_no_adaptation_and_linear_output_inside_boundary_layer() -> None:
    p = params()
    state = np.array([0.2])
    s = 40.5 * 0.001  # 0.0405 V, inside the 0.3 V layer
    out = sliding_mode_step(p, state, 0.0, 0.001, 0.0)
    assert state[0] == 0.2
    assert out == pytest.approx(0.2 * s / 0.3)


def test_large_discrete_adaptation_steps_never_leave_the_band() -> None:
    p = params(rho=1e5)
    state = np.array([0.0])
    for _ in range(100):
        sliding_mode_step(p, state, 0.0, 0.05, 0.0)
    assert state[0] <= 0.3 + 0.03
