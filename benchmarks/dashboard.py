"""How fast the dashboard's Tune tab answers a change, through a browser, measured in one run.

Measured:

1. ``headmotion dashboard`` in its own process on 127.0.0.1, Debian's Chromium headless
   through Playwright on its Tune tab: for each of ``--changes`` changes (cycling through
   K_pf, K_if, K_df, f_n, q and the mode, each to a new value), the time from the keystroke
   that commits the value (Enter, or the choice of a mode) to the page showing the new margins
   *and* the new |F/D|, Q/G_m and time-response data, plus one animation frame so that they are
   drawn. That is what a user waits for: the browser's event, the websocket, the server's
   debounce of :data:`headmotion.dashboard.app.COALESCE_MS`, the analysis and the simulation,
   the patch back and the redraw. Median and p90, over all changes and per kind of change.
2. The baseline in the same run: the plain compute of the same inputs without a browser or a
   server, :meth:`headmotion.dashboard.tune.Tuner.evaluate` (validation, the loop analysis of
   :mod:`headmotion.analysis` and the compiled simulation), median and p90, and its split into
   analysis and simulation. Then the ratio browser / plain compute of the medians and the p90s:
   how much the web stack adds to the computation itself.

Target (issue 11): the Tune tab answers a change within 1 s on this 2-core machine, read here
as the p90 of (1). The machine is shared: the script prints the load average before and after;
read the ratios, not one run's numbers. The exit status is 0 when the numbers were measured,
PASS or FAIL, and 1 when they could not be (no Chromium, the dashboard did not start).

Usage::

    python benchmarks/dashboard.py [--changes 30] [--json]
    python benchmarks/dashboard.py --quick     # 6 changes: a smoke test of about 15 s
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from headmotion.dashboard.browser import CHROMIUM, launch_chromium

TARGET_S = 1.0
START_TIMEOUT_S = 180.0  # the first start may compile the simulator
UPDATE_TIMEOUT_MS = 30_000
KINDS = ("kp", "ki", "kd", "fn", "q", "mode")
"""The changes, in turn: the four PIDF knobs but T_f, the Q-filter, the mode."""
MODES = ("force", "force+dob3", "force+kf", "force+dob")


def change_values(count: int, defaults: dict[str, float]) -> list[tuple[str, str]]:
    """``count`` changes ``(kind, value)``, cycling through :data:`KINDS`, each a new value
    close to the default (so every change is a new computation, never a cached one)."""
    changes: list[tuple[str, str]] = []
    for index in range(count):
        kind = KINDS[index % len(KINDS)]
        turn = index // len(KINDS) + 1
        if kind == "mode":
            changes.append((kind, MODES[(turn - 1) % len(MODES)]))
        else:
            factor = 1.0 + 0.02 * turn * (1 if turn % 2 else -1)
            changes.append((kind, f"{defaults[kind] * factor:.6g}"))
    return changes


def percentiles(values: list[float]) -> dict[str, float]:
    """Median and p90, s."""
    array = np.asarray(values, dtype=float)
    return {"p50": float(np.percentile(array, 50)), "p90": float(np.percentile(array, 90))}


class Dashboard:
    """``headmotion dashboard --port 0 --no-show`` and the URL it printed."""

    def __init__(self) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "headmotion", "dashboard", "--port", "0", "--no-show"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.url: str | None = None
        self.stderr: list[str] = []
        threading.Thread(target=self._read_stderr, daemon=True).start()
        ready = threading.Event()

        def read_stdout() -> None:
            assert self.process.stdout is not None
            for line in self.process.stdout:
                if line.startswith("{") and self.url is None:
                    self.url = str(json.loads(line)["url"])
                    ready.set()

        threading.Thread(target=read_stdout, daemon=True).start()
        give_up = time.monotonic() + START_TIMEOUT_S
        while not ready.wait(0.1):
            if self.process.poll() is not None or time.monotonic() > give_up:
                self.stop()
                raise RuntimeError(f"the dashboard did not start: {''.join(self.stderr)[-1500:]}")

    def _read_stderr(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.stderr.append(line)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


DRAWN = """() => new Promise(resolve => requestAnimationFrame(() => resolve(true)))"""
SOURCES = """() => {
  const doc = window.Bokeh.documents[0];
  return ['hm-fd-source', 'hm-bode-source', 'hm-time-source'].map(
    name => doc.get_model_by_name(name).data);
}"""


def browser_changes(url: str, changes: list[tuple[str, str]]) -> list[dict[str, Any]]:
    """Apply ``changes`` on the Tune tab; the seconds each took to show (see the notes)."""
    from playwright.sync_api import sync_playwright

    measured: list[dict[str, Any]] = []
    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.set_default_timeout(UPDATE_TIMEOUT_MS)
            page.goto(url)
            page.wait_for_selector(".hm-margins-table[data-revision='1']", state="attached")
            page.evaluate(DRAWN)
            revision = 1
            for kind, value in changes:
                before = page.locator(".hm-margins-table").inner_text()
                if kind == "mode":
                    select = page.locator(".hm-mode select")
                    started = time.perf_counter()
                    select.select_option(value)
                else:
                    field = page.locator(f".hm-{kind} input").first
                    field.fill(value)
                    started = time.perf_counter()
                    field.press("Enter")
                revision += 1
                page.wait_for_selector(
                    f".hm-margins-table[data-revision='{revision}']", state="attached"
                )
                page.evaluate(DRAWN)
                elapsed = time.perf_counter() - started
                after = page.locator(".hm-margins-table").inner_text()
                if after == before and kind != "kd":
                    raise RuntimeError(f"{kind} = {value}: the margins did not change")
                if page.locator(".hm-error").is_visible():
                    raise RuntimeError(f"{kind} = {value}: refused by the page")
                measured.append({"kind": kind, "value": value, "seconds": elapsed})
            page.evaluate(SOURCES)  # the data are in the page (raises if a source is missing)
        finally:
            browser.close()
    return measured


def plain_compute(changes: list[tuple[str, str]], repeats: int = 1) -> dict[str, list[float]]:
    """The same inputs through :meth:`Tuner.evaluate` in this process, s per change."""
    from headmotion.dashboard.tune import TuneInputs, Tuner

    tuner = Tuner()
    base = tuner.defaults()
    tuner.evaluate(base)  # loads the compiled kernel
    values, mode = dict(base.values), base.mode
    times: dict[str, list[float]] = {"total": [], "analysis": [], "simulation": []}
    for _ in range(repeats):
        values, mode = dict(base.values), base.mode
        for kind, value in changes:
            if kind == "mode":
                mode = value
            else:
                values[kind] = float(value)
            started = time.perf_counter()
            result = tuner.evaluate(TuneInputs(values, mode, base.case))
            times["total"].append(time.perf_counter() - started)
            times["analysis"].append(result.compute_s["analysis"])
            times["simulation"].append(result.compute_s["simulation"])
    return times


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Run (1) and (2) and return every number."""
    from headmotion.dashboard.tune import Tuner

    if not CHROMIUM.exists():
        raise RuntimeError(f"{CHROMIUM} is missing: apt-get install chromium")
    load_before = os.getloadavg()
    defaults = {k: float(v or 0.0) for k, v in Tuner().defaults().values.items()}
    changes = change_values(args.changes, defaults)
    compute = plain_compute(changes)
    dashboard = Dashboard()
    try:
        assert dashboard.url is not None
        measured = browser_changes(dashboard.url, changes)
    finally:
        dashboard.stop()
    seconds = [m["seconds"] for m in measured]
    browser = percentiles(seconds)
    plain = percentiles(compute["total"])
    per_kind = {
        kind: percentiles([m["seconds"] for m in measured if m["kind"] == kind])
        for kind in KINDS
        if any(m["kind"] == kind for m in measured)
    }
    return {
        "changes": len(measured),
        "browser_s": browser,
        "browser_max_s": max(seconds),
        "browser_per_kind_s": per_kind,
        "compute_s": plain,
        "compute_analysis_s": percentiles(compute["analysis"]),
        "compute_simulation_s": percentiles(compute["simulation"]),
        "ratio_browser_over_compute": {
            "p50": browser["p50"] / plain["p50"],
            "p90": browser["p90"] / plain["p90"],
        },
        "target_s": TARGET_S,
        "pass": browser["p90"] <= TARGET_S,
        "cpus": os.cpu_count(),
        "load_average_1min": [load_before[0], os.getloadavg()[0]],
    }


