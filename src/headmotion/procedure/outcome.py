"""The outcome of a procedure, decided once for the simulator, the campaigns and the runtime.

A procedure's outcome is read from the device controller's state (:mod:`.controller`):

* **finished** (:func:`finished`): the procedure has ended (DONE or FAILED) and the device is
  at rest in its final state; a RETRACT still backing away is not at rest. A procedure that
  has FAILED while the supervisor is still ARMED has ended too: there is no safe state left to
  settle (the controller trips on a failure in the same sample, so this is a state the
  controller never leaves a sample in, but the simulator and the runtime decide it alike);
* **state names** (:func:`state_name`): the procedure's state while the supervisor is ARMED,
  else the supervisor's safe state;
* **events** (:func:`event`, :class:`ProcedureEvent`): a sample is an event when the procedure
  state or the supervisor mode changed, or an alarm was raised that was not raised the sample
  before;
* **success and reason** (:func:`device_verdict`): what the device itself can tell, from its
  own criteria; the simulator adds the checks only the truth allows
  (:mod:`headmotion.sim.procedure`);
* **step spans** (:func:`step_spans`, :func:`state_spans`): when each of the paper's steps
  (a)-(e), or each procedure state, ran.

The per-sample parts (:func:`finished`, :func:`event`) are compiled, for the procedure kernel;
the runtime's loop calls the same functions from Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.layout import packed
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.procedure.controller import STATE


class EventRow(NamedTuple):
    """One row of an event log: field sizes."""

    step: int = 1  # the control step
    procedure_state: int = 1
    supervisor_state: int = 1
    alarms: int = 1  # the alarm bits newly raised


EVENT, N_EVENT = packed(EventRow)
MAX_EVENTS = 512
"""Rows of the procedure kernel's event log; beyond them events are counted, not kept."""

HELD = "held the contact force to the end"
"""The reason of a successful hold-force run (``headmotion run --hold-force``)."""
CRITERIA_BROKEN = "the device's own success criteria were broken during (c)-(d)"


@njit(cache=True, inline="always", error_model="numpy")
def finished(s: NDArray[np.float64]) -> bool:
    """Whether the procedure has ended and the device is at rest in its final state.

    Parameters
    ----------
    s
        The device controller's state (:class:`~headmotion.procedure.controller.ControllerState`).

    Returns
    -------
    bool
        True once DONE or FAILED, unless a RETRACT is still short of its target, a re-touch
        is to follow it, or it runs with the force unknown (the controlled stop follows it).
    """
    step = int(s[STATE.procedure + steps.STATE.step])
    if step != steps.DONE and step != steps.FAILED:
        return False
    supervisor = STATE.supervisor
    if sup.stopping(s, supervisor):  # DISABLE's open-loop retract is still under way
        return False
    if int(s[supervisor + sup.STATE.mode]) == sup.RETRACT:
        if s[STATE.procedure + steps.STATE.recovery] == steps.RECOVERY_PENDING:
            return False  # a re-touch is to follow (procedure.max_recoveries)
        if not sup.force_known(s, supervisor):
            return False  # done, the controlled stop follows (supervisor.retract_timed_out)
        reference = s[supervisor + sup.STATE.retract_reference]
        return reference <= s[supervisor + sup.STATE.retract_target]
    return True


@njit(cache=True, inline="always", error_model="numpy")
def event(
    previous_step: int,
    previous_mode: int,
    previous_alarms: int,
    step: int,
    mode: int,
    alarms: int,
) -> tuple[bool, int]:
    """Whether a sample is an event, and the alarms it newly raised.

    Parameters
    ----------
    previous_step, previous_mode, previous_alarms
        The procedure state, supervisor mode and alarm bits of the sample before (-1, -1, 0
        before the first).
    step, mode, alarms
        Those of this sample.

    Returns
    -------
    changed, new_alarms
        Whether the state or the mode changed or an alarm was newly raised, and those alarms'
        bits.
    """
    new_alarms = alarms & ~previous_alarms
    changed = step != previous_step or mode != previous_mode or new_alarms != 0
    return changed, new_alarms


@njit(cache=True, inline="always", error_model="numpy")
def log_event(
    events: NDArray[np.float64], n: int, k: int, step: int, mode: int, new_alarms: int
) -> int:
    """Write one event row, if the log has room.

    Parameters
    ----------
    events
        The log (rows of :class:`EventRow`).
    n
        Rows written so far (and beyond the log's length, rows lost).
    k
        The control step.
    step, mode, new_alarms
        The procedure state, the supervisor mode and the newly raised alarm bits.

    Returns
    -------
    int
        ``n + 1``.
    """
    if n < events.shape[0]:
        events[n, EVENT.step] = k
        events[n, EVENT.procedure_state] = step
        events[n, EVENT.supervisor_state] = mode
        events[n, EVENT.alarms] = new_alarms
    return n + 1


def state_name(step: int, mode: int) -> str:
    """The device's state as the outputs name it.

    Parameters
    ----------
    step
        The procedure state (:data:`~headmotion.procedure.steps.STATE_NAMES`).
    mode
        The supervisor mode (:data:`~headmotion.procedure.supervisor.MODE_NAMES`).

    Returns
    -------
    str
        The procedure state while ARMED, else the safe state.
    """
    return steps.STATE_NAMES[step] if mode == sup.ARMED else sup.MODE_NAMES[mode]


@dataclass
class ProcedureEvent:
    """A change of state or a new alarm."""

    t_s: float
    state: str
    alarm: str

    def as_dict(self) -> dict[str, Any]:
        """The event as ``headmotion procedure --json`` prints it.

        Returns
        -------
        dict
            ``t_s``, ``state`` and ``alarm``.
        """
        return {"t_s": self.t_s, "state": self.state, "alarm": self.alarm}


