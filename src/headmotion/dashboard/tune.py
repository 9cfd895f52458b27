"""The Tune tab's computation, without Panel: inputs → validated config → loops and a response.

Nothing is derived here. The config is built by :func:`headmotion.config.load_config` (so its
validation gives the messages: a negative gain, f_n at or above the Nyquist frequency, ...); the
margins and Remarks 1-2 come from the functions :func:`headmotion.analysis.design.design_summary`
is made of (what ``headmotion design`` prints); the Bode curves from
:class:`headmotion.analysis.loops.LoopModels`; and the time response from the compiled simulator
(:func:`headmotion.sim.scenario.simulate`), from rest, over one period of a sine head motion.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tomlkit
from numpy.typing import NDArray

from headmotion.config import Config, load_config, preset_dict, read_toml
from headmotion.control.cascade import MODE_LABELS, Mode
from headmotion.errors import UserError
from headmotion.plant.head import HeadMotion, parse_head_motion

if TYPE_CHECKING:
    from headmotion.analysis.loops import LoopModels

KNOBS: dict[str, tuple[str, str, str]] = {
    "kp": ("force_controller", "kp_mm_per_n", "K_pf (mm/N)"),
    "ki": ("force_controller", "ki_mm_per_n_s", "K_if (mm/(N s))"),
    "kd": ("force_controller", "kd_mm_s_per_n", "K_df (mm s/N)"),
    "tf": ("force_controller", "derivative_filter_s", "T_f (s)"),
    "fn": ("dob", "natural_frequency_hz", "Q-filter f_n (Hz)"),
    "q": ("dob", "quality_factor", "Q-filter q"),
}
"""The tuning inputs: name → (config section, key, label)."""
RESPONSE_MIN_S = 5.0
RESPONSE_MAX_S = 30.0
"""The time response covers one period of a sine, within these bounds (s), and the whole
:data:`RESPONSE_MAX_S` of any other head motion (a startle comes at 25 s)."""
SPEC_KINDS = ("sine:", "multisine:", "noise:", "physio:")
"""The head-motion specs the Tune tab takes (a file is never read from the browser)."""
RESPONSE_POINTS = 2000
"""Points kept of the time response (it is recorded decimated)."""


def mode_labels() -> list[str]:
    """Every mode of the cascade, read at run time (new modes appear by themselves)."""
    return [MODE_LABELS[mode] for mode in Mode]


def head_motion_cases(config: Config) -> list[str]:
    """The head motions offered: the cases of ``headmotion compare`` (the paper's sines, the
    sines beyond them and the physiological motions), the procedure's default first if it is
    not among them."""
    from headmotion.experiments.compare import default_cases

    cases = default_cases(config)
    default = config.procedure.head_motion
    if default not in cases and default.startswith(SPEC_KINDS):
        cases.insert(0, default)
    return cases


@functools.lru_cache(maxsize=32)
def _motion(spec: str) -> HeadMotion:
    return parse_head_motion(spec)


def case_motion(spec: str) -> tuple[HeadMotion, float]:
    """The head motion of a spec (``sine:``, ``multisine:``, ``noise:`` or ``physio:``; not a
    file), and how long the time response runs: one period of a sine, within
    :data:`RESPONSE_MIN_S`-:data:`RESPONSE_MAX_S`, else :data:`RESPONSE_MAX_S`.

    Raises
    ------
    UserError
        For a file name or a malformed spec (the message of ``--head-motion``).
    """
    if not spec.startswith(SPEC_KINDS):
        raise UserError(
            f"head motion {spec!r}: expected sine:, multisine:, noise: or physio: "
            "(the dashboard reads no files)"
        )
    motion = _motion(spec)
    duration = RESPONSE_MAX_S
    if spec.startswith("sine:"):
        frequency = float(spec.split(":")[1])
        duration = min(max(1.0 / frequency, RESPONSE_MIN_S), RESPONSE_MAX_S)
    return motion, duration


@dataclass(frozen=True)
class TuneInputs:
    """What the Tune tab's widgets hold. A value of ``None`` is an empty field."""

    values: dict[str, float | None]
    mode: str
    case: str


