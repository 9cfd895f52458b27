"""System identification against the true models the data were made from.

The references are independent of the fitting code: the simulator's membrane (P_fn with
stiffness ratio 1), data made with python-control's ``forced_response`` and with scipy's
``lsim``, and the stage driven through python-control's zero-order-hold model.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import control as ct
import numpy as np
import pytest

from headmotion.analysis.identify import (
    MAX_STATES,
    MEMBRANE_COLUMNS,
    Identification,
    Structure,
    config_fragment,
    fit,
    identify_file,
    parse_order,
    write_config_fragment,
)
from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.experiments.excitation import chirp, stage_open_loop_log
from headmotion.io import write_timeseries
from headmotion.lti import MAX_ORDER
from headmotion.plant.head import RecordedMotion
from headmotion.sim.kernel import RECORD_COLUMNS
from headmotion.sim.scenario import simulate

P_FN_NUM = (24.27, 35.87)
P_FN_DEN = (1.0, 7.683, 19.0)
TS = 0.001


def assert_recovered(result: Identification, num, den, rel: float = 0.05, z: float = 3.0) -> None:
    """Every coefficient within ``rel`` of the truth and within ``z`` standard errors."""
    got = np.concatenate([result.numerator, result.denominator])
    se = np.concatenate([result.numerator_stderr, result.denominator_stderr])
    true = np.concatenate([num, den])
    free = se > 0
    np.testing.assert_allclose(got, true, rtol=rel, atol=1e-12)
    assert np.all(np.abs(got - true)[free] <= z * se[free]), (got, true, se)


def chirp_motion(amplitude: float, duration: float) -> RecordedMotion:
    signal = chirp(amplitude, 0.05, 10.0, duration, 1000.0)
    return RecordedMotion(signal.times_s, signal.values)


@pytest.fixture(scope="module")
def membrane_log() -> np.ndarray:
    """Mode none on the paper preset with the true membrane equal to P_fn, 30 s log chirp."""
    config = load_config(preset="paper", overrides={"membrane": {"stiffness_ratio": 1.0}})
    result = simulate(config, Mode.NONE, chirp_motion(0.008, 30.0), 30.0, 0.0, record=True)
    assert result.metrics.contact_lost_s == 0.0
    return result.timeseries


@pytest.fixture(scope="module")
def membrane_fit(membrane_log: np.ndarray) -> Identification:
    column = RECORD_COLUMNS.index
    u = membrane_log[:, column("x_mm")] - membrane_log[:, column("d_mm")]
    y = membrane_log[:, column("force_measured_n")]
    return fit(parse_order("membrane", None), TS, u, y, "simulated")


def test_membrane_recovers_p_fn_from_the_simulator(membrane_fit: Identification) -> None:
    assert membrane_fit.denominator[0] == 1.0
    assert_recovered(membrane_fit, P_FN_NUM, P_FN_DEN)
    q = membrane_fit.quality
    # the force sensor's 1 mN white noise (plus 0.1 mN quantisation) is all that is left
    assert q.residual_rms == pytest.approx(np.hypot(1e-3, 1e-4 / np.sqrt(12)), rel=0.03)
    assert q.residual_white
    assert q.nrms_fit_pct > 85.0
    assert q.frf_error_pct < 10.0
    assert membrane_fit.warnings == ()


def test_membrane_frequency_response_matches_closed_form(membrane_fit: Identification) -> None:
    fr = membrane_fit.frequency
    used = fr.used
    assert np.count_nonzero(used) > 20
    exact = ct.tf(list(P_FN_NUM), list(P_FN_DEN))(2j * np.pi * fr.frequency_hz[used])
    np.testing.assert_allclose(fr.model[used], exact, rtol=0.01)
    assert np.median(np.abs(fr.measured[used] / exact - 1.0)) < 0.05


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_identify_file_reads_logs(membrane_log: np.ndarray, tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"log{suffix}"
    write_timeseries(path, RECORD_COLUMNS, membrane_log)
    result = identify_file(path, "membrane", start_s=2.0, end_s=14.0)
    rows = membrane_log[2000:14001]
    column = RECORD_COLUMNS.index
    u = rows[:, column("x_mm")] - rows[:, column("d_mm")]
    expected = fit(parse_order("membrane", None), TS, u, rows[:, column("force_measured_n")])
    assert result.n_samples == 12001 and result.start_s == pytest.approx(2.0)
    # the CSV stores 9 significant digits; the difference is far below the standard errors
    np.testing.assert_allclose(result.numerator, expected.numerator, rtol=1e-4)
    np.testing.assert_allclose(result.denominator, expected.denominator, rtol=1e-4)


def test_fragment_loads_and_sets_the_true_membrane(
    membrane_fit: Identification, tmp_path: Path
) -> None:
    path = tmp_path / "identified-membrane.toml"
    write_config_fragment(path, membrane_fit)
    text = path.read_text()
    assert "standard errors" in text and "normalised RMS fit" in text
    config = load_config(preset="paper", path=path)
    np.testing.assert_allclose(config.membrane.nominal_numerator, membrane_fit.numerator, 1e-6)
    np.testing.assert_allclose(config.membrane.nominal_denominator, membrane_fit.denominator, 1e-6)
    assert config.membrane.true_coefficients() == (
        config.membrane.nominal_numerator,
        config.membrane.nominal_denominator,
    )


def _control_membrane_data(num, den, seconds: float, seed: int, noise: float = 1e-3):
    """Force from python-control's continuous response to a chirp indentation, plus noise."""
    signal = chirp(0.01, 0.2, 10.0, seconds, 1000.0)
    indentation = 0.02 - signal.values
    force = ct.forced_response(ct.tf(list(num), list(den)), signal.times_s, indentation).outputs
    rng = np.random.default_rng(seed)
    return indentation, force + noise * rng.standard_normal(force.size)


