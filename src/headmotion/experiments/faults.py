"""The fault campaign: many procedures, each with faults drawn at random, on all cores.

For each run the campaign draws a noise seed and a phase of the head motion, and, over the
``full`` envelope (the default), the head motion itself (the paper's six sines, sines of
0.05-0.5 Hz up to ``safety.head_envelope_mm``, the physiological presets), the membrane's
stiffness and the force sensor's noise within ``safety.stiffness_envelope`` and
``safety.noise_envelope``, and whether a second fault joins the first. It first runs the
procedure without a fault (the *baseline*) to learn when each step (a)-(e) happens for that
run. It then draws:

* the fault kind, uniformly over :data:`~headmotion.config.FAULT_KINDS`;
* the step, uniformly over (a)-(e); a startle only while the tube is on the membrane
  (SETTLE to INSERTION), since out of contact it touches nothing;
* the time, uniformly within that step of the baseline;
* the magnitude: over the ``nominal`` envelope uniformly within the kind's ``[faults]``
  range, over the ``full`` one log-uniformly within ``faults.envelope_ranges`` (from well
  below each check's threshold to far above it); whole samples for counts, with a random
  sign where the kind has one; a startle's rise time uniformly within ``startle_rise_s``,
  in the nominal envelope no shorter than keeps its peak speed ``pi A / (2 T)`` within
  ``startle_speed_fraction`` of the stage's top speed;

and runs the procedure again with the faults. A full-envelope run is observed until the
device has finished and been still for 2 s, and at least 10 s after its last fault; it is
scored by the true force. Everything is a pure function of the campaign seed, so a campaign
is reproducible and does not depend on the number of threads.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from headmotion.config import FAULT_KINDS, Config
from headmotion.control.cascade import Mode
from headmotion.errors import UserError
from headmotion.plant.faults import COUNT_KINDS, SIGNED_KINDS, Fault
from headmotion.plant.head import HeadMotion, parse_head_motion, sine, with_phase
from headmotion.procedure.outcome import state_spans
from headmotion.sim.procedure import ProcedureResult, ProcedureScenario, run_procedures

STEP_STATES = {
    "a": ("STANDOFF", "SELF_TEST_FORCE", "SELF_TEST_ENCODER"),
    "b": ("APPROACH", "SETTLE"),
    "c": ("MYRINGOTOMY",),
    "d": ("INSERTION_DWELL", "INSERTION"),
    "e": ("RELEASE", "WITHDRAW"),
}
CONTACT_STATES = ("SETTLE", "MYRINGOTOMY", "INSERTION_DWELL", "INSERTION")
"""Where a startle is drawn: the tube on the membrane, compensation engaged."""
OUTCOMES = ("completed", "completed-criteria-broken", "HOLD", "RETRACT", "DISABLE")
ENVELOPES = ("full", "nominal")
NOMINAL_KINDS = FAULT_KINDS[:10]
"""The kinds of the nominal campaign (issue 7's): ``--envelope nominal`` keeps its draw."""
MEASURES = ("second-sensor", "breakaway")
"""The hardware measures of ``--with``."""
HARDWARE_MEASURE = {
    "gain": "second-sensor",
    "drift": "second-sensor",
    "stuck-noisy": "second-sensor",
    "stall": "breakaway",
    "startle": "breakaway",
}
"""The kinds the supervisor alone cannot bound over the full envelope, and the measure each
needs (docs/hazards.md)."""
OBSERVE_STILL_S = 2.0
OBSERVE_AFTER_FAULT_S = 10.0
PAIR_FRACTION = 0.25
"""Share of full-envelope runs with a second fault."""
SIX_SINES = ((0.05, 0.5), (0.05, 1.0), (0.1, 0.5), (0.1, 1.0), (0.2, 0.5), (0.2, 1.0))
"""The paper's test sines, (Hz, mm)."""
PHYSIO_PRESETS = ("calm", "deep", "swallow", "startle")


def parse_measures(text: str | None) -> tuple[str, ...]:
    """``--with``: a comma-separated list of hardware measures (or none).

    Parameters
    ----------
    text
        The option's value, e.g. ``second-sensor,breakaway``.

    Returns
    -------
    tuple of str
        The measures, in :data:`MEASURES` order.

    Raises
    ------
    UserError
        Naming an unknown measure and the allowed ones.
    """
    if not text:
        return ()
    names = [name.strip() for name in text.split(",") if name.strip()]
    for name in names:
        if name not in MEASURES:
            raise UserError(
                f"--with {text!r}: unknown measure {name!r} (allowed: {', '.join(MEASURES)})"
            )
    return tuple(m for m in MEASURES if m in names)


def with_measures(config: Config, measures: tuple[str, ...]) -> Config:
    """``config`` with the hardware measures fitted (``[safety]``).

    Parameters
    ----------
    config
        The configuration.
    measures
        Names from :data:`MEASURES`.

    Returns
    -------
    Config
        A copy with ``safety.second_sensor`` and ``safety.breakaway`` set accordingly.

    Raises
    ------
    UserError
        When the breakaway is asked for on a membrane that is not one-sided.
    """
    safety = config.safety.model_copy(
        update={
            "second_sensor": config.safety.second_sensor or "second-sensor" in measures,
            "breakaway": config.safety.breakaway or "breakaway" in measures,
        }
    )
    if safety.breakaway and not config.membrane.one_sided:
        raise UserError(
            "--with breakaway needs membrane.one_sided = true (the ideal preset's linear "
            "membrane also pulls)"
        )
    return config.model_copy(update={"safety": safety})


def detection_threshold(config: Config, kind: str) -> float:
    """The smallest size of a fault of ``kind`` that the supervisor's checks are designed to
    see, from the run's noise and the checks' own parameters (never from the campaign's
    draws); 0 where any size shows (a NaN, a dropout, a late sample) or where the
    procedure kernel judges visibility itself (a stall, a startle).

    A fault below it is within the noise or the tolerance the checks allow by design: the
    campaign counts it ``below_threshold``, scores it by the true force like every other
    (a breach counts whatever its size), but does not count it ``undetected``:

    * ``spike``, ``force-bias``: the one-step outlier threshold, ``innovation_sigmas`` times
      the innovation's spread ``sqrt(6) sigma`` (at least ``innovation_floor_n``), sigma the
      run's sensor noise with its quantisation (``q^2/12``). Smaller steps are repaired or
      accepted as noise (docs/safety.md);
    * ``encoder-jump``: ``supervisor.encoder_jump_mm``, what the stage cannot move in one
      period;
    * ``stuck``: ``stuck_samples`` periods, the bit-for-bit detector's run length;
    * ``noise``: the factor at which one whole window's sum of capped squares lies three of
      its standard deviations above the variance test's bound (:func:`noise_threshold`);
    * ``encoder-scale``: ``|factor - 1|`` of ``encoder_test_tolerance_mm /
      encoder_test_mm``, what the encoder self-test resolves (in contact the force loop does
      not use the encoder's scale);
    * ``gain``: ``|factor - 1|`` of ``safety.gain_tolerance``, what the second channel's
      cross-check allows (with one channel, a hardware-class kind: docs/hazards.md).

    Parameters
    ----------
    config
        The run's configuration (its sensor noise).
    kind
        A fault kind.

    Returns
    -------
    float
        The threshold, in the kind's unit (for the factor kinds, on ``|factor - 1|``).
    """
    sup = config.supervisor
    sensor = config.force_sensor
    sigma = math.sqrt(sensor.noise_std_n**2 + sensor.resolution_n**2 / 12.0)
    if kind in ("spike", "force-bias"):
        return max(sup.innovation_floor_n, sup.innovation_sigmas * sigma * math.sqrt(6.0))
    if kind == "encoder-jump":
        return sup.encoder_jump_mm
    if kind == "stuck":
        return sup.stuck_samples * config.simulation.control_period_s
    if kind == "noise":
        return noise_threshold(config) - 1.0
    if kind == "encoder-scale":
        return config.procedure.encoder_test_tolerance_mm / config.procedure.encoder_test_mm
    if kind == "gain":
        return config.safety.gain_tolerance
    return 0.0


def noise_threshold(config: Config) -> float:
    """The noise factor the variance test sees within one whole window (99.9 %).

    The test sums ``window`` squared innovations, each normalised by the self-test's
    variance and capped at ``c = innovation_repair_sigmas^2``. For noise ``f`` times the
    self-test's, each term is ``min(f^2 X^2, c)`` with ``X`` standard normal, whose mean and
    variance follow in closed form from the truncated moments of ``X`` (``a = sqrt(c)/f``:
    ``E[X^2; |X| < a] = erf(a/sqrt 2) - 2 a phi(a)``, ``E[X^4; |X| < a] = 3 erf(a/sqrt 2) -
    2 phi(a) (a^3 + 3 a)``). The threshold is the factor where the window's mean sum is its
    bound (:func:`~headmotion.procedure.supervisor.variance_limit`) plus three of its
    standard deviations.

    Parameters
    ----------
    config
        The configuration.

    Returns
    -------
    float
        The factor (above 1).
    """
    import scipy.optimize
    from scipy.special import erf

    from headmotion.procedure.supervisor import variance_limit

    sup = config.supervisor
    window = sup.variance_window_samples
    test = round(config.procedure.self_test_s / config.simulation.control_period_s)
    bound = variance_limit(window, sup.variance_sigmas, test)
    cap = sup.innovation_repair_sigmas**2

    def margin(factor: float) -> float:
        a = math.sqrt(cap) / factor
        inside = erf(a / math.sqrt(2.0))
        phi = math.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi)
        second = inside - 2.0 * a * phi
        fourth = 3.0 * inside - 2.0 * phi * (a**3 + 3.0 * a)
        mean = factor**2 * second + cap * (1.0 - inside)
        square = factor**4 * fourth + cap**2 * (1.0 - inside)
        spread = math.sqrt(max(square - mean**2, 0.0) * window)
        return window * mean - 3.0 * spread - bound

    return float(scipy.optimize.brentq(margin, 1.0, 10.0))


