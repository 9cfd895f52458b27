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
    def row(runs, breaches, p50, outcomes, force, measure=None):
        return {
            "runs": runs,
            "breaches": breaches,
            "undetected": 0,
            "below_threshold": 1,
            "latency_ms_p50": p50,
            "latency_ms_p99": p50,
            "budget_samples": 60,
            "outcomes": outcomes,
            "max_true_force_n": force,
            "measure": measure,
        }

    stall = row(1, 0, None, {"HOLD": 1}, 0.05, "breakaway")
    stall["without_measure"] = row(1, 1, None, {"HOLD": 1}, 2.0, "breakaway")
    summary = {
        "by_kind": {"spike": row(3, 0, 1.0, {"completed": 2, "RETRACT": 1}, 0.2345), "stall": stall}
    }
    rows = table_rows(campaign_markdown(summary), "| kind |")
    assert len(rows) == 2 + 3 and all(len(row) == 11 for row in rows)
    assert rows[2] == [
        "spike", "3", "0", "0", "1", "1", "1", "60", "completed 2, RETRACT 1", "0.234", "-"
    ]  # fmt: skip
    assert rows[3][:4] == ["stall", "1", "0", "0"] and rows[3][5] == "-"
    assert rows[4][:3] == ["stall without breakaway", "1", "1"] and rows[4][9] == "2.000"