def test_standard_errors_are_calibrated() -> None:
    """Over independent noise draws the errors scatter as the reported standard errors say."""
    u, clean = _control_membrane_data(P_FN_NUM, P_FN_DEN, 8.0, seed=0, noise=0.0)
    true = np.array(P_FN_NUM + P_FN_DEN[1:])
    z = []
    for seed in range(10):
        y = clean + 1e-3 * np.random.default_rng(seed).standard_normal(clean.size)
        result = fit(parse_order("membrane", None), TS, u, y)
        got = np.array(result.numerator + result.denominator[1:])
        se = np.array(result.numerator_stderr + result.denominator_stderr[1:])
        z.append((got - true) / se)
    z_scores = np.array(z)
    assert np.all(np.abs(z_scores) < 4.0)
    assert 0.6 < np.std(z_scores) < 1.5
    assert abs(np.mean(z_scores)) < 0.6


def test_detrend_removes_a_sensor_drift() -> None:
    u, y = _control_membrane_data(P_FN_NUM, P_FN_DEN, 8.0, seed=5)
    t = np.linspace(0.0, 1.0, y.size)
    drifting = y + 0.004 * t - 0.006 * t**2  # a slow force-sensor drift of a few mN
    structure = parse_order("membrane", None)
    plain = fit(structure, TS, u, drifting)
    assert not plain.quality.residual_white and plain.warnings
    detrended = fit(replace(structure, drift=2), TS, u, drifting)
    assert_recovered(detrended, P_FN_NUM, P_FN_DEN)
    assert detrended.quality.residual_white
    assert "quadratic output drift removed" in config_fragment(detrended)


