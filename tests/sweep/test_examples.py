"""The example studies in examples/ parse and pass the pre-flight check (nothing is run)."""

from __future__ import annotations

from pathlib import Path

import pytest

from headmotion.sweep.check import load_spec

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
EXPECTED = {
    "qfilter-membrane-map.toml": ("simulation", 13 * 9 * 4),
    "procedure-success-map.toml": ("procedure", 3 * 5 * 5 * 20),
}


def test_every_example_is_listed() -> None:
    assert {path.name for path in EXAMPLES.glob("*.toml")} == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_an_example_spec_is_valid(name: str) -> None:
    plan = load_spec(EXAMPLES / name)
    kind, scenarios = EXPECTED[name]
    assert (plan.kind, plan.n_scenarios) == (kind, scenarios)
    assert plan.spec.report.heatmaps  # each study names the map it is about
