"""``headmotion excite``, ``stage-run`` and ``identify``: the worked examples end to end, and one
line with exit code 2 for every bad input."""

from __future__ import annotations

import json
import re
from pathlib import Path

import control as ct
import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.experiments.excitation import chirp
from headmotion.io import write_timeseries
from headmotion.sim.kernel import RECORD_COLUMNS
from tests.cli.test_paper import assert_user_error, run

P_FN = {"numerator": [24.27, 35.87], "denominator": [1.0, 7.683, 19.0]}


def assert_within(value: float, stderr: float, true: float) -> None:
    assert value == pytest.approx(true, rel=0.05)
    assert abs(value - true) <= 3.0 * stderr, (value, stderr, true)


def test_membrane_worked_example(tmp_path: Path, capsys) -> None:
    """excite -> simulate (mode none, true membrane = P_fn) -> identify -> reuse the fragment."""
    twin = tmp_path / "twin.toml"
    twin.write_text("[membrane]\nstiffness_ratio = 1.0\n")
    head = tmp_path / "chirp.csv"
    log = tmp_path / "log.parquet"
    out = tmp_path / "ident"
    code, text, err = run(
        ["excite", "--amplitude", "0.008", "--duration", "30", "--out", str(head), "--json"],
        capsys,
    )
    assert code == 0, err
    summary = json.loads(text)
    assert summary["warnings"] == [] and summary["min_force_n"] > 0.01
    code, _, err = run(
        [
            "simulate",
            "--config",
            str(twin),
            "--mode",
            "none",
            "--head-motion",
            str(head),
            "--out",
            str(log),
            "--json",
        ],
        capsys,
    )
    assert code == 0, err
    code, text, err = run(
        ["identify", "--data", str(log), "--model", "membrane", "--out", str(out), "--json"], capsys
    )
    assert code == 0, err
    result = json.loads(text)
    assert result["model"] == "membrane" and result["order"] == "1/2"
    for key in ("numerator", "denominator"):
        for value, stderr, true in zip(
            result[key], result[f"{key}_stderr"], P_FN[key], strict=True
        ):
            if stderr == 0.0:
                assert value == true == 1.0
            else:
                assert_within(value, stderr, true)
    assert result["fit"]["residual_white"] and result["warnings"] == []
    fragment = out / "identified-membrane.toml"
    assert sorted(result["files"]) == sorted([str(fragment), str(out / "identified-membrane.png")])
    assert (out / "identified-membrane.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))
    config = load_config(path=fragment)
    assert config.membrane.nominal_numerator == pytest.approx(result["numerator"], rel=1e-6)
    assert config.membrane.stiffness_ratio == 1.0
    code, _, err = run(
        [
            "simulate",
            "--config",
            str(fragment),
            "--mode",
            "force+dob",
            "--head-motion",
            "sine:0.1:1",
            "--duration",
            "1",
            "--json",
        ],
        capsys,
    )
    assert code == 0, err


def test_stage_worked_example(tmp_path: Path, capsys) -> None:
    """excite --target stage -> stage-run -> identify --model stage, with a validation log."""
    files = {name: tmp_path / f"{name}.csv" for name in ("cmd", "log", "cmd2", "log2")}
    code, _, err = run(
        [
            "excite",
            "--target",
            "stage",
            "--amplitude",
            "2",
            "--duration",
            "10",
            "--out",
            str(files["cmd"]),
        ],
        capsys,
    )
    assert code == 0, err
    code, _, err = run(
        [
            "excite",
            "--target",
            "stage",
            "--kind",
            "multisine",
            "--amplitude",
            "2",
            "--duration",
            "5",
            "--out",
            str(files["cmd2"]),
        ],
        capsys,
    )
    assert code == 0, err
    for command, log in (("cmd", "log"), ("cmd2", "log2")):
        code, _, err = run(
            ["stage-run", "--command", str(files[command]), "--out", str(files[log])], capsys
        )
        assert code == 0, err
    out = tmp_path / "ident"
    code, text, err = run(
        [
            "identify",
            "--data",
            str(files["log"]),
            "--model",
            "stage",
            "--out",
            str(out),
            "--validate",
            str(files["log2"]),
        ],
        capsys,
    )
    assert code == 0, err
    assert "gain_mm_per_v_s2" in text and "pole_rad_s" in text
    assert "on the validation data" in text
    config = load_config(path=out / "identified-stage.toml")
    fragment = (out / "identified-stage.toml").read_text()
    assert "± " in fragment and "validation data" in fragment
    assert config.stage.gain_mm_per_v_s2 == pytest.approx(2000.0, rel=0.05)
    assert config.stage.pole_rad_s == pytest.approx(500.0, rel=0.05)

    for name, true in (("gain_mm_per_v_s2", 2000.0), ("pole_rad_s", 500.0)):
        match = re.search(rf"# {name} = (\S+) ± (\S+) \(standard error\)", fragment)
        assert match, fragment
        assert_within(float(match[1]), float(match[2]), true)


# --------------------------------------------------------------------------------------------
# bad input


def membrane_log(
    path: Path, num=P_FN["numerator"], den=P_FN["denominator"], n: int = 6001, edit=None
) -> Path:
    """A log in the simulate format: P_f's response to a chirp head motion, 1 mN noise."""
    seconds = (n - 1) / 1000.0
    signal = chirp(0.008, max(0.2, 1.0 / seconds), 10.0, seconds, 1000.0)
    t = signal.times_s
    x = np.full(t.size, 0.0212)
    d = signal.values
    force = ct.forced_response(ct.tf(num, den), t, x - d).outputs
    force = force + 1e-3 * np.random.default_rng(0).standard_normal(t.size)
    data = np.zeros((t.size, len(RECORD_COLUMNS)))
    column = RECORD_COLUMNS.index
    data[:, column("t_s")] = t
    data[:, column("x_mm")] = x
    data[:, column("d_mm")] = d
    data[:, column("force_measured_n")] = force
    data[:, column("force_true_n")] = force
    data[:, column("contact")] = 1.0
    columns = list(RECORD_COLUMNS)
    if edit is not None:
        columns, data = edit(columns, data)
    write_timeseries(path, columns, data)
    return path


def drop(name: str):
    def edit(columns, data):
        i = columns.index(name)
        return columns[:i] + columns[i + 1 :], np.delete(data, i, axis=1)

    return edit


def set_values(name: str, rows, value):
    def edit(columns, data):
        data[rows, columns.index(name)] = value
        return columns, data

    return edit


def shift_time(columns, data):
    data[3000:, 0] += 0.0004
    return columns, data


@pytest.mark.parametrize(
    ("edit", "n", "fragment"),
    [
        (
            drop("d_mm"),
            6001,
            "missing column 'd_mm'; the membrane fit needs the columns t_s, x_mm, d_mm, force_measured_n",
        ),
        (
            None,
            201,
            "201 usable samples (0.201 s); a membrane fit of order 1/2 needs at least 350 samples (0.35 s at 1000 Hz)",
        ),
        (shift_time, 6001, "line 3002: time step 0.0014 s"),
        (
            set_values("t_s", 10, 0.005),
            6001,
            "line 12: t_s = 0.005 does not increase (previous 0.009)",
        ),
        (set_values("x_mm", 40, np.inf), 6001, "line 42: x_mm = inf is not finite"),
        (
            set_values("contact", slice(2000, 2100), 0.0),
            6001,
            "contact is lost in 100 of 6001 samples",
        ),
    ],
)
def test_bad_membrane_logs(tmp_path: Path, capsys, edit, n: int, fragment: str) -> None:
    log = membrane_log(tmp_path / "log.csv", n=n, edit=edit)
    out = tmp_path / "never"
    assert_user_error(
        ["identify", "--data", str(log), "--model", "membrane", "--out", str(out)], capsys, fragment
    )
    assert not out.exists()


def test_degenerate_fit_is_refused(tmp_path: Path, capsys) -> None:
    log = membrane_log(tmp_path / "log.parquet", num=[-24.27, 35.87])
    out = tmp_path / "never"
    assert_user_error(
        ["identify", "--data", str(log), "--model", "membrane", "--out", str(out)],
        capsys,
        "non-minimum phase (zeros at 1.4",
    )
    assert not out.exists()


def test_contact_window_can_be_fitted(tmp_path: Path, capsys) -> None:
    log = membrane_log(tmp_path / "log.csv", edit=set_values("contact", slice(5500, 5600), 0.0))
    code, text, err = run(
        [
            "identify",
            "--data",
            str(log),
            "--model",
            "membrane",
            "--end",
            "5.4",
            "--out",
            str(tmp_path / "ident"),
            "--json",
        ],
        capsys,
    )
    assert code == 0, err
    assert json.loads(text)["window_s"] == pytest.approx([0.0, 5.4])


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--order", "6"], "denominator order 6 exceeds the limit of 5 states"),
        (["--order", "abc"], "--order 'abc': not an order"),
        (["--order", "0/2"], "must have relative degree 1"),
        (["--start", "-1"], "--start -1: must be a finite time >= 0 s"),
        (["--start", "3", "--end", "2"], "--end 2 must be after --start 3"),
        (["--start", "100"], "no samples between 100 and - s"),
    ],
)
def test_bad_identify_options(tmp_path: Path, capsys, extra: list[str], fragment: str) -> None:
    log = membrane_log(tmp_path / "log.csv")
    assert_user_error(
        [
            "identify",
            "--data",
            str(log),
            "--model",
            "membrane",
            "--out",
            str(tmp_path / "o"),
            *extra,
        ],
        capsys,
        fragment,
    )


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["identify", "--data", "log.csv", "--model", "motor"], "--model 'motor': unknown model"),
        (["identify", "--data", "log.txt", "--model", "stage"], "unknown extension '.txt'"),
        (
            ["identify", "--data", "missing.csv", "--model", "stage"],
            "data missing.csv: cannot read it",
        ),
        (["identify", "--data", "missing.csv"], "Missing option '--model'"),
        (
            ["identify", "--data", "x.csv", "--model", "stage", "--order", "5"],
            "above the limit of 5",
        ),
        (
            ["excite", "--amplitude", "0.05", "--out", "c.csv"],
            "--amplitude 0.05 mm: contact would be lost",
        ),
        (
            ["excite", "--amplitude", "0.005", "--out", "c.csv", "--f-max", "600"],
            "below the Nyquist frequency 500 Hz",
        ),
        (
            [
                "excite",
                "--amplitude",
                "0.005",
                "--out",
                "c.csv",
                "--kind",
                "multisine",
                "--duration",
                "25",
            ],
            "whole number of periods",
        ),
        (
            ["excite", "--amplitude", "0.005", "--out", "c.csv", "--kind", "noise"],
            "--kind 'noise': unknown kind",
        ),
        (
            ["excite", "--amplitude", "0.005", "--out", "c.csv", "--target", "knee"],
            "--target 'knee'",
        ),
        (["excite", "--amplitude", "0.005", "--out", "c.txt"], "--out c.txt: unknown extension"),
        (["excite", "--amplitude", "nope", "--out", "c.csv"], "Invalid value for '--amplitude'"),
        (
            ["excite", "--target", "stage", "--amplitude", "20", "--out", "c.csv"],
            "above stage.command_limit_v = 10 V",
        ),
        (
            ["stage-run", "--command", "missing.csv", "--out", "log.csv"],
            "command file missing.csv: cannot read it",
        ),
        (["stage-run", "--command", "c.csv", "--out", "log.txt"], "unknown extension '.txt'"),
    ],
)
def test_bad_arguments(tmp_path: Path, capsys, monkeypatch, argv: list[str], fragment: str) -> None:
    monkeypatch.chdir(tmp_path)
    Path("x.csv").write_text("t_s,u_v,x_mm\n0,0,0\n")
    assert_user_error(argv, capsys, fragment)
    assert not Path("c.csv").exists()


