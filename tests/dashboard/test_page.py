"""The page around the tabs (``headmotion.dashboard.app.page``), in headless Chromium: each tab's
page is as high as that tab's content, and a plain ``chromium --headless --screenshot`` gets a
page that is not blank and leaves no traceback in the server's terminal.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

from headmotion.dashboard.browser import CHROMIUM, CHROMIUM_ARGS
from tests.dashboard.conftest import UPDATE_TIMEOUT_MS, open_tab

CONTENT = """() => {
  // the lowest leaf element shown (shadow roots included) against the page's scroll height;
  // an inactive tab, hidden but laid out, is marked aria-hidden
  const hidden = (el) => {
    for (let at = el; at; at = at.getRootNode().host) {
      if (at.closest('[aria-hidden="true"]')) return true;
    }
    return false;
  };
  let bottom = 0;
  const visit = (root) => {
    for (const el of root.querySelectorAll('*')) {
      if (el.shadowRoot) visit(el.shadowRoot);
      if (el.children.length || (el.shadowRoot && el.shadowRoot.children.length)) continue;
      const box = el.getBoundingClientRect();
      if (box.height === 0 || box.width === 0 || hidden(el)) continue;
      if (getComputedStyle(el).visibility !== 'visible') continue;
      bottom = Math.max(bottom, box.bottom);
    }
  };
  visit(document);
  const images = [...document.querySelectorAll('*')].flatMap(
    el => el.shadowRoot ? [...el.shadowRoot.querySelectorAll('img')] : []);
  return {
    scroll: document.documentElement.scrollHeight,
    content: Math.ceil(bottom + window.scrollY),
    viewport: window.innerHeight,
    loading: images.filter(img => !img.complete).length,
  };
}"""
MARGIN_PX = 40
"""Below the lowest element: the layouts' padding and margins."""
SETTLE_POLLS = 100
"""Polls (100 ms apart) for the layout to stop changing, at most."""
TALL_ROWS = 300
"""Rows of the tall table the Results tab shows (it shows the first 200)."""


def settled(page: Any) -> dict[str, int]:
    """The page's heights once two polls in a row agree and every image has loaded."""
    previous = None
    for _ in range(SETTLE_POLLS):
        now = page.evaluate(CONTENT)
        if now == previous and now["loading"] == 0:
            return now
        previous = now
        page.wait_for_timeout(100)
    raise AssertionError(f"the layout did not settle: {previous}")


def test_each_tab_is_as_high_as_its_content(page, tmp_path: Path, artifacts: Path) -> None:
    # a tall Results entry first: Panel's tabs used to be as high as the tallest tab, each
    tall = tmp_path / "tall"
    tall.mkdir()
    rows = "".join(f"{i},{0.001 * i:.3f},nan\n" for i in range(TALL_ROWS))
    (tall / "summary.csv").write_text("run,t_s,kind\n" + rows)
    open_tab(page, "Results")
    root = page.locator(".hm-results-root input").first
    root.fill(str(tmp_path))
    root.press("Enter")
    page.locator(".hm-scan button").first.click()
    page.wait_for_selector(
        ".hm-results-content h4:text-is('summary.csv')", timeout=UPDATE_TIMEOUT_MS
    )
    heights: dict[str, dict[str, int]] = {}
    for name in ("Results", "Tune", "Monitor"):
        open_tab(page, name)
        heights[name] = settled(page)
        page.screenshot(path=artifacts / f"page-{name.lower()}.png", full_page=True)
    assert heights["Results"]["content"] > 3 * heights["Results"]["viewport"]  # it is tall
    for name, h in heights.items():
        fitted = max(h["content"], h["viewport"])
        assert fitted <= h["scroll"] <= fitted + MARGIN_PX, (name, heights)


def ink(png: Path) -> tuple[int, float]:
    """The colours of a PNG and the share of its pixels darker than light grey."""
    import matplotlib.image
    import numpy as np

    rgb = matplotlib.image.imread(png)[..., :3]
    colours = np.unique(rgb.reshape(-1, 3), axis=0).shape[0]
    return int(colours), float((rgb < 0.9).any(axis=-1).mean())


def test_a_plain_headless_screenshot_is_not_blank_and_leaves_no_traceback(
    dashboard, page, tmp_path: Path, artifacts: Path
) -> None:
    """``chromium --headless --screenshot URL`` shoots at the load event and quits, before
    the document comes over the websocket: it gets the page's header and the loading spinner,
    and the server, left while it is sending the document, stays quiet."""
    before = len(dashboard.stderr)
    for attempt in range(2):
        shot = tmp_path / f"plain-{attempt}.png"
        subprocess.run(
            [
                str(CHROMIUM),
                "--headless",
                *CHROMIUM_ARGS,
                "--window-size=1400,1000",
                f"--screenshot={shot}",
                dashboard.url,
            ],
            capture_output=True,
            timeout=120,
            check=True,
        )
        colours, share = ink(shot)
        assert colours > 8 and share > 0.001, (colours, share)  # a blank page is one colour
    shot.replace(artifacts / "page-plain-screenshot.png")
    # a page drawn after them: the server has handled the screenshots' connections by now
    page.reload()
    open_tab(page, "Tune")
    logged = "".join(dashboard.stderr[before:])
    assert "Traceback" not in logged and "ERROR" not in logged, logged
