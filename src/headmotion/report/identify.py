"""The fit-quality figure of ``headmotion identify``."""

from __future__ import annotations

import numpy as np
import scipy.signal
from matplotlib.figure import Figure

from headmotion.analysis.identify import Identification, sampled
from headmotion.report.figures import new_figure


def fit_figure(result: Identification) -> Figure:
    """The fit-quality figure: measured vs model frequency response, time response, residual."""
    fr = result.frequency
    used = fr.used
    ts = result.sample_period_s
    if np.any(used):
        low, high = float(fr.frequency_hz[used].min()), float(fr.frequency_hz[used].max())
    else:
        low, high = float(fr.frequency_hz[0]), float(fr.frequency_hz[-1])
    dense = np.geomspace(low / 2.0, min(2.0 * high, 0.45 / ts), 400)
    b, a = sampled(
        np.array(result.numerator), np.array(result.denominator), ts, result.structure.hold
    )
    _, model = scipy.signal.freqz(b, a, worN=dense, fs=1.0 / ts)
    gain_unit = f"{result.output_unit}/{result.input_unit}"

    figure, axes = new_figure(4, 1, (9.0, 12.0))
    title = (
        f"{result.model} {result.structure.label}: {result.transfer_function_text()} {gain_unit}"
    )
    figure.suptitle(title, fontsize=10)
    ax = axes[0]
    ax.loglog(
        fr.frequency_hz[~used], np.abs(fr.measured[~used]), ".", color="0.8", ms=3,
        label="measured (H1), not used",
    )  # fmt: skip
    ax.loglog(
        fr.frequency_hz[used], np.abs(fr.measured[used]), ".", color="tab:blue", ms=4,
        label="measured (H1)",
    )  # fmt: skip
    ax.loglog(dense, np.abs(model), color="tab:red", lw=1.2, label="model")
    shown = np.concatenate([np.abs(model), np.abs(fr.measured[used])])
    ax.set(
        xlim=(dense[0], dense[-1]),
        ylim=(float(shown.min()) / 2.0, float(shown.max()) * 2.0),
        ylabel=f"|H| ({gain_unit})",
        title=f"(a) Frequency response: error {result.quality.frf_error_pct:.2f} % "
        "(coherence-weighted)",
    )
    ax.legend(fontsize=8)
    ax = axes[1]
    model_phase = np.degrees(np.unwrap(np.angle(model)))
    measured_phase = np.degrees(np.unwrap(np.angle(fr.measured[used])))
    if measured_phase.size:  # the same branch as the model at the first measured frequency
        reference = np.interp(fr.frequency_hz[used][0], dense, model_phase)
        measured_phase -= 360.0 * np.round((measured_phase[0] - reference) / 360.0)
    ax.semilogx(
        fr.frequency_hz[used], measured_phase, ".", color="tab:blue", ms=4,
        label="measured (H1)",
    )  # fmt: skip
    ax.semilogx(dense, model_phase, color="tab:red", lw=1.2, label="model")
    twin = ax.twinx()
    twin.semilogx(fr.frequency_hz, fr.coherence, color="tab:green", lw=0.8, alpha=0.6)
    twin.set_ylim(0.0, 1.05)
    twin.set_ylabel("coherence", color="tab:green")
    ax.set(xlim=(dense[0], dense[-1]), xlabel="frequency (Hz)", ylabel="phase (deg)")
    ax.set_title("(b) Phase and coherence")
    ax.legend(fontsize=8, loc="lower left")
    ax = axes[2]
    ax.plot(result.time_s, result.measured_output, color="tab:blue", lw=0.6, label="measured")
    ax.plot(result.time_s, result.model_output, color="tab:red", lw=0.8, label="model")
    ax.set(
        xlabel="time (s)",
        ylabel=f"output ({result.output_unit})",
        title=f"(c) Time response: {result.quality.nrms_fit_pct:.2f} % normalised RMS fit",
    )
    ax.legend(fontsize=8)
    ax = axes[3]
    ax.plot(result.time_s, result.measured_output - result.model_output, color="0.3", lw=0.5)
    ax.set(
        xlabel="time (s)",
        ylabel=f"residual ({result.output_unit})",
        title=f"(d) Residual: RMS {result.quality.residual_rms:.3g} {result.output_unit}",
    )
    return figure