FACTOR_KINDS = ("noise", "encoder-scale", "gain")
"""Kinds whose magnitude is a factor: their size is ``|factor - 1|``."""


def fault_size(fault: Fault) -> float:
    """A fault's size on the scale of :func:`detection_threshold`."""
    if fault.kind in FACTOR_KINDS:
        return abs(fault.magnitude - 1.0)
    return abs(fault.magnitude)


def envelope_motions(config: Config, duration_s: float) -> list[HeadMotion]:
    """The fixed head motions of the full envelope: the six sines and the physiological
    presets (their events somewhere in the procedure)."""
    motions: list[HeadMotion] = [sine(f, a) for f, a in SIX_SINES]
    for i, name in enumerate(PHYSIO_PRESETS):
        spec = f"physio:{name},duration_s={duration_s:g},seed={i + 1}"
        if name in ("swallow", "startle"):
            spec += ",event_at_s=4"
        motions.append(parse_head_motion(spec))
    return motions


def draw_conditions(
    config: Config, rng: np.random.Generator, motions: list[HeadMotion]
) -> tuple[Config, HeadMotion, str]:
    """One run's conditions over the full envelope: its config (stiffness, noise), its head
    motion and a label of both."""
    safety = config.safety
    if rng.random() < 0.5:
        motion = motions[int(rng.integers(len(motions)))]
    else:
        frequency = float(rng.uniform(0.05, 0.5))
        amplitude = float(rng.uniform(0.1, safety.head_envelope_mm))
        motion = sine(frequency, amplitude)
    stiffness = float(np.exp(rng.uniform(*np.log(safety.stiffness_envelope))))
    noise = float(np.exp(rng.uniform(*np.log(safety.noise_envelope))))
    membrane = config.membrane.model_copy(
        update={"stiffness_ratio": config.membrane.stiffness_ratio * stiffness}
    )
    sensor = config.force_sensor.model_copy(
        update={"noise_std_n": config.force_sensor.noise_std_n * noise}
    )
    run_config = config.model_copy(update={"membrane": membrane, "force_sensor": sensor})
    return run_config, motion, f"{motion.label}, stiffness x{stiffness:.2f}, noise x{noise:.2f}"


