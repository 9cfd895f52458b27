"""The Results tab's files: which folders it finds and what it reads from them."""

from __future__ import annotations

from pathlib import Path

import pytest

from headmotion.dashboard import results
from tests.dashboard.conftest import write_sample_outputs


def test_output_folders_are_found_by_what_wrote_them(tmp_path: Path) -> None:
    write_sample_outputs(tmp_path)
    (tmp_path / "sweep-out").mkdir()
    (tmp_path / "sweep-out" / "summary.csv").write_text("a,b\n1,2\n")
    (tmp_path / ".git").mkdir()
    (tmp_path / ".git" / "x.json").write_text("{}")
    (tmp_path / "empty").mkdir()
    found = {folder.path.name: folder.kind for folder in results.scan(tmp_path)}
    assert found == {"reproduce-out": "reproduce", "faults-out": "faults", "sweep-out": "outputs"}
    files = [p.name for p in results.files_of(tmp_path / "reproduce-out")]
    assert files == ["report.md", "fig5.png", "tables.csv", "tables.json"]
    table = results.read_table(tmp_path / "faults-out" / "runs.parquet")
    assert list(table.columns) == ["kind", "detected"] and len(table) == 2
    assert results.read_table(tmp_path / "reproduce-out" / "tables.csv")["paper"][0] == 27.0
    assert results.read_json(tmp_path / "faults-out" / "summary.json") == {"runs": 2, "breaches": 0}
    assert results.inside(tmp_path, tmp_path / "faults-out")
    assert not results.inside(tmp_path / "faults-out", tmp_path)
    with pytest.raises(NotADirectoryError):
        results.scan(tmp_path / "nowhere")


def test_a_run_log_shows_its_events(tmp_path: Path) -> None:
    from headmotion.config import load_config
    from headmotion.runtime.logs import RunLog

    log = RunLog(tmp_path / "run", load_config(), 1024, 0.1, 4096)
    log.event(1.0, "command", "RETRACT", "", '{"request": "RETRACT"}')
    log.close()
    assert [f.kind for f in results.scan(tmp_path)] == ["run log"]
    events = results.read_table(tmp_path / "run" / "events.sqlite")
    assert events["state"].tolist() == ["RETRACT"]


def test_the_commands_outputs_come_before_loose_files(tmp_path: Path) -> None:
    write_sample_outputs(tmp_path)
    (tmp_path / "run.csv").write_text("t_s,x_mm\n0,0\n")  # headmotion simulate --out run.csv
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.md").write_text("# notes\n")
    labels = [folder.label(tmp_path) for folder in results.scan(tmp_path)]
    assert labels == [
        "faults-out (faults)",
        "reproduce-out (reproduce)",
        ". (outputs)",
        "notes (outputs)",
    ]
