"""Figures and the written summary of ``headmotion design``."""

from __future__ import annotations

import math
from typing import Any

import control as ct
import numpy as np
from matplotlib.colors import TwoSlopeNorm
from matplotlib.figure import Figure

from headmotion.analysis.loops import LoopModels
from headmotion.config import Config
from headmotion.control.cascade import Mode
from headmotion.control.dob import DisturbanceObserver
from headmotion.report.figures import MODE_STYLE, new_figure


def _db(values: Any) -> Any:
    return 20.0 * np.log10(np.abs(values))


def _phase(values: Any) -> Any:
    return np.degrees(np.unwrap(np.angle(values)))


def _mark(ax: Any, frequency: float | None, label: str, color: str) -> None:
    if frequency is not None and math.isfinite(frequency):
        ax.axvline(frequency, color=color, ls=":", lw=1.0)
        ax.annotate(
            label,
            (frequency, 0.98),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="top",
            ha="right",
            fontsize=7,
            color=color,
        )


def _bode(axes: Any, grid: Any, curves: dict[str, Any]) -> None:
    for label, values in curves.items():
        axes[0].semilogx(grid, _db(values), label=label)
        axes[1].semilogx(grid, _phase(values), label=label)
    axes[0].set_ylabel("magnitude (dB)")
    axes[1].set_ylabel("phase (deg)")
    axes[1].set_xlabel("frequency (Hz)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)


def inner_loop_figure(models: LoopModels, grid: Any, summary: dict[str, Any]) -> Figure:
    """Bode of C_m P_m and G_m with the crossover, bandwidth and Q-filter cutoff marked."""
    figure, axes = new_figure(2, 1, (8.0, 7.0), sharex=True)
    r = models.responses(grid)
    _bode(axes, grid, {"C_m P_m (open inner loop)": r["C_m"] * r["P_m"], "G_m (closed)": r["G_m"]})
    inner = summary["inner_loop"]
    _mark(axes[0], inner["crossover_hz"], "crossover", "tab:blue")
    _mark(axes[0], inner["bandwidth_hz"], "f_gmc (G_m -3 dB)", "tab:orange")
    _mark(axes[0], summary["q_filter"]["cutoff_hz"], "Q-filter f_c", "tab:green")
    axes[0].set_title(
        f"Inner position loop: crossover {inner['crossover_hz']:.1f} Hz, phase margin "
        f"{inner['phase_margin_deg']:.1f}°, G_m bandwidth {inner['bandwidth_hz']:.1f} Hz"
    )
    return figure


def q_filter_figure(
    config: Config, models: LoopModels, grid: Any, summary: dict[str, Any]
) -> Figure:
    """|Q|, |1 - Q| and |Q P_fn^-1| with f_c and the disturbance bandwidth marked."""
    figure, axes = new_figure(2, 1, (8.0, 7.0), sharex=True)
    r = models.responses(grid)
    observer = DisturbanceObserver.from_config(config)
    num, den = observer.q_inverse_coefficients()
    q_inverse = np.asarray(ct.tf(num, den)(2j * math.pi * grid))
    ax = axes[0]
    ax.semilogx(grid, _db(r["Q"]), label="Q")
    ax.semilogx(grid, _db(1.0 - r["Q"]), label="1 - Q (estimation error)")
    ax.set_ylabel("magnitude (dB)")
    ax.set_ylim(-80, 10)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    _mark(ax, summary["q_filter"]["cutoff_hz"], "f_c", "tab:green")
    _mark(ax, summary["disturbance_bandwidth_hz"], "disturbance bandwidth", "tab:red")
    _mark(ax, summary["f_gmc_hz"], "f_gmc", "tab:orange")
    q = summary["q_filter"]
    ax.set_title(
        f"Q-filter: f_n = {q['fn_hz']:g} Hz, q = {q['q']:g}, f_c = {q['cutoff_hz']:.2f} Hz"
    )
    ax = axes[1]
    ax.semilogx(grid, np.abs(q_inverse), color="tab:purple", label="|Q P_fn^-1| (mm/N)")
    ax.set_ylabel("noise gain (mm/N)")
    ax.set_xlabel("frequency (Hz)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return figure


def outer_loop_figure(models: LoopModels, grid: Any, summary: dict[str, Any]) -> Figure:
    """Bode of the outer loop broken at x_ref, without and with the DOB."""
    figure, axes = new_figure(2, 1, (8.0, 7.0), sharex=True)
    jw = 2j * math.pi * grid
    curves = {
        f"{mode.label}: {MODE_STYLE.get(mode.label, (mode.label, None))[0]}": np.asarray(
            models.position_reference_loop(mode)(jw)
        )
        for mode in Mode
        if mode != Mode.NONE
    }
    _bode(axes, grid, curves)
    axes[0].axhline(0.0, color="k", lw=0.5)
    text = ", ".join(
        f"{mode}: crossover {m['crossover_hz']:.2f} Hz, PM {m['phase_margin_deg']:.1f}°"
        for mode, m in summary["outer_loop"].items()
        if m["crossover_hz"] is not None
    )
    axes[0].set_title(f"Outer loop broken at x_ref ({text})", fontsize=9)
    return figure


def disturbance_figure(summary: dict[str, Any], cases_hz: list[float]) -> Figure:
    """|F/D|(j w) in every mode, with the test frequencies marked."""
    figure, axes = new_figure(1, 1, (8.0, 5.0))
    ax = axes[0]
    rows = summary["disturbance_to_force"]
    grid = np.array([row["frequency_hz"] for row in rows])
    for mode in [key for key in rows[0] if key != "frequency_hz"]:
        label, color = MODE_STYLE.get(mode, (mode, None))
        ax.loglog(grid, [row[mode] for row in rows], color=color, label=label, lw=1.0)
    for f in cases_hz:
        ax.axvline(f, color="k", ls=":", lw=0.8)
    ax.set(xlabel="frequency (Hz)", ylabel="|F/D| (N/mm)", title="Head motion to contact force")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return figure


def robustness_figure(robustness: dict[str, Any], cross_check: list[dict[str, Any]]) -> Figure:
    """Stability map (rightmost closed-loop pole) and worst-case RMS force error of force+dob."""
    figure, axes = new_figure(1, 2, (12.0, 5.0))
    k = np.array(robustness["stiffness_ratios"])
    z = np.array(robustness["damping_scales"])
    rightmost = np.array(robustness["rightmost_pole_real"])
    ax = axes[0]
    bound = max(float(np.max(np.abs(rightmost))), 1e-6)
    mesh = ax.pcolormesh(
        z,
        k,
        rightmost,
        shading="nearest",
        cmap="RdBu_r",
        norm=TwoSlopeNorm(vcenter=0.0, vmin=-bound, vmax=bound),
    )
    figure.colorbar(mesh, ax=ax, label="rightmost closed-loop pole, real part (1/s)")
    ax.contour(z, k, rightmost, levels=[0.0], colors="k", linewidths=1.5)
    for point in cross_check:
        agree = point["predicted_stable"] == point["simulated_stable"]
        ax.plot(
            point["damping_scale"],
            point["stiffness_ratio"],
            "o" if agree else "x",
            color="k",
            mfc="none" if point["predicted_stable"] else "k",
        )
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="membrane damping scale",
        ylabel="stiffness ratio k",
        title="force+dob stability (line: boundary; o / ●: simulator agrees, stable / "
        "unstable; x: disagrees)",
    )
    ax = axes[1]
    worst = np.array(robustness["rms_n_worst_case_over_cases"], dtype=float)
    mesh = ax.pcolormesh(
        z, k, np.ma.masked_invalid(worst) * 1000.0, shading="nearest", cmap="viridis"
    )
    figure.colorbar(mesh, ax=ax, label="worst RMS force error over the Table 2 cases (mN)")
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="membrane damping scale",
        ylabel="stiffness ratio k",
        title="predicted RMS force error (unstable: blank)",
    )
    return figure