@dataclass(frozen=True)
class CampaignRun:
    """One fault of one run of the campaign, as drawn, and what came of the run."""

    run: int
    seed: int
    phase_rad: float
    conditions: str
    kind: str
    step: str
    time_s: float
    magnitude: float
    rise_s: float
    faults: str
    observable: bool
    below_threshold: bool
    detected_s: float | None
    latency_samples: int | None
    budget_samples: int
    outcome: str
    success: bool
    reason: str
    max_true_force_n: float
    non_finite_commands: int
    out_of_range_commands: int
    measures: str

    @property
    def detected_in_budget(self) -> bool:
        """The first alarm for the fault came within its configured budget."""
        return self.latency_samples is not None and self.latency_samples <= self.budget_samples

    @property
    def undetected(self) -> bool:
        """The fault showed, at or above its kind's :func:`detection_threshold`, and no alarm
        for it came within its budget."""
        return self.observable and not self.below_threshold and not self.detected_in_budget


def kind_summary(runs: list[CampaignRun], force_limit_n: float, ts: float) -> dict[str, Any]:
    """``by_kind[KIND]`` of the campaign's JSON, for the faults of one kind."""
    latencies = sorted(r.latency_samples for r in runs if r.latency_samples is not None)
    outcomes = Counter(r.outcome for r in runs)

    def percentile_ms(q: float) -> float | None:
        if not latencies:
            return None
        return float(np.percentile(np.asarray(latencies, dtype=float), q)) * ts * 1000.0

    return {
        "runs": len(runs),
        "breaches": sum(r.max_true_force_n > force_limit_n for r in runs),
        "undetected": sum(r.undetected for r in runs),
        "max_true_force_n": max(r.max_true_force_n for r in runs),
        "latency_ms_p50": percentile_ms(50.0),
        "latency_ms_p99": percentile_ms(99.0),
        "latency_samples": {
            "median": statistics.median(latencies) if latencies else None,
            "max": max(latencies) if latencies else None,
        },
        "budget_samples": runs[0].budget_samples,
        "unobservable": sum(not r.observable for r in runs),
        "below_threshold": sum(r.below_threshold for r in runs),
        "outcomes": {name: outcomes[name] for name in OUTCOMES if outcomes[name]},
        "measure": HARDWARE_MEASURE.get(runs[0].kind),
    }


