"""Headless Chromium for the dashboard's browser tests and its benchmark.

Debian's Chromium (``/usr/bin/chromium``, or ``$HEADMOTION_CHROMIUM``) driven by Playwright,
which never downloads a browser of its own here.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

CHROMIUM = Path(os.environ.get("HEADMOTION_CHROMIUM", "/usr/bin/chromium"))

CHROMIUM_ARGS = (
    "--no-sandbox",  # root in a container has no user namespace for the sandbox
    "--disable-gpu",
    # a closed network refuses Chromium's own background connections, many at a time
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def launch_chromium(playwright: Any) -> Any:
    """A headless :data:`CHROMIUM` from a started ``sync_playwright()``."""
    return playwright.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=list(CHROMIUM_ARGS)
    )
