"""The Results tab in headless Chromium, on the real outputs of ``headmotion reproduce``,
``compare``, ``faults`` and ``sweep`` (run small, in the background, while the Tune tests run).
"""

from __future__ import annotations

from pathlib import Path

from tests.dashboard.conftest import open_tab


def test_the_results_tab_shows_the_commands_outputs(page, command_outputs, artifacts: Path) -> None:
    import pyarrow.parquet as pq

    root = command_outputs.wait()  # real outputs of reproduce, compare, faults and sweep
    open_tab(page, "Results")
    page.locator(".hm-scan button").first.click()
    page.wait_for_selector(".hm-results-message :text('4 output folders')")
    options = page.locator(".hm-folders select option").all_inner_texts()
    assert options == [
        "compare-out (compare)",
        "faults-out (faults)",
        "reproduce-out (reproduce)",
        "sweep-out (sweep)",
    ]
    content = page.locator(".hm-results-content")
    # the first folder is shown: compare's figures and its JSON
    page.wait_for_selector(".hm-results-content h4:text-is('compare.png')")
    headings = content.locator("h4").all_inner_texts()
    assert headings == [
        "compare.png",
        "disturbance-response.png",
        "hardest-case.png",
        "compare.json",
    ]
    assert content.locator("img").count() == 3
    page.screenshot(path=artifacts / "dashboard-results.png", full_page=False)
    # a sweep: its table (one row per scenario) and its summary
    page.locator(".hm-folders select").select_option(label="sweep-out (sweep)")
    page.wait_for_selector(".hm-results-content h4:text-is('results.parquet')")
    rows = pq.read_table(root / "sweep-out" / "results.parquet").num_rows
    table = content.locator("table.dataframe").first
    assert table.locator("tbody tr").count() == rows == 4
    assert "summary.json" in content.locator("h4").all_inner_texts()
    page.screenshot(path=artifacts / "dashboard-results-sweep.png", full_page=False)
    # reproduce: the report, Fig. 5 and the tables
    page.locator(".hm-folders select").select_option(label="reproduce-out (reproduce)")
    page.wait_for_selector(".hm-results-content h4:text-is('tables.csv')")
    assert content.locator("h4").all_inner_texts()[:2] == ["report.md", "fig5.png"]
    csv_rows = (root / "reproduce-out" / "tables.csv").read_text().strip().count("\n")
    assert content.locator("table.dataframe").first.locator("tbody tr").count() == csv_rows


def test_the_default_entry_is_a_commands_output_not_a_loose_csv(tmp_path: Path) -> None:
    """In the folder of a newcomer who ran the README (``simulate --out run.csv`` beside the
    output folders), the Results tab opens on a command's output."""
    from headmotion.dashboard.app import ResultsView
    from tests.dashboard.conftest import write_sample_outputs

    write_sample_outputs(tmp_path)
    (tmp_path / "run.csv").write_text("t_s,x_mm\n" + "".join(f"{i},0\n" for i in range(300)))
    view = ResultsView(tmp_path)
    assert view.folders.value == str(tmp_path / "faults-out")
    headings = [o.object for o in view.content.objects if "<h4>" in str(o.object)]
    assert headings == ["<h4>runs.parquet</h4>", "<h4>summary.json</h4>"]
    assert list(view.folders.options)[-1] == ". (outputs)"  # the loose files, last
