"""What a sweep found: ``summary.json`` and the figures, from ``results.parquet`` alone.

The summary holds the success rate with its 95% Wilson interval (the success-rate study's
:func:`~headmotion.statistics.wilson`), the same per grid point and per value of
each swept parameter, quantiles of every numeric metric (the RMS force error first), the most
common failure reasons and the worst cases. It depends on the rows only, so a resumed sweep,
or one run on a cluster, writes the same file.
"""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from headmotion.io import write_text
from headmotion.statistics import wilson
from headmotion.sweep import metrics as catalogue
from headmotion.sweep.plan import SweepPlan
from headmotion.sweep.schema import MODE, Heatmap

SUMMARY = "summary.json"
DISTRIBUTIONS = "distributions.png"
BINS = 8
"""Bins of a random parameter on a heatmap axis (equal counts)."""
MAX_CATEGORIES = 50
"""A swept parameter with more distinct values gets no per-value summary."""
MAX_ANNOTATED_CELLS = 150


def _column(table: pa.Table, name: str) -> np.ndarray:
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


def _json_value(value: Any) -> Any:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _rate(successes: int, runs: int) -> dict[str, Any]:
    low, high = wilson(successes, runs)
    return {
        "scenarios": runs,
        "successes": successes,
        "success_rate": successes / runs if runs else None,
        "ci95": [_json_value(low), _json_value(high)],
    }


def _quantiles(values: np.ndarray, levels: list[float]) -> dict[str, Any]:
    finite = values[np.isfinite(values)]
    out: dict[str, Any] = {"count": int(finite.size), "non_finite": int(values.size - finite.size)}
    if finite.size:
        out["min"] = float(finite.min())
        for level in levels:
            out[f"q{level:g}"] = float(np.quantile(finite, level))
        out["max"] = float(finite.max())
        out["mean"] = float(finite.mean())
    return out


def worst_metric(plan: SweepPlan) -> str | None:
    """The metric that ranks the worst cases: ``report.worst_by`` or the kind's headline."""
    if plan.spec.report.worst_by is not None:
        return plan.spec.report.worst_by
    headline = catalogue.headline(plan.kind)
    if headline in plan.metric_types:
        return headline
    numeric = [m for m, t in plan.metric_types.items() if t in catalogue.NUMERIC]
    return numeric[0] if numeric else None


def worst_cases(plan: SweepPlan, table: pa.Table) -> list[dict[str, Any]]:
    """The ``report.worst`` rows: failures first, then by the worst metric, largest first."""
    count = plan.spec.report.worst
    if count == 0 or table.num_rows == 0:
        return []
    success = _column(table, "success").astype(bool)
    metric = worst_metric(plan)
    values = np.zeros(table.num_rows)
    if metric is not None:
        values = _column(table, metric).astype(float)
        values = np.where(np.isnan(values), np.inf, values)  # a NaN is as bad as it gets
    order = np.lexsort((np.arange(table.num_rows), -values, success))[:count]
    rows = table.take(pa.array(order)).to_pylist()
    return [{k: _json_value(v) for k, v in row.items()} for row in rows]