@dataclass
class CampaignResult:
    """Every run of a campaign and its summary."""

    runs: list[CampaignRun]
    baseline_successes: int
    baseline_runs: int
    force_limit_n: float
    wall_s: float
    mode: str
    seed: int
    envelope: str = "full"
    measures: tuple[str, ...] = ()
    control_period_s: float = 0.001
    without: list[CampaignRun] | None = None

    def rows(self) -> dict[str, list[Any]]:
        """One column per field, one row per fault of a run (for Parquet)."""
        columns: dict[str, list[Any]] = {}
        for run in self.runs + (self.without or []):
            for key, value in asdict(run).items():
                columns.setdefault(key, []).append(value)
            columns.setdefault("breach", []).append(run.max_true_force_n > self.force_limit_n)
            columns.setdefault("detected_in_budget", []).append(run.detected_in_budget)
        return columns

    def summary(self) -> dict[str, Any]:
        """The summary printed by ``headmotion faults --json``."""
        by_kind: dict[str, Any] = {}
        for kind in FAULT_KINDS:
            runs = [r for r in self.runs if r.kind == kind]
            if not runs:
                continue
            by_kind[kind] = kind_summary(runs, self.force_limit_n, self.control_period_s)
            without = [r for r in self.without or [] if r.kind == kind]
            if without:
                by_kind[kind]["without_measure"] = kind_summary(
                    without, self.force_limit_n, self.control_period_s
                )
        procedures: dict[int, CampaignRun] = {}
        for r in self.runs:  # one entry per procedure: the breach is the run's
            procedures.setdefault(r.run, r)
        return {
            "runs": len(procedures),
            "faults": len(self.runs),
            "envelope": self.envelope,
            "with": list(self.measures),
            "breaches": sum(r.max_true_force_n > self.force_limit_n for r in procedures.values()),
            "non_finite_commands": sum(r.non_finite_commands > 0 for r in procedures.values()),
            "out_of_range_commands": sum(r.out_of_range_commands > 0 for r in procedures.values()),
            "undetected": sum(r.undetected for r in self.runs),
            "unobservable": sum(not r.observable for r in self.runs),
            "wall_s": self.wall_s,
            "by_kind": by_kind,
            "force_limit_n": self.force_limit_n,
            "mode": self.mode,
            "seed": self.seed,
            "baseline_successes": self.baseline_successes,
            "baseline_runs": self.baseline_runs,
        }


def fault_window(
    spans: dict[str, tuple[float, float]], kind: str, step: str
) -> tuple[float, float] | None:
    """The time window of ``step`` in a baseline run where ``kind`` may be drawn."""
    states = [s for s in STEP_STATES[step] if kind != "startle" or s in CONTACT_STATES]
    present = [spans[s] for s in states if s in spans]
    if not present:
        return None
    return min(a for a, _ in present), max(b for _, b in present)