def test_higher_membrane_order() -> None:
    num = np.polymul(P_FN_NUM, [1.0, 10.0])
    den = np.polymul(P_FN_DEN, [1.0, 15.0])
    u, y = _control_membrane_data(num, den, 10.0, seed=3, noise=2e-4)
    result = fit(Structure("membrane", 2, 3), TS, u, y)
    np.testing.assert_allclose(np.sort_complex(result.poles), np.sort_complex(np.roots(den)), 0.05)
    np.testing.assert_allclose(np.sort(result.zeros.real), np.sort(np.roots(num).real), 0.05)
    assert config_fragment(result).count("nominal_") == 2


def _stage_chirp(seconds: float = 10.0):
    return chirp(2.0, 1.0, 200.0, seconds, 1000.0)


def test_stage_recovers_gain_and_pole_from_the_stage_model() -> None:
    config = load_config(preset="paper")  # friction is switched off by stage_open_loop_log
    signal = _stage_chirp()
    log = stage_open_loop_log(config, signal.times_s, signal.values)
    column = RECORD_COLUMNS.index
    result = fit(parse_order("stage", None), TS, log[:, column("u_v")], log[:, column("x_mm")])
    params = result.parameters
    for name, true in (("gain_mm_per_v_s2", 2000.0), ("pole_rad_s", 500.0)):
        value, se = params[name]
        assert value == pytest.approx(true, rel=0.05)
        assert abs(value - true) <= 3.0 * se, (name, value, se)
    assert result.numerator == pytest.approx((params["gain_mm_per_v_s2"][0],))
    assert result.denominator[-1] == 0.0 and result.denominator_stderr[-1] == 0.0
    # the encoder's 0.1 um quantisation, uniform: 0.1/sqrt(12) um
    assert result.quality.residual_rms == pytest.approx(1e-4 / np.sqrt(12), rel=0.1)
    fragment = config_fragment(result)
    assert "[stage]" in fragment and "viscous_v_s_per_mm = 0.0" in fragment


def test_stage_against_python_control_reference() -> None:
    """Data from python-control's ZOH model of a different stage, quantised like an encoder."""
    gain, pole = 1500.0, 300.0
    signal = _stage_chirp()
    model = ct.sample_system(ct.tf([gain], [1.0, pole, 0.0]), TS, method="zoh")
    x = ct.forced_response(model, inputs=signal.values).outputs + 0.3
    x = 1e-4 * np.floor(x / 1e-4 + 0.5)
    result = fit(parse_order("stage", None), TS, signal.values, x)
    assert result.parameters["gain_mm_per_v_s2"][0] == pytest.approx(gain, rel=1e-3)
    assert result.parameters["pole_rad_s"][0] == pytest.approx(pole, rel=1e-3)


def test_stage_order_two_recovers_an_extra_pole() -> None:
    gain, pole, extra = 2000.0 * 900.0, 500.0, 900.0
    signal = chirp(2.0, 1.0, 300.0, 10.0, 1000.0)
    den = np.polymul([1.0, pole, 0.0], [1.0, extra])
    model = ct.sample_system(ct.tf([gain], den), TS, method="zoh")
    x = ct.forced_response(model, inputs=signal.values).outputs
    result = fit(parse_order("stage", "2"), TS, signal.values, x)
    poles = np.sort(result.poles.real)
    np.testing.assert_allclose(poles, [-extra, -pole, 0.0], rtol=0.02, atol=1e-6)
    assert not result.has_config_fragment
    with pytest.raises(UserError, match="order 1"):
        config_fragment(result)


# --------------------------------------------------------------------------------------------
# refusals


@pytest.mark.parametrize(
    ("model", "text", "fragment"),
    [
        ("membrane", str(MAX_STATES + 1), f"exceeds the limit of {MAX_STATES} states"),
        ("membrane", "2/2", "strictly proper"),
        ("membrane", "0/2", "relative degree 1"),
        ("membrane", "x", "not an order"),
        ("stage", "0", "at least 1 pole"),
        ("stage", str(MAX_STATES), f"above the limit of {MAX_STATES}"),
        ("stage", "1/2", "one number P"),
        ("bogus", None, "unknown model"),
    ],
)
def test_bad_orders(model: str, text: str | None, fragment: str) -> None:
    with pytest.raises(UserError, match=fragment):
        parse_order(model, text)