def test_stage_with_friction_needs_detrend(tmp_path: Path, capsys) -> None:
    """On a rig-like stage (friction on) --detrend removes the creep; the fit is then close."""
    command, log = tmp_path / "cmd.csv", tmp_path / "log.csv"
    code, _, err = run(
        [
            "excite",
            "--target",
            "stage",
            "--amplitude",
            "9",
            "--f-min",
            "5",
            "--duration",
            "10",
            "--out",
            str(command),
        ],
        capsys,
    )
    assert code == 0, err
    assert "warning" not in err  # 9 V is well above the breakaway friction
    code, _, err = run(
        ["stage-run", "--friction", "--command", str(command), "--out", str(log)], capsys
    )
    assert code == 0, err
    base = [
        "identify",
        "--data",
        str(log),
        "--model",
        "stage",
        "--out",
        str(tmp_path / "o"),
        "--json",
    ]
    code, text, err = run(base, capsys)
    assert code == 0, err
    plain = json.loads(text)
    assert "residual is correlated" in err and plain["fit"]["nrms_fit_pct"] < 50.0
    code, text, err = run([*base, "--detrend"], capsys)
    assert code == 0, err
    detrended = json.loads(text)
    assert detrended["detrend"] and detrended["fit"]["nrms_fit_pct"] > 99.0
    assert detrended["parameters"]["gain_mm_per_v_s2"]["value"] == pytest.approx(2000.0, rel=0.05)
    assert detrended["parameters"]["pole_rad_s"]["value"] == pytest.approx(500.0, rel=0.06)


def test_stage_run_refuses_to_hit_the_travel_limit(tmp_path: Path, capsys) -> None:
    command = tmp_path / "cmd.csv"
    command.write_text("time_s,command_v\n0,5\n2,5\n")
    log = tmp_path / "log.csv"
    assert_user_error(
        ["stage-run", "--command", str(command), "--out", str(log)], capsys, "travel limit"
    )
    assert not log.exists()