def step_time(steps: float, ts: float) -> float:
    """The time of ``steps`` control periods of ``ts`` s, as the nearest double to the decimal.

    Parameters
    ----------
    steps
        A count of control periods.
    ts
        The control period, s.

    Returns
    -------
    float
        ``steps / rate`` for a whole rate in Hz, so 45 periods of 1 ms are 0.045 s, not the
        0.045000000000000005 that ``45 * 0.001`` gives; ``steps * ts`` otherwise.
    """
    rate = round(1.0 / ts)
    return steps / rate if rate * ts == 1.0 else steps * ts


def reason_text(code: int, cause: int) -> str:
    """Why a procedure ended, in words.

    Parameters
    ----------
    code
        The procedure's reason code (:data:`~headmotion.procedure.steps.REASONS`).
    cause
        The alarm bits that tripped the supervisor's safe state.

    Returns
    -------
    str
        The reason; a supervisor stop names the alarms that caused it.
    """
    reason = steps.REASONS[code]
    causes = sup.alarm_names(cause)
    if code == steps.REASON_SAFETY and causes:
        reason += f": {', '.join(causes)}"
    return reason


@dataclass(frozen=True)
class Verdict:
    """What the device itself can tell of a procedure's end."""

    procedure_state: str
    supervisor_state: str
    final_state: str
    cause: list[str]
    success: bool
    reason: str


def device_verdict(state: NDArray[np.float64], hold_force: bool = False) -> Verdict:
    """The outcome of a procedure as the device sees it, from its controller's state.

    Parameters
    ----------
    state
        The device controller's state at the end
        (:class:`~headmotion.procedure.controller.ControllerState`).
    hold_force
        The procedure held the contact force at SETTLE (``headmotion run --hold-force``):
        success is then having held it, with no trip other than the operator's.

    Returns
    -------
    Verdict
        The state names, the supervisor's cause, success and the reason.
    """
    ps = state[STATE.procedure : STATE.procedure + steps.N_STATE]
    ss = state[STATE.supervisor : STATE.supervisor + sup.N_STATE]
    step, mode = int(ps[steps.STATE.step]), int(ss[sup.STATE.mode])
    cause = int(ss[sup.STATE.cause])
    code = int(ps[steps.STATE.reason])
    if hold_force:
        success = ps[steps.STATE.held] != 0.0 and cause & ~sup.ALARM.operator == 0
        reason = HELD if success else reason_text(code, cause)
    elif step != steps.DONE:
        success, reason = False, reason_text(code, cause)
    elif ps[steps.STATE.success] == 0.0:
        success, reason = False, CRITERIA_BROKEN
    else:
        success, reason = True, steps.REASONS[steps.REASON_NONE]
    return Verdict(
        procedure_state=steps.STATE_NAMES[step],
        supervisor_state=sup.MODE_NAMES[mode],
        final_state=state_name(step, mode),
        cause=sup.alarm_names(cause),
        success=bool(success),
        reason=reason,
    )


def events_from_rows(rows: NDArray[np.float64], control_period_s: float) -> list[ProcedureEvent]:
    """The event log of the procedure kernel as events.

    Parameters
    ----------
    rows
        The kernel's event rows (:class:`EventRow`), as many as it wrote.
    control_period_s
        The control period, s.

    Returns
    -------
    list of ProcedureEvent
        One per row.
    """
    return [
        ProcedureEvent(
            step_time(float(row[EVENT.step]), control_period_s),
            state_name(int(row[EVENT.procedure_state]), int(row[EVENT.supervisor_state])),
            ",".join(sup.alarm_names(int(row[EVENT.alarms]))),
        )
        for row in rows
    ]


def step_spans(
    rows: NDArray[np.float64], control_period_s: float, end_s: float
) -> dict[str, tuple[float, float]]:
    """When each of the paper's steps (a)-(e) ran, from the kernel's event rows.

    Parameters
    ----------
    rows
        The kernel's event rows (:class:`EventRow`).
    control_period_s
        The control period, s.
    end_s
        When the run ended, s.

    Returns
    -------
    dict
        Step letter to ``(start, stop)`` in s: each step lasts from its first event while
        ARMED to the next step's first event (the last one to ``end_s``).
    """
    starts: dict[str, float] = {}
    for row in rows:
        letter = steps.STEP_LETTERS[int(row[EVENT.procedure_state])]
        if letter and int(row[EVENT.supervisor_state]) == sup.ARMED:
            starts.setdefault(letter, step_time(float(row[EVENT.step]), control_period_s))
    letters = sorted(starts)
    spans = {}
    for i, letter in enumerate(letters):
        stop = starts[letters[i + 1]] if i + 1 < len(letters) else end_s
        spans[letter] = (starts[letter], stop)
    return spans


def state_spans(events: Sequence[ProcedureEvent], end_s: float) -> dict[str, tuple[float, float]]:
    """When each procedure state ran: from its first entry to the next change.

    Parameters
    ----------
    events
        A procedure's events, in order.
    end_s
        When the run ended, s.

    Returns
    -------
    dict
        Procedure state name to ``(start, stop)`` in s, for the states that lasted.
    """
    changes: list[ProcedureEvent] = []
    for item in events:
        if not changes or item.state != changes[-1].state:
            changes.append(item)
    times = [e.t_s for e in changes[1:]] + [end_s]
    spans: dict[str, tuple[float, float]] = {}
    for item, end in zip(changes, times, strict=True):
        if item.state in steps.STATE_NAMES and item.state not in spans and end > item.t_s:
            spans[item.state] = (item.t_s, end)
    return spans