def test_state_limit_follows_the_packed_layout() -> None:
    assert MAX_STATES == MAX_ORDER - 1
    parse_order("membrane", str(MAX_STATES))


def test_single_tone_cannot_support_the_membrane() -> None:
    t = np.arange(20000) * TS
    u = 0.02 + 0.01 * np.sin(2 * np.pi * 0.5 * t)
    y = ct.forced_response(ct.tf(list(P_FN_NUM), list(P_FN_DEN)), t, u).outputs
    with pytest.raises(UserError, match=r"about 1 distinct frequency.*needs at least 2"):
        fit(parse_order("membrane", None), TS, u, y)


def test_too_short_a_record() -> None:
    u = np.sin(np.arange(100))
    with pytest.raises(UserError, match=r"100 usable samples .* needs at least 350 samples"):
        fit(parse_order("membrane", None), TS, u, u)


@pytest.mark.parametrize(
    ("num", "den", "fragment"),
    [
        ((-24.27, 35.87), P_FN_DEN, "non-minimum phase"),
        (P_FN_NUM, (1.0, -0.3, 19.0), "unstable"),
        ((-24.27, -35.87), P_FN_DEN, "DC stiffness"),
    ],
)
def test_degenerate_membranes_are_refused(num, den, fragment: str) -> None:
    u, y = _control_membrane_data(num, den, 6.0, seed=0, noise=1e-4)
    with pytest.raises(UserError, match=fragment):
        fit(parse_order("membrane", None), TS, u, y)


def _write_log(path: Path, columns: dict[str, np.ndarray]) -> Path:
    names = list(columns)
    write_timeseries(path, names, np.column_stack([columns[n] for n in names]))
    return path


def _membrane_columns(n: int = 2000) -> dict[str, np.ndarray]:
    t = np.arange(n) * TS
    return {
        "t_s": t,
        "x_mm": np.full(n, 0.02),
        "d_mm": 0.005 * np.sin(2 * np.pi * 3 * t),
        "force_measured_n": np.full(n, 0.04),
        "contact": np.ones(n),
    }


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (
            lambda c: c.pop("d_mm"),
            "missing column 'd_mm'; the membrane fit needs the columns "
            + ", ".join(MEMBRANE_COLUMNS),
        ),
        (
            lambda c: c["t_s"].__setitem__(50, c["t_s"][49]),
            "line 52: t_s = 0.049 does not increase",
        ),
        (
            lambda c: c["t_s"].__setitem__(slice(100, None), c["t_s"][100:] + 0.0005),
            "differs from the median step 0.001 s by more than 1 %",
        ),
        (
            lambda c: c["force_measured_n"].__setitem__(7, np.nan),
            "line 9: force_measured_n = nan is not finite",
        ),
        (
            lambda c: c["contact"].__setitem__(slice(500, 600), 0.0),
            "contact is lost in 100 of 2000 samples",
        ),
    ],
)
def test_bad_logs(tmp_path: Path, edit, fragment: str) -> None:
    columns = _membrane_columns()
    edit(columns)
    path = _write_log(tmp_path / "log.csv", columns)
    with pytest.raises(UserError) as info:
        identify_file(path, "membrane")
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


def test_contact_loss_names_the_longest_stretch(tmp_path: Path) -> None:
    columns = _membrane_columns()
    columns["contact"][1200:1300] = 0.0
    path = _write_log(tmp_path / "log.parquet", columns)
    with pytest.raises(UserError, match=r"row 1201.*longest stretch in contact is 0-1.199 s"):
        identify_file(path, "membrane")


def test_not_a_number_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("t_s,u_v,x_mm\n0,0,0\n0.001,abc,0\n")
    with pytest.raises(UserError, match=r"line 3: u_v = 'abc' is not a number"):
        identify_file(path, "stage")
