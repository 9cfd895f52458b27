"""The compiled-kernel cache is keyed by the package source, so edits never reuse stale code."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numba
import pytest

from headmotion import _numba_cache
from headmotion.sim import kernel


def test_digest_changes_with_any_source_file(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    before = _numba_cache.source_digest(tmp_path)
    assert before == _numba_cache.source_digest(tmp_path)
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert _numba_cache.source_digest(tmp_path) != before


def test_kernel_cache_lives_in_the_versioned_directory() -> None:
    path = Path(kernel.run_scenario._cache._cache_path)
    assert path.parent.name.startswith("numba-")
    package = Path(_numba_cache.__file__).parent
    assert path.parent.name == f"numba-{_numba_cache.source_digest(package)}"


def test_configure_uses_the_environment_and_prunes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    previous = numba.config.CACHE_DIR
    for i in range(6):
        old = tmp_path / f"numba-old{i}"
        old.mkdir()
        os.utime(old, (time.time() - 1000 + i, time.time() - 1000 + i))
    monkeypatch.setenv("HEADMOTION_CACHE_DIR", str(tmp_path))
    try:
        directory = _numba_cache.configure()
        assert directory is not None and directory.parent == tmp_path
        assert numba.config.CACHE_DIR == str(directory)
        remaining = sorted(p.name for p in tmp_path.glob("numba-*"))
        assert len(remaining) == _numba_cache.KEEP
        assert "numba-old5" in remaining and "numba-old0" not in remaining
    finally:
        numba.config.CACHE_DIR = previous
