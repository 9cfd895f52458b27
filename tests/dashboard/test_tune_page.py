"""The Tune tab in headless Chromium: a change updates the margins and the plots; invalid
inputs are shown and change nothing; Export gives a file ``headmotion simulate`` accepts.

The numbers shown are checked against independent python-control loops (tests/reference.py)
and ``headmotion.analysis`` called directly; nothing is timed (benchmarks/dashboard.py measures how fast the page answers).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import control as ct
import numpy as np
import pytest

from headmotion.analysis.design import design_summary
from headmotion.config import load_config
from tests.cli.test_paper import run as run_cli
from tests.dashboard.conftest import UPDATE_TIMEOUT_MS, open_tab
from tests.dashboard.test_tune_model import disturbance_to_force_reference
from tests.reference import independent_blocks, loop_opened_at_reference

FD_VALUE = """([mode, index]) => {
  const source = window.Bokeh.documents[0].get_model_by_name('hm-fd-source');
  return source.data[mode][index];
}"""
LAST_TIME = """() => {
  const t = window.Bokeh.documents[0].get_model_by_name('hm-time-source').data.t;
  return t[t.length - 1];
}"""
TIME_LENGTH = (
    """() => window.Bokeh.documents[0].get_model_by_name('hm-time-source').data.t.length"""
)


def revision(page: Any) -> int:
    return int(page.locator(".hm-margins-table").get_attribute("data-revision"))


def set_value(page: Any, name: str, text: str) -> None:
    field = page.locator(f".hm-{name} input").first
    field.fill(text)
    field.press("Enter")


def wait_revision(page: Any, number: int) -> None:
    page.wait_for_selector(
        f".hm-margins-table[data-revision='{number}']", state="attached", timeout=UPDATE_TIMEOUT_MS
    )


def margins(page: Any) -> dict[str, str]:
    text = page.locator(".hm-margins-table").inner_text()
    return dict(line.split("\t", 1) for line in text.splitlines() if "\t" in line)


def error_text(page: Any) -> str:
    page.wait_for_selector(".hm-error", state="visible", timeout=UPDATE_TIMEOUT_MS)
    return str(page.locator(".hm-error div").first.inner_text())


def test_a_gain_change_updates_the_margins_and_the_plots(page, artifacts: Path) -> None:
    open_tab(page, "Tune")
    before = margins(page)
    force_dob_before = page.evaluate(FD_VALUE, ["force+dob", 150])
    assert page.evaluate(TIME_LENGTH) > 100  # the time response is drawn
    page.screenshot(path=artifacts / "dashboard-tune.png", full_page=True)
    start = revision(page)
    set_value(page, "kp", "1.2")
    wait_revision(page, start + 1)
    after = margins(page)
    force_dob_after = page.evaluate(FD_VALUE, ["force+dob", 150])
    # the outer loop's crossover moved, to that of an independent python-control loop with
    # K_pf = 1.2 (and to what headmotion design says)
    config = load_config(overrides={"force_controller": {"kp_mm_per_n": 1.2}})
    blocks = independent_blocks(config)
    _, pm, _, _, wgc, _ = ct.stability_margins(loop_opened_at_reference(blocks, True))
    assert after["Outer loop, force+dob"] != before["Outer loop, force+dob"]
    shown = after["Outer loop, force+dob"]
    assert f"crossover {wgc / (2 * math.pi):.2f} Hz, PM {pm:.1f}°" in shown
    expected = design_summary(config)["outer_loop"]["force+dob"]
    assert f"crossover {expected['crossover_hz']:.2f} Hz" in shown
    assert force_dob_after != force_dob_before  # |F/D| was redrawn
    frequency = page.evaluate(FD_VALUE, ["f", 150])
    reference = disturbance_to_force_reference(blocks, True)(2j * math.pi * frequency)
    assert force_dob_after == pytest.approx(abs(complex(np.ravel(reference)[0])), rel=1e-6)
    assert after["Inner loop C_m P_m"] == before["Inner loop C_m P_m"]  # untouched by K_pf
    page.screenshot(path=artifacts / "dashboard-tune-changed.png", full_page=True)
    # the Q-filter: Remark 2 fails with f_n above f_gmc, and the page says so
    set_value(page, "fn", "30")
    wait_revision(page, start + 2)
    remark2 = margins(page)["Remark 2"]
    assert "FAIL" in remark2
    assert page.locator(".hm-margins-table .hm-fail").count() >= 1
    # another head motion: the time response is simulated again, over 30 s
    page.locator(".hm-case select").select_option("physio:startle")
    wait_revision(page, start + 3)
    assert "30 s of physio:startle" in margins(page)["Time response"]
    assert page.evaluate(LAST_TIME) == pytest.approx(30.0, abs=0.1)


def test_invalid_inputs_are_shown_and_change_nothing(page, artifacts: Path) -> None:
    open_tab(page, "Tune")
    start = revision(page)
    shown = page.evaluate(FD_VALUE, ["force", 100])
    cases = [
        (
            "kp",
            "-0.5",
            "force_controller.kp_mm_per_n = -0.5: Input should be greater than or equal to 0",
        ),
        ("fn", "500", "must be below the Nyquist frequency 500 Hz"),
        ("fn", "750", "must be below the Nyquist frequency 500 Hz"),
        ("ki", "0", "needs integral action"),
    ]
    for name, text, message in cases:
        good = page.locator(f".hm-{name} input").first.input_value()
        set_value(page, name, text)
        assert message in error_text(page)
        assert page.locator(".hm-export button").first.is_disabled()  # nothing to export
        if name == "kp":
            page.screenshot(path=artifacts / "dashboard-invalid.png", full_page=False)
        assert revision(page) == start  # nothing was recomputed or redrawn
        assert page.evaluate(FD_VALUE, ["force", 100]) == shown
        set_value(page, name, good)
        start += 1
        wait_revision(page, start)
        page.wait_for_selector(".hm-error", state="hidden", timeout=UPDATE_TIMEOUT_MS)
        assert not page.locator(".hm-export button").first.is_disabled()


def test_export_round_trips_through_the_cli(page, tmp_path: Path, capsys) -> None:
    open_tab(page, "Tune")
    start = revision(page)
    set_value(page, "ki", "9.5")
    wait_revision(page, start + 1)
    set_value(page, "q", "0.9")
    wait_revision(page, start + 2)
    page.locator(".hm-mode select").select_option("force")
    wait_revision(page, start + 3)
    with page.expect_download() as download:
        page.locator(".hm-export button").first.click()
    exported = tmp_path / download.value.suggested_filename
    download.value.save_as(exported)
    assert exported.name == "tuned.toml"
    text = exported.read_text()
    assert "mode force," in text  # the comment says what was looked at
    config = load_config(path=exported)
    assert config.force_controller.ki_mm_per_n_s == 9.5
    assert config.dob.quality_factor == 0.9
    assert config.force_controller.kp_mm_per_n == 0.58  # unchanged keys stay the preset's
    assert config == load_config(
        overrides={"force_controller": {"ki_mm_per_n_s": 9.5}, "dob": {"quality_factor": 0.9}}
    )
    # the CLI takes it: headmotion simulate --config tuned.toml
    argv = ["simulate", "--config", str(exported), "--mode", "force+dob"]
    code, out, err = run_cli(
        [*argv, "--head-motion", "sine:0.1:1", "--duration", "2", "--json"], capsys
    )
    assert code == 0, err
    assert json.loads(out)["mode"] == "force+dob"