def report(results: dict[str, Any]) -> str:
    """The human-readable summary."""
    ms = 1000.0
    b, c = results["browser_s"], results["compute_s"]
    lines = [
        f"Tune tab, {results['changes']} changes through headless Chromium "
        f"({results['cpus']} CPUs, 1-min load average {results['load_average_1min'][0]:.2f} "
        f"before, {results['load_average_1min'][1]:.2f} after)",
        f"  change -> drawn:   median {b['p50'] * ms:.0f} ms, p90 {b['p90'] * ms:.0f} ms, "
        f"max {results['browser_max_s'] * ms:.0f} ms",
        "  per change:        "
        + ", ".join(
            f"{kind} {v['p50'] * ms:.0f}/{v['p90'] * ms:.0f}"
            for kind, v in results["browser_per_kind_s"].items()
        )
        + " ms (median/p90)",
        f"  plain compute:     median {c['p50'] * ms:.1f} ms, p90 {c['p90'] * ms:.1f} ms "
        f"(analysis {results['compute_analysis_s']['p50'] * ms:.1f} ms, simulation "
        f"{results['compute_simulation_s']['p50'] * ms:.1f} ms, medians)",
        f"  browser / compute: {results['ratio_browser_over_compute']['p50']:.1f}x at the median,"
        f" {results['ratio_browser_over_compute']['p90']:.1f}x at p90",
        f"{'PASS' if results['pass'] else 'FAIL'}: p90 {b['p90'] * ms:.0f} ms "
        f"(target <= {results['target_s'] * ms:.0f} ms)",
    ]
    return "\n".join(lines)


def positive_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a whole number of at least 1")
    return value


def main(argv: list[str] | None = None) -> int:
    """Measure and print; 0 when measured (PASS or FAIL), 1 when not."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--changes", type=positive_count, default=30, help="changes to time (default 30)"
    )
    parser.add_argument("--quick", action="store_true", help="6 changes: a smoke test")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    args = parser.parse_args(argv)
    if args.quick:
        args.changes = len(KINDS)
    try:
        results = measure(args)
    except RuntimeError as exc:
        print(f"benchmarks/dashboard.py: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(results, indent=2) if args.json else report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