def summarize(plan: SweepPlan, table: pa.Table) -> dict[str, Any]:
    """The content of ``summary.json``."""
    success = _column(table, "success").astype(bool)
    levels = plan.spec.report.quantiles
    summary: dict[str, Any] = {
        "spec_hash": plan.spec_hash,
        "kind": plan.kind,
        **_rate(int(success.sum()), int(success.size)),
        "success_conditions": [c.described() for c in plan.conditions],
    }
    numeric = [m for m, t in plan.metric_types.items() if t in catalogue.NUMERIC]
    if "rms_force_error_n" in numeric:
        summary["rms_force_error_n"] = _quantiles(
            _column(table, "rms_force_error_n").astype(float), levels
        )
    summary["quantiles"] = {
        name: _quantiles(_column(table, name).astype(float), levels) for name in numeric
    }
    if "reason" in plan.metric_types:
        reasons = Counter(
            r for r, ok in zip(_column(table, "reason"), success, strict=True) if not ok
        )
        summary["failure_reasons"] = dict(reasons.most_common())
    by_value: dict[str, list[dict[str, Any]]] = {}
    for parameter in plan.swept:
        values = table.column(parameter.name).to_pylist()
        distinct = list(dict.fromkeys(values))
        if parameter.source == "random" and parameter.dtype in catalogue.NUMERIC:
            continue  # continuous draws: see the heatmaps and results.parquet
        if len(distinct) > MAX_CATEGORIES:
            continue
        entries = []
        for value in distinct:
            chosen = np.array([v == value for v in values])
            entries.append({"value": value, **_rate(int(success[chosen].sum()), int(chosen.sum()))})
        by_value[parameter.name] = entries
    summary["by_value"] = by_value
    if plan.grid:
        summary["by_grid_point"] = _by_grid_point(plan, table, success, numeric)
    summary["worst_by"] = worst_metric(plan)
    summary["worst"] = worst_cases(plan, table)
    return summary


def _by_grid_point(
    plan: SweepPlan, table: pa.Table, success: np.ndarray, numeric: list[str]
) -> list[dict[str, Any]]:
    points = _column(table, "grid_point").astype(int)
    columns = {name: _column(table, name).astype(float) for name in numeric}
    first_rows: dict[int, int] = {}
    for row, point in enumerate(points):
        first_rows.setdefault(int(point), row)
    entries = []
    for point, row in sorted(first_rows.items()):
        chosen = points == point
        entry: dict[str, Any] = {"grid_point": point}
        for parameter in plan.grid:
            entry[parameter.name] = _json_value(table.column(parameter.name)[row].as_py())
        entry.update(_rate(int(success[chosen].sum()), int(chosen.sum())))
        entry["median"] = {
            name: _json_value(float(np.nanmedian(values[chosen])))
            if np.isfinite(values[chosen]).any()
            else None
            for name, values in columns.items()
        }
        entries.append(entry)
    return entries


