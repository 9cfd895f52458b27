"""The one-sided membrane through a separation and a re-contact: the figure of docs/models.md.

Run ``python -m headmotion.report.contact [PATH]`` to regenerate it (default
``docs/img/contact-release.png``). The membrane is the ``paper`` preset's (P_f = 0.8 P_fn at
the plant sub-step) and the indentation is prescribed: settled at 50 um, withdrawn to -30 um
within 20 ms, held there, then pressed back to 30 um, so the figure shows the membrane's own
behaviour and no controller's.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from headmotion.config import Config, load_config
from headmotion.plant.contact import STATE, MembraneModel, contact_force, contact_period
from headmotion.report.figures import new_figure, save_figure

DEFAULT_PATH = Path("docs/img/contact-release.png")


def withdrawal(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """The prescribed indentation x - d of the figure, mm."""
    return np.interp(t, [0.0, 0.3, 0.32, 1.3, 2.8, 4.0], [0.05, 0.05, -0.03, -0.03, 0.03, 0.03])


def release_series(config: Config, duration_s: float = 4.0) -> dict[str, NDArray[np.float64]]:
    """The membrane of ``config`` driven by :func:`withdrawal`, once per control period.

    Parameters
    ----------
    config
        The configuration (``[membrane]``, the control period and the plant sub-steps).
    duration_s
        How long to run, s.

    Returns
    -------
    dict
        ``time_s``, ``force_n``, ``indentation_mm``, ``surface_mm`` (where the membrane's
        surface stands: x - d in contact, its free deflection apart) and ``gap_mm``
        (surface minus indentation, 0 in contact).
    """
    model = MembraneModel.from_config(config)
    p = model.params()
    n_sub = model.substeps
    n_periods = round(duration_s / config.simulation.control_period_s)
    t_sub = np.arange(n_periods * n_sub + 1, dtype=np.float64) * model.substep_s
    indentation = withdrawal(t_sub)
    state = model.initial_state(float(indentation[0]))
    force, surface = np.empty(n_periods), np.empty(n_periods)
    for k in range(n_periods):
        period = indentation[k * n_sub : (k + 1) * n_sub + 1]
        force[k] = contact_force(p, state, float(period[0]))
        touching = state[STATE.in_contact] != 0.0
        surface[k] = period[0] if touching else model.free_surface(state[STATE.membrane :])
        state[STATE.loads : STATE.loads + n_sub] = 0.5 * (period[:-1] + period[1:])
        state[STATE.ends : STATE.ends + n_sub] = period[1:]
        contact_period(p, state)
    at_periods = indentation[: n_periods * n_sub : n_sub]
    return {
        "time_s": t_sub[: n_periods * n_sub : n_sub],
        "force_n": force,
        "indentation_mm": at_periods,
        "surface_mm": surface,
        "gap_mm": surface - at_periods,
    }


def release_figure(series: dict[str, NDArray[np.float64]]) -> Figure:
    """Force, indentation and gap through a separation and a re-contact.

    Parameters
    ----------
    series
        :func:`release_series`.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels sharing the time axis.
    """
    figure, axes = new_figure(3, 1, (8.0, 7.5), sharex=True)
    t = series["time_s"]
    apart = series["gap_mm"] > 0.0
    axes[0].plot(t, 1e3 * series["force_n"], color="tab:blue")
    axes[0].set(ylabel="contact force (mN)", title="One-sided membrane with a free surface")
    axes[1].plot(t, 1e3 * series["indentation_mm"], color="tab:orange", label="x - d (the tube)")
    axes[1].plot(t, 1e3 * series["surface_mm"], color="tab:green", ls="--", label="surface")
    axes[1].axhline(0.0, color="k", lw=0.5)
    axes[1].set(ylabel="indentation (µm)")
    axes[1].legend(loc="lower right", fontsize=8)
    axes[2].plot(t, 1e3 * series["gap_mm"], color="tab:red")
    axes[2].set(ylabel="gap (µm)", xlabel="time (s)")
    for ax in axes:
        ax.fill_between(t, 0, 1, where=apart, color="0.9", transform=ax.get_xaxis_transform())
    return figure


def main(argv: list[str] | None = None) -> int:
    """Write the figure to the path given (default :data:`DEFAULT_PATH`)."""
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else DEFAULT_PATH
    save_figure(release_figure(release_series(load_config())), path)
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
