"""The device's working process and its safety supervisor, compiled per sample.

* :mod:`~headmotion.procedure.supervisor`: screens every sample, detects faults, and owns the
  safe states HOLD, RETRACT and DISABLE;
* :mod:`~headmotion.procedure.steps`: the five-step procedure of Fig. 2 as a state machine;
* :mod:`~headmotion.procedure.controller`: both wrapped around the cascade as one per-sample
  function, :func:`~headmotion.procedure.controller.controller_sample`, which the simulator,
  the fault campaign and the runtime all call;
* :mod:`~headmotion.procedure.outcome`: how a procedure ended (finished, state names, events,
  success and reason, step spans), decided once for all of them.
"""