def write_summary(plan: SweepPlan, table: pa.Table, out: Path) -> dict[str, Any]:
    """Write ``DIR/summary.json`` and return it."""
    summary = summarize(plan, table)
    write_text(out / SUMMARY, json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


# ------------------------------------------------------------------------------ figures


def default_heatmaps(plan: SweepPlan) -> list[Heatmap]:
    """Without ``report.heatmaps``: the first two swept parameters other than the mode, for
    the success rate and the kind's headline metric."""
    axes = [p.name for p in plan.swept if p.name != MODE]
    if len(axes) < 2:
        return []
    maps = [Heatmap(x=axes[0], y=axes[1], metric="success")]
    headline = catalogue.headline(plan.kind)
    if headline in plan.metric_types:
        maps.append(Heatmap(x=axes[0], y=axes[1], metric=headline))
    return maps


def _axis(plan: SweepPlan, table: pa.Table, name: str) -> tuple[np.ndarray, list[str], str]:
    """Each row's cell index on this axis, the tick labels, and the axis label."""
    parameter = plan.by_name[name]
    values = table.column(name).to_pylist()
    if parameter.source == "random" and parameter.dtype in catalogue.NUMERIC:
        numbers = np.asarray(values, dtype=float)
        edges = np.unique(np.quantile(numbers, np.linspace(0.0, 1.0, BINS + 1)))
        index = np.clip(np.searchsorted(edges, numbers, side="right") - 1, 0, len(edges) - 2)
        labels = [f"{lo:.3g}-{hi:.3g}" for lo, hi in itertools.pairwise(edges)]
        return index, labels, f"{name} (binned)"
    distinct = list(dict.fromkeys(values))
    if parameter.dtype in catalogue.NUMERIC:
        distinct = sorted(distinct)
    position = {v: i for i, v in enumerate(distinct)}
    labels = [f"{v:.3g}" if isinstance(v, float) else str(v) for v in distinct]
    return np.array([position[v] for v in values]), labels, name


def _cells(
    values: np.ndarray, xi: np.ndarray, yi: np.ndarray, shape: tuple[int, int], statistic: str
) -> np.ndarray:
    grid = np.full(shape, np.nan)
    reducers: dict[str, Callable[[np.ndarray], Any]] = {
        "median": np.median,
        "mean": np.mean,
        "min": np.min,
        "max": np.max,
    }
    reduce = reducers[statistic]
    for j in range(shape[0]):
        for i in range(shape[1]):
            chosen = values[(yi == j) & (xi == i)]
            if chosen.size and np.isfinite(chosen).any():
                grid[j, i] = reduce(chosen[np.isfinite(chosen)])
    return grid


def heatmap_figure(plan: SweepPlan, table: pa.Table, heatmap: Heatmap) -> Any:
    """One heatmap, with a panel per facet value; cells where the linear loop is not stable
    in every scenario are crossed out when ``stable`` is collected."""
    from matplotlib.colors import LogNorm, Normalize

    from headmotion.report.figures import new_figure

    facet = heatmap.facet
    if (
        facet is None
        and MODE in [p.name for p in plan.swept]
        and MODE
        not in (
            heatmap.x,
            heatmap.y,
        )
    ):
        facet = MODE
    xi, xlabels, xname = _axis(plan, table, heatmap.x)
    yi, ylabels, yname = _axis(plan, table, heatmap.y)
    shape = (len(ylabels), len(xlabels))
    facets = list(dict.fromkeys(table.column(facet).to_pylist())) if facet else [None]
    rate = heatmap.metric == "success" or plan.metric_types.get(heatmap.metric) == catalogue.BOOL
    values = _column(table, heatmap.metric).astype(float)
    stable = _column(table, "stable").astype(float) if "stable" in plan.metric_types else None
    facet_values = table.column(facet).to_pylist() if facet else None
    grids, unstable = [], []
    for value in facets:
        keep = (
            np.ones(table.num_rows, bool)
            if facet_values is None
            else np.array([v == value for v in facet_values])
        )
        statistic = "mean" if rate else heatmap.statistic
        grids.append(_cells(values[keep], xi[keep], yi[keep], shape, statistic))
        if stable is not None and heatmap.metric != "stable":
            unstable.append(_cells(stable[keep], xi[keep], yi[keep], shape, "min") < 1.0)
        else:
            unstable.append(np.zeros(shape, bool))
    finite = np.concatenate([g[np.isfinite(g)] for g in grids])
    if rate:
        norm: Any = Normalize(0.0, 1.0)
        cmap = "RdYlGn"
    elif finite.size and finite.min() > 0.0 and finite.max() / finite.min() > 30.0:
        norm, cmap = LogNorm(finite.min(), finite.max()), "viridis"
    else:
        low, high = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
        norm, cmap = Normalize(low, high if high > low else low + 1.0), "viridis"
    width = max(6.0, 2.0 + 0.55 * len(xlabels))
    height = max(3.4, 2.0 + 0.45 * len(ylabels))
    figure, axes = new_figure(1, len(facets), (width * len(facets), height))
    label = (
        "success rate"
        if heatmap.metric == "success"
        else (f"{heatmap.metric} ({'fraction true' if rate else heatmap.statistic})")
    )
    image = None
    for ax, value, grid, crossed in zip(axes, facets, grids, unstable, strict=True):
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap, norm=norm)
        ax.set_xticks(range(len(xlabels)), xlabels, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(len(ylabels)), ylabels, fontsize=8)
        ax.set_xlabel(xname)
        if ax is axes[0]:
            ax.set_ylabel(yname)
        ax.set_title(f"{facet} = {value}" if facet else label, fontsize=10)
        if grid.size <= MAX_ANNOTATED_CELLS:
            for (j, i), cell in np.ndenumerate(grid):
                if np.isfinite(cell):
                    text = f"{100 * cell:.0f}%" if rate else f"{cell:.3g}"
                    ax.text(i, j, text, ha="center", va="center", fontsize=6.5, color="black")
        rows, cols = np.nonzero(crossed)
        if rows.size:
            ax.scatter(cols, rows, marker="x", s=60, color="red", label="linear loop unstable")
            ax.legend(loc="upper right", fontsize=7)
    if image is not None:
        figure.colorbar(image, ax=axes, label=label, shrink=0.9)
    figure.suptitle(
        f"{label} over {heatmap.x} × {heatmap.y}, {table.num_rows} scenarios", fontsize=10
    )
    return figure