def q_design_figure(proposal: dict[str, Any]) -> Figure:
    """The Q-filter trade-off: estimation error at the disturbance bandwidth against noise gain."""
    figure, axes = new_figure(1, 1, (8.0, 5.5))
    ax = axes[0]
    candidates = proposal["candidates"]
    for q in sorted({c["q"] for c in candidates}):
        rows = [c for c in candidates if c["q"] == q]
        ax.loglog(
            [c["noise_gain_mm_per_n"] for c in rows],
            [c["estimation_error"] for c in rows],
            label=f"q = {q:g}",
        )
        feasible = [c for c in rows if c["feasible"]]
        ax.loglog(
            [c["noise_gain_mm_per_n"] for c in feasible],
            [c["estimation_error"] for c in feasible],
            ".",
            color="k",
            ms=3,
        )
    ax.axhline(
        proposal["estimation_error_target"],
        color="tab:red",
        ls="--",
        lw=1,
        label="estimation error target",
    )
    chosen = proposal["proposal"]
    if chosen is not None:
        ax.plot(
            chosen["noise_gain_mm_per_n"],
            chosen["estimation_error"],
            "*",
            ms=14,
            color="tab:red",
            label=f"proposal f_n = {chosen['fn_hz']:.2f} Hz, q = {chosen['q']:g}",
        )
    ax.set(
        xlabel="noise gain of Q P_fn^-1, RMS mm per N of white force noise",
        ylabel="|1 - Q| at the disturbance bandwidth",
        title=f"Q-filter trade-off for a {proposal['disturbance_bandwidth_hz']:g} Hz disturbance "
        "(dots: both Remarks and the target met)",
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return figure


def _fmt(value: float | None, unit: str, digits: int = 2) -> str:
    return "∞" if value is None else f"{value:.{digits}f} {unit}"


def _margins(m: dict[str, Any]) -> str:
    crossover = _fmt(m["crossover_hz"], "Hz")
    phase = _fmt(m["phase_margin_deg"], "°", 1)
    gain = _fmt(m["gain_margin_db"], "dB", 1)
    return f"crossover {crossover}, phase margin {phase}, gain margin {gain}"


def _verdict(passed: bool) -> str:
    return "pass" if passed else "FAIL"


def design_markdown(
    summary: dict[str, Any], robustness: dict[str, Any], cross_check: list[dict[str, Any]]
) -> str:
    """The written summary ``design.md``."""
    inner = summary["inner_loop"]
    q = summary["q_filter"]
    r1, r2 = summary["remark1"], summary["remark2"]
    noise = summary["noise_gain"]
    k, z = robustness["stiffness_ratios"], robustness["damping_scales"]
    lines = [
        "# Design check",
        "",
        "## Inner position loop",
        "",
        f"- C_m P_m: {_margins(inner)}.",
        f"- G_m: -3 dB bandwidth {inner['bandwidth_hz']:.2f} Hz; |1 - G_m| stays below the "
        f"tracking tolerance up to {inner['tracking_band_hz']:.2f} Hz.",
        f"- f_gmc of Remark 2 = {summary['f_gmc_hz']:.2f} Hz: {summary['f_gmc_definition']}. "
        "The paper uses f_gmc as the edge of the band where G_m(jω) ≈ 1; for a closed loop that "
        "edge is its bandwidth (the open-loop crossover is the nearby classical number).",
        "- At the Q-filter cutoff G_m is off by |1 - G_m| = "
        f"{summary['gm_tracking_error_at_cutoff']:.3f}.",
        "",
        "## Q-filter and Remarks",
        "",
        f"- f_n = {q['fn_hz']:g} Hz, q = {q['q']:g}, true -3 dB cutoff f_c = "
        f"{q['cutoff_hz']:.3f} Hz.",
        f"- Remark 1 (f_c > disturbance bandwidth {summary['disturbance_bandwidth_hz']:g} Hz): "
        f"{_verdict(r1['pass'])}, ratio {r1['ratio']:.2f}.",
        f"- Remark 2 (f_c < f_gmc): {_verdict(r2['pass'])}, ratio {r2['ratio']:.2f}.",
        "",
        "## Outer force loop (broken at the position reference)",
        "",
    ]
    for mode, m in summary["outer_loop"].items():
        state = "stable" if m["stable"] else "UNSTABLE"
        lines.append(
            f"- {mode}: {_margins(m)}; {state} (rightmost pole {m['rightmost_pole_real']:.3f} 1/s)."
        )
    lines += [
        "",
        "## Noise",
        "",
        f"- |Q P_fn^-1| peaks at {noise['q_inverse_peak_mm_per_n']:.3f} mm/N; white force noise "
        f"reaches d_hat with {noise['q_inverse_rms_mm_per_n']:.4f} mm RMS per N RMS.",
        "- In the closed loop the configured sensor noise moves x_ref by "
        f"{noise['x_ref_rms_um_force']:.2f} µm RMS (force) and "
        f"{noise['x_ref_rms_um_force+dob']:.2f} µm RMS (force+dob).",
        "",
        "## Robustness to the membrane (force+dob)",
        "",
        f"- Stable over {100 * robustness['stable_fraction']:.0f}% of the grid k = "
        f"{k[0]:g}..{k[-1]:g}, damping scale {z[0]:g}..{z[-1]:g}.",
    ]
    for worst in robustness["worst_case"]:
        lines.append(
            f"- Worst stable RMS at {worst['frequency_hz']:g} Hz ±{worst['amplitude_mm']:g} mm: "
            f"{worst['rms_n']:.5f} N (k = {worst['stiffness_ratio']:.3g}, "
            f"damping {worst['damping_scale']:.3g})."
        )
    lines += [
        "",
        "| k | damping | predicted | simulated | predicted RMS (N) | simulated RMS (N) |",
        "|---:|---:|---|---|---:|---:|",
    ]
    for point in cross_check:
        predicted = point["predicted_rms_n"]
        simulated = point["simulated_rms_n"]
        lines.append(
            f"| {point['stiffness_ratio']:g} | {point['damping_scale']:g} | "
            f"{'stable' if point['predicted_stable'] else 'unstable'} | "
            f"{'stable' if point['simulated_stable'] else 'unstable'} | "
            f"{'-' if predicted is None else f'{predicted:.6f}'} | "
            f"{'-' if simulated is None else f'{simulated:.6g}'} |"
        )
    lines.append("")
    return "\n".join(lines)
