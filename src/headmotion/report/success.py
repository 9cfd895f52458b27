"""The success-rate study's figure: success by case and mode."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from headmotion.experiments.success import CaseResult, best_modes
from headmotion.report.figures import new_figure


def success_figure(results: Sequence[CaseResult], title: str) -> Figure:
    """A heatmap of the success rate, cases down and modes across, each cell annotated with
    its successes; each case's best mode is outlined.

    Parameters
    ----------
    results
        :func:`~headmotion.experiments.success.success_study`.
    title
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    cases = list(dict.fromkeys(r.case for r in results))
    modes = list(dict.fromkeys(r.mode for r in results))
    rate = np.full((len(cases), len(modes)), np.nan)
    text: dict[tuple[int, int], str] = {}
    for r in results:
        i, j = cases.index(r.case), modes.index(r.mode)
        rate[i, j] = 100.0 * r.rate
        text[i, j] = f"{r.successes}/{r.runs}"
    width = 2.0 + 1.3 * len(modes)
    figure, axes = new_figure(1, 1, (width, 1.2 + 0.42 * len(cases)))
    ax = axes[0]
    image = ax.imshow(rate, cmap="RdYlGn", vmin=0.0, vmax=100.0, aspect="auto")
    for (i, j), label in text.items():
        ax.text(j, i, label, ha="center", va="center", fontsize=7)
    best = best_modes(results)
    for i, case in enumerate(cases):
        j = modes.index(best[case])
        ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=1.8, ec="k"))
    ax.set_xticks(range(len(modes)), modes, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(cases)), cases, fontsize=8)
    ax.set_title(title, fontsize=9)
    figure.colorbar(image, ax=ax, label="procedures that succeeded (%)")
    return figure