def heatmap_name(heatmap: Heatmap) -> str:
    """The figure's file name."""
    return f"heatmap-{heatmap.metric}-{heatmap.x}-{heatmap.y}.png"


def distributions_figure(plan: SweepPlan, table: pa.Table) -> Any:
    """Histograms of every numeric metric (split by mode when it varies), and for procedures
    the failure reasons."""
    from headmotion.report.figures import MODE_STYLE, new_figure

    numeric = [m for m, t in plan.metric_types.items() if t in catalogue.NUMERIC]
    panels = numeric[:9]
    with_reasons = "reason" in plan.metric_types
    count = len(panels) + (1 if with_reasons else 0) or 1
    columns = min(3, count)
    rows = math.ceil(count / columns)
    figure, axes = new_figure(rows, columns, (4.2 * columns, 3.2 * rows))
    groups: list[tuple[str, np.ndarray]] = [("all", np.ones(table.num_rows, bool))]
    if MODE in [p.name for p in plan.swept]:
        modes = table.column(MODE).to_pylist()
        groups = [(m, np.array([v == m for v in modes])) for m in dict.fromkeys(modes)]
    for ax, name in zip(axes, panels, strict=False):
        values = _column(table, name).astype(float)
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            ax.set_title(f"{name}: no finite value", fontsize=9)
            continue
        low, high = finite.min(), finite.max()
        logarithmic = low > 0.0 and high / low > 100.0
        bins: Any = (
            np.geomspace(low, high, 31)
            if logarithmic
            else np.linspace(low, high if high > low else low + 1e-12, 31)
        )
        for label, chosen in groups:
            data = values[chosen & np.isfinite(values)]
            color = MODE_STYLE.get(label, (label, None))[1]
            ax.hist(data, bins=bins, histtype="step", lw=1.4, label=label, color=color)
        if logarithmic:
            ax.set_xscale("log")
        missing = values.size - finite.size
        ax.set_title(name + (f" ({missing} non-finite)" if missing else ""), fontsize=9)
        ax.set_ylabel("scenarios")
        if len(groups) > 1:
            ax.legend(fontsize=7)
    if with_reasons:
        ax = axes[len(panels)]
        success = _column(table, "success").astype(bool)
        reasons = Counter(
            r for r, ok in zip(_column(table, "reason"), success, strict=True) if not ok
        ).most_common(8)
        ax.barh([r[:48] for r, _ in reasons][::-1], [n for _, n in reasons][::-1])
        ax.set_title(f"failure reasons ({int((~success).sum())} failures)", fontsize=9)
        ax.tick_params(axis="y", labelsize=6)
    for ax in axes[count:]:
        ax.set_visible(False)
    figure.suptitle(f"Distributions over {table.num_rows} scenarios", fontsize=10)
    return figure


def write_figures(plan: SweepPlan, table: pa.Table, out: Path) -> list[Path]:
    """The heatmaps (``report.heatmaps`` or :func:`default_heatmaps`) and the distributions."""
    from headmotion.report.figures import save_figure

    paths: list[Path] = []
    if table.num_rows == 0:
        return paths
    for heatmap in plan.spec.report.heatmaps or default_heatmaps(plan):
        path = out / heatmap_name(heatmap)
        save_figure(heatmap_figure(plan, table, heatmap), path)
        paths.append(path)
    path = out / DISTRIBUTIONS
    save_figure(distributions_figure(plan, table), path)
    paths.append(path)
    return paths
