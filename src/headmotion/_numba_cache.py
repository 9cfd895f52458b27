"""Where numba caches headmotion's compiled kernels, keyed by the package source.

numba invalidates a cached function only when the file that defines it changes. The simulation
kernel inlines blocks from many modules (``plant/``, ``control/``), so an edit to, say, the
friction compensation would leave a stale kernel in the default cache. Keying the cache
directory by a hash of every source file of the package makes any change recompile, and a
second run of an unchanged package reuse the cache.

The directory is ``$HEADMOTION_CACHE_DIR`` (or ``$NUMBA_CACHE_DIR``, or
``$XDG_CACHE_HOME/headmotion``, or ``~/.cache/headmotion``) / ``numba-<hash>``; older hash
directories beyond the newest few are removed.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

KEEP = 4
"""How many source versions keep their compiled kernels."""


def source_digest(root: Path) -> str:
    """A short hash of every ``.py`` file under ``root`` (names and contents)."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_base() -> Path:
    """The directory under which the versioned caches live."""
    for variable in ("HEADMOTION_CACHE_DIR", "NUMBA_CACHE_DIR"):
        if os.environ.get(variable):
            return Path(os.environ[variable])
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "headmotion"


def configure() -> Path | None:
    """Point numba's cache at the directory for this source version (before any ``@njit``).

    Returns the directory, or ``None`` when it cannot be created (numba then uses its own
    default locations).
    """
    directory = cache_base() / f"numba-{source_digest(Path(__file__).parent)}"
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / ".writable"
        probe.touch()
    except OSError:
        return None
    if "numba" in sys.modules:
        sys.modules["numba"].config.CACHE_DIR = str(directory)
    else:
        # numba reads it when first imported (importing it here would cost 0.4 s at start);
        # the base goes to the environment too, so that subprocesses find the same directory
        os.environ["NUMBA_CACHE_DIR"] = str(directory)
        os.environ["HEADMOTION_CACHE_DIR"] = str(directory.parent)
    _prune(directory)
    return directory


def _prune(current: Path) -> None:
    try:
        versions = sorted(
            (p for p in current.parent.glob("numba-*") if p.is_dir() and p != current),
            key=lambda p: p.stat().st_mtime,
            reverse=True,
        )
    except OSError:
        return
    for stale in versions[KEEP - 1 :]:
        shutil.rmtree(stale, ignore_errors=True)