@dataclass
class TuneResult:
    """Everything the Tune tab shows for one set of inputs."""

    config: Config
    mode: str
    case: str
    frequency_hz: NDArray[np.float64]
    disturbance_to_force: dict[str, NDArray[np.float64]]  # |F/D| per mode, N/mm
    q_db: NDArray[np.float64]
    q_phase_deg: NDArray[np.float64]
    gm_db: NDArray[np.float64]
    gm_phase_deg: NDArray[np.float64]
    summary: dict[str, Any]
    outer: dict[str, Any] | None  # margins and stability of the selected mode's outer loop
    outer_note: str
    response: dict[str, NDArray[np.float64]]
    metrics: dict[str, Any]
    compute_s: dict[str, float] = field(default_factory=dict)


class Tuner:
    """Turns Tune inputs into a :class:`TuneResult`, or a one-line message.

    Parameters
    ----------
    preset, path
        The base configuration, as ``--preset`` and ``--config`` of the other commands.
    """

    def __init__(self, preset: str | None = None, path: str | Path | None = None) -> None:
        self.base = load_config(preset=preset, path=path)
        self.preset = self.base.preset
        self.path = Path(path) if path is not None else None
        self.file_data: dict[str, Any] = read_toml(self.path) if self.path is not None else {}

    def defaults(self) -> TuneInputs:
        """The inputs of the base configuration."""
        values: dict[str, float | None] = {
            name: float(getattr(getattr(self.base, section), key))
            for name, (section, key, _) in KNOBS.items()
        }
        cases = head_motion_cases(self.base)
        experiment = self.base.experiment
        fig5 = f"sine:{experiment.fig5_frequency_hz:g}:{experiment.fig5_amplitude_mm:g}"
        case = fig5 if fig5 in cases else cases[0]
        return TuneInputs(values, MODE_LABELS[Mode.FORCE_DOB], case)

    def overrides(self, inputs: TuneInputs) -> dict[str, Any]:
        """The config keys the inputs set, as a nested dictionary.

        Raises
        ------
        UserError
            For an empty or non-finite field.
        """
        nested: dict[str, dict[str, float]] = {}
        for name, (section, key, label) in KNOBS.items():
            value = inputs.values.get(name)
            if value is None or not isinstance(value, int | float) or math.isnan(value):
                raise UserError(f"{label}: enter a number ({section}.{key})")
            nested.setdefault(section, {})[key] = float(value)
        return nested

    def config(self, inputs: TuneInputs) -> Config:
        """The validated config of ``inputs``, over the base preset and file.

        Raises
        ------
        UserError
            Naming the key, the value and what is allowed; nothing else happens.
        """
        if inputs.mode not in mode_labels():
            raise UserError(f"mode {inputs.mode!r}: allowed {', '.join(mode_labels())}")
        case_motion(inputs.case)
        return load_config(preset=self.preset, path=self.path, overrides=self.overrides(inputs))

    def evaluate(self, inputs: TuneInputs) -> TuneResult:
        """Validate, then analyse and simulate.

        Raises
        ------
        UserError
            For invalid inputs (see :meth:`config`).
        """
        from headmotion.analysis.design import frequency_grid
        from headmotion.analysis.loops import LoopModels

        started = time.perf_counter()
        config = self.config(inputs)
        mode = Mode.parse(inputs.mode)
        validated = time.perf_counter()
        models = LoopModels.from_config(config)
        summary, outer, outer_note = tune_summary(config, models, mode)
        grid = frequency_grid(config)
        curves: dict[str, NDArray[np.float64]] = {}
        for each in Mode:
            try:
                curves[MODE_LABELS[each]] = np.abs(models.disturbance_to_force(each, grid))
            except (ValueError, KeyError, NotImplementedError):
                continue  # a mode without a linear model has no curve
        responses = models.responses(grid)
        analysed = time.perf_counter()
        response, metrics = self.time_response(config, mode, inputs.case)
        simulated = time.perf_counter()

        def db(values: NDArray[np.complex128]) -> NDArray[np.float64]:
            return np.asarray(20.0 * np.log10(np.maximum(np.abs(values), 1e-300)))

        def phase(values: NDArray[np.complex128]) -> NDArray[np.float64]:
            return np.asarray(np.degrees(np.unwrap(np.angle(values))))

        return TuneResult(
            config=config,
            mode=inputs.mode,
            case=inputs.case,
            frequency_hz=grid,
            disturbance_to_force=curves,
            q_db=db(responses["Q"]),
            q_phase_deg=phase(responses["Q"]),
            gm_db=db(responses["G_m"]),
            gm_phase_deg=phase(responses["G_m"]),
            summary=summary,
            outer=outer,
            outer_note=outer_note,
            response=response,
            metrics=metrics,
            compute_s={
                "validate": validated - started,
                "analysis": analysed - validated,
                "simulation": simulated - analysed,
                "total": simulated - started,
            },
        )

    @staticmethod
    def time_response(
        config: Config, mode: Mode, case: str
    ) -> tuple[dict[str, NDArray[np.float64]], dict[str, Any]]:
        """The head motion ``case`` in the compiled simulator, from rest, over
        :func:`case_motion`'s duration, recorded at about :data:`RESPONSE_POINTS` points."""
        from headmotion.sim.scenario import simulate

        motion, duration = case_motion(case)
        steps = round(duration / config.simulation.control_period_s)
        every = max(1, steps // RESPONSE_POINTS)
        result = simulate(
            config,
            mode,
            motion,
            duration_s=duration,
            window_start_s=0.0,
            record=True,
            record_every=every,
        )
        names = ("t_s", "force_measured_n", "force_reference_n", "d_mm", "d_hat_mm", "x_mm")
        response = {name: np.asarray(result.column(name)) for name in names}
        return response, {"duration_s": duration, **result.metrics.summary()}

    def export_toml(self, result: TuneResult) -> str:
        """A partial config file of every key that differs from the preset, with the base
        file's keys kept: ``headmotion simulate --config FILE`` gives the tuned loop."""
        tuned = result.config.model_dump()
        preset = load_config(preset=self.preset).model_dump()
        changed: dict[str, dict[str, Any]] = {}
        for section, values in tuned.items():
            if not isinstance(values, dict):
                continue
            for key, value in values.items():
                if value != preset[section][key]:
                    changed.setdefault(section, {})[key] = value
        document = tomlkit.document()
        document.add(tomlkit.comment("Tuned in headmotion dashboard. Use it with --config FILE."))
        document.add(tomlkit.comment(f"Looked at: mode {result.mode}, head motion {result.case}."))
        if self.path is not None:
            document.add(tomlkit.comment(f"Base: preset {self.preset} and {self.path}."))
        document.add(tomlkit.nl())
        document.add("preset", self.preset)
        for section, values in changed.items():
            table = tomlkit.table()
            for key, value in values.items():
                table.add(key, value)
            document.add(section, table)
        return tomlkit.dumps(document)

    @property
    def preset_keys(self) -> dict[str, Any]:
        """The preset's own overrides (for reference)."""
        return preset_dict(self.preset)


def tune_summary(
    config: Config, models: LoopModels, mode: Mode
) -> tuple[dict[str, Any], dict[str, Any] | None, str]:
    """The part of :func:`headmotion.analysis.design.design_summary` the Tune tab shows.

    It is made of the same functions, for the selected mode's outer loop only (the noise gains
    and the other modes' poles are left out: they cost time and are not shown).

    Parameters
    ----------
    config
        The validated config.
    models
        Its loop models.
    mode
        The mode whose outer loop is analysed.

    Returns
    -------
    summary : dict
        Keys as in ``design_summary``: ``inner_loop``, ``f_gmc_hz``, ``q_filter``,
        ``disturbance_bandwidth_hz``, ``remark1``, ``remark2``.
    outer : dict or None
        The outer loop's margins and stability, ``None`` when the mode has no outer loop.
    note : str
        Why ``outer`` is ``None`` (empty otherwise).
    """
    from headmotion.analysis.design import Margins, inner_loop, is_stable, remarks
    from headmotion.control.dob import QFilter

    q_filter = QFilter(config.dob.natural_frequency_hz, config.dob.quality_factor)
    inner = inner_loop(config, models)
    f_gmc = inner["bandwidth_hz"]
    summary: dict[str, Any] = {
        "inner_loop": inner,
        "f_gmc_hz": f_gmc,
        "q_filter": {
            "fn_hz": q_filter.natural_frequency_hz,
            "q": q_filter.quality_factor,
            "cutoff_hz": q_filter.cutoff_hz(),
        },
        "disturbance_bandwidth_hz": config.dob.disturbance_bandwidth_hz,
        **remarks(q_filter, config.dob.disturbance_bandwidth_hz, f_gmc),
    }
    if mode == Mode.NONE:
        return summary, None, "mode none holds the stage: there is no outer loop"
    try:
        stable, rightmost = is_stable(models, mode)
        outer = {
            **Margins.of(models.position_reference_loop(mode)).as_dict(),
            "stable": stable,
            "rightmost_pole_real": rightmost,
        }
    except (ValueError, KeyError, NotImplementedError) as exc:
        return summary, None, f"no linear outer-loop model for mode {MODE_LABELS[mode]} ({exc})"
    return summary, outer, ""


def margins_lines(result: TuneResult) -> list[tuple[str, str, bool | None]]:
    """The margin and Remark lines the Tune tab prints: (item, text, pass/fail or None)."""

    def number(value: float | None, unit: str, digits: int = 2) -> str:
        return "∞" if value is None else f"{value:.{digits}f}{unit}"

    s = result.summary
    inner = s["inner_loop"]
    q = s["q_filter"]
    lines: list[tuple[str, str, bool | None]] = [
        (
            "Inner loop C_m P_m",
            f"crossover {number(inner['crossover_hz'], ' Hz')}, "
            f"PM {number(inner['phase_margin_deg'], '°', 1)}, "
            f"G_m bandwidth (f_gmc) {number(inner['bandwidth_hz'], ' Hz')}",
            None,
        ),
        (
            "Q-filter",
            f"f_n {q['fn_hz']:g} Hz, q {q['q']:g}, cutoff f_c {q['cutoff_hz']:.3f} Hz",
            None,
        ),
        (
            "Remark 1",
            f"f_c > disturbance bandwidth {s['disturbance_bandwidth_hz']:g} Hz: "
            f"{'pass' if s['remark1']['pass'] else 'FAIL'}, ratio {s['remark1']['ratio']:.2f}",
            bool(s["remark1"]["pass"]),
        ),
        (
            "Remark 2",
            f"f_c < f_gmc {s['f_gmc_hz']:.2f} Hz: "
            f"{'pass' if s['remark2']['pass'] else 'FAIL'}, ratio {s['remark2']['ratio']:.2f}",
            bool(s["remark2"]["pass"]),
        ),
    ]
    outer = result.outer
    if outer is not None:
        lines.append(
            (
                f"Outer loop, {result.mode}",
                f"crossover {number(outer['crossover_hz'], ' Hz')}, "
                f"PM {number(outer['phase_margin_deg'], '°', 1)}, "
                f"GM {number(outer['gain_margin_db'], ' dB', 1)}, "
                f"{'stable' if outer['stable'] else 'UNSTABLE'}",
                bool(outer["stable"]),
            )
        )
    else:
        lines.append((f"Outer loop, {result.mode}", result.outer_note, None))
    m = result.metrics
    lines.append(
        (
            "Time response",
            f"{m['duration_s']:g} s of {result.case}: RMS force error "
            f"{1000 * m['rms_force_error_n']:.2f} mN, "
            f"RMS d̂ − d {m['rms_estimation_error_um']:.1f} µm",
            None,
        )
    )
    return lines
