"""The written reports: the paper's, the fault campaign's, a sweep's worst cases."""

from __future__ import annotations

from headmotion.report.markdown import paper_report
from headmotion.report.procedure import campaign_markdown
from headmotion.report.tables import cells


def table_rows(text: str, header: str) -> list[list[str]]:
    """The rows of the Markdown table that starts with ``header``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows


def test_the_paper_report_holds_every_cell_in_well_formed_tables(paper_config, paper_run):
    text = paper_report(paper_config, paper_run)
    assert text.startswith("# Reproduction of Liang & Tan")
    header = "| case | mode | metric | sim | paper | sim/paper | linear |"
    rows = []
    for section in ("## Table 1", "## Table 2"):
        part = text[text.index(section) :]
        found = table_rows(part, header)
        assert found[1] == ["---", "---", "---", "---:", "---:", "---:", "---:"]
        assert all(len(row) == 7 for row in found)
        rows += found[2:]
    with_paper = [c for c in cells(paper_run.tables) if c.paper is not None]
    assert len(rows) == len(with_paper)
    assert all(row[5] == f"{c.ratio:.2f}" for row, c in zip(rows, with_paper, strict=True))
    assert "## What the published gains can and cannot give" in text


def test_the_campaign_table_has_a_row_per_kind() -> None:
    summary = {
        "by_kind": {
            "spike": {
                "runs": 3,
                "latency_samples": {"median": 1, "max": 2},
                "budget_samples": 2,
                "unobservable": 0,
                "outcomes": {"completed": 2, "RETRACT": 1},
                "max_true_force_n": 0.2345,
            },
            "stall": {
                "runs": 1,
                "latency_samples": {"median": None, "max": None},
                "budget_samples": 60,
                "unobservable": 1,
                "outcomes": {"HOLD": 1},
                "max_true_force_n": 0.05,
            },
        }
    }
    rows = table_rows(campaign_markdown(summary), "| kind |")
    assert len(rows) == 2 + 2 and all(len(row) == 8 for row in rows)
    assert rows[2] == ["spike", "3", "1", "2", "2", "0", "completed 2, RETRACT 1", "0.234"]
    assert rows[3][:4] == ["stall", "1", "-", "-"]