def draw_fault(
    config: Config,
    rng: np.random.Generator,
    kind: str,
    window: tuple[float, float],
    envelope: str = "nominal",
) -> Fault:
    """A fault of ``kind`` at a uniform time in ``window`` with a drawn magnitude."""
    if envelope == "full":
        low, high = config.faults.envelope_range(kind)
        magnitude = float(np.exp(rng.uniform(math.log(low), math.log(high))))
        if kind in COUNT_KINDS:
            magnitude = float(max(round(magnitude), 1))
    else:
        low, high = config.faults.magnitude_range(kind)
        if kind in COUNT_KINDS:
            magnitude = float(rng.integers(round(low), round(high) + 1))
        else:
            magnitude = float(rng.uniform(low, high))
    if kind in SIGNED_KINDS and rng.random() < 0.5:
        magnitude = -magnitude
    rise = 0.0
    if kind == "startle":
        rise_low, rise_high = config.faults.startle_rise_s
        if envelope == "full":
            rise = float(rng.uniform(rise_low, rise_high))
        else:
            top = config.faults.startle_speed_fraction * config.stage.top_speed_mm_s
            shortest = math.pi * abs(magnitude) / (2.0 * top)
            if shortest > rise_high:  # too big to outrun in any allowed rise time: shrink it
                magnitude = math.copysign(2.0 * top * rise_high / math.pi, magnitude)
                shortest = rise_high
            rise = float(rng.uniform(max(rise_low, shortest), rise_high))
    time_s = float(rng.uniform(*window))
    return Fault(kind, time_s, magnitude, rise)


def _draw_in_baseline(
    config: Config,
    rng: np.random.Generator,
    kind: str,
    spans: dict[str, tuple[float, float]],
    envelope: str,
) -> tuple[Fault, str]:
    letters = [step for step in STEP_STATES if fault_window(spans, kind, step) is not None]
    if not letters:  # a baseline that never touched: a startle anywhere in it
        letters = ["a"]
        window = (0.0, max(b for _, b in spans.values()))
    step = letters[int(rng.integers(len(letters)))]
    window = fault_window(spans, kind, step) or (0.0, max(b for _, b in spans.values()))
    return draw_fault(config, rng, kind, window, envelope), step


def run_campaign(
    config: Config,
    runs: int,
    seed: int = 1,
    mode: Mode = Mode.FORCE_DOB,
    head_motion: HeadMotion | None = None,
    on_progress: Callable[[str, int, int], None] | None = None,
    envelope: str = "full",
    measures: tuple[str, ...] = (),
) -> CampaignResult:
    """Run ``runs`` procedures, each with drawn faults, and summarise them.

    ``on_progress(phase, done, total)`` is called after each chunk, with phase ``baseline``,
    ``faults`` or ``without``. With ``measures``, the runs whose faults need one of them
    (:data:`HARDWARE_MEASURE`) are run again without it, and reported beside.
    """
    if envelope not in ENVELOPES:
        raise UserError(f"--envelope {envelope!r}: allowed: {', '.join(ENVELOPES)}")
    started = time.perf_counter()
    fitted = with_measures(config, measures)
    motion = (
        head_motion if head_motion is not None else parse_head_motion(config.procedure.head_motion)
    )
    rng = np.random.default_rng(seed)
    seeds = rng.integers(1, 2**31 - 1, size=runs)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=runs)
    full = envelope == "full"
    kind_list = FAULT_KINDS if full else NOMINAL_KINDS
    kinds = rng.choice(len(kind_list), size=runs)
    step_draws = rng.random(size=runs)
    fault_rngs = [np.random.default_rng([seed, i]) for i in range(runs)]

    def progress(phase: str) -> Callable[[int], None]:
        return lambda done: on_progress(phase, done, runs) if on_progress else None

    configs: list[Config] = []
    motions: list[HeadMotion] = []
    labels: list[str] = []
    pool = envelope_motions(config, config.procedure.timeout_s + 15.0) if full else []
    for i in range(runs):
        if full and head_motion is None:
            run_config, run_motion, label = draw_conditions(fitted, fault_rngs[i], pool)
        else:
            run_config, run_motion, label = fitted, motion, motion.label
        configs.append(run_config)
        motions.append(with_phase(run_motion, float(phases[i])))
        labels.append(label)
    baseline = run_procedures(
        fitted,
        [
            ProcedureScenario.build(configs[i], mode, motions[i], (), int(seeds[i]))
            for i in range(runs)
        ],
        on_chunk=progress("baseline"),
    )
    drawn: list[list[tuple[Fault, str]]] = []
    for i in range(runs):
        kind = kind_list[int(kinds[i])]
        spans = state_spans(baseline[i].events, baseline[i].duration_s)
        if full:
            faults = [_draw_in_baseline(config, fault_rngs[i], kind, spans, envelope)]
            if fault_rngs[i].random() < PAIR_FRACTION:
                other = FAULT_KINDS[int(fault_rngs[i].integers(len(FAULT_KINDS)))]
                faults.append(_draw_in_baseline(config, fault_rngs[i], other, spans, envelope))
        else:
            letters = [s for s in STEP_STATES if fault_window(spans, kind, s) is not None]
            step = letters[min(int(step_draws[i] * len(letters)), len(letters) - 1)]
            window = fault_window(spans, kind, step)
            assert window is not None
            faults = [(draw_fault(config, fault_rngs[i], kind, window), step)]
        drawn.append(faults)
    observe = (OBSERVE_STILL_S, OBSERVE_AFTER_FAULT_S) if full else None

    def run_all(indices: list[int], phase: str, strip: tuple[str, ...] = ()) -> list[CampaignRun]:
        scenarios = []
        for i in indices:
            run_config = configs[i]
            if strip:
                fitted_safety = run_config.safety
                safety = fitted_safety.model_copy(
                    update={
                        "second_sensor": "second-sensor" not in strip
                        and fitted_safety.second_sensor,
                        "breakaway": "breakaway" not in strip and fitted_safety.breakaway,
                    }
                )
                run_config = run_config.model_copy(update={"safety": safety})
            faults = [f for f, _ in drawn[i]]
            scenarios.append(
                ProcedureScenario.build(run_config, mode, motions[i], faults, int(seeds[i]))
            )
        results = run_procedures(fitted, scenarios, on_chunk=progress(phase), observe=observe)
        return [
            campaign_run
            for i, result in zip(indices, results, strict=True)
            for campaign_run in _score(
                config, configs[i], i, seeds, phases, labels, drawn, result, strip
            )
        ]

    campaign_runs = run_all(list(range(runs)), "faults")
    without: list[CampaignRun] | None = None
    if measures:
        needing = [
            i
            for i in range(runs)
            if any(HARDWARE_MEASURE.get(f.kind) in measures for f, _ in drawn[i])
        ]
        without = run_all(needing, "without", measures)
        without = [r for r in without if HARDWARE_MEASURE.get(r.kind) in measures]
    return CampaignResult(
        runs=campaign_runs,
        baseline_successes=sum(r.success for r in baseline),
        baseline_runs=runs,
        force_limit_n=config.supervisor.force_limit_n,
        wall_s=time.perf_counter() - started,
        mode=mode.label,
        seed=seed,
        envelope=envelope,
        measures=measures,
        control_period_s=config.simulation.control_period_s,
        without=without,
    )


def _score(
    config: Config,
    run_config: Config,
    i: int,
    seeds: NDArray[np.int64],
    phases: NDArray[np.float64],
    labels: list[str],
    drawn: list[list[tuple[Fault, str]]],
    result: ProcedureResult,
    stripped: tuple[str, ...],
) -> list[CampaignRun]:
    budgets = config.faults.detection_budget_samples
    if result.final_state == "DONE":
        outcome = "completed" if result.success else "completed-criteria-broken"
    else:
        outcome = result.final_state
    label = " ".join(f.label for f, _ in drawn[i])
    runs = []
    for j, (fault, step) in enumerate(drawn[i]):
        detection = result.detections[j]
        runs.append(
            CampaignRun(
                run=i,
                seed=int(seeds[i]),
                phase_rad=float(phases[i]),
                conditions=labels[i],
                kind=fault.kind,
                step=step,
                time_s=fault.time_s,
                magnitude=fault.magnitude,
                rise_s=fault.rise_s,
                faults=label,
                observable=detection.observable,
                below_threshold=fault_size(fault) < detection_threshold(run_config, fault.kind),
                detected_s=detection.detected_s,
                latency_samples=detection.latency_samples,
                budget_samples=budgets[fault.kind],
                outcome=outcome,
                success=result.success,
                reason=result.reason,
                max_true_force_n=result.max_true_force_n,
                non_finite_commands=result.non_finite_commands,
                out_of_range_commands=result.out_of_range_commands,
                measures="none" if stripped else "as fitted",
            )
        )
    return runs
