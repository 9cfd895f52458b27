"""Closed-loop simulation in time.

* :mod:`~headmotion.sim.plant`: the plant once (its layout, parameters, initial states and its
  per-period step), called by every simulator and by the simulated devices;
* :mod:`~headmotion.sim.kernel`: the compiled closed-loop kernel of the cascade and its batch;
* :mod:`~headmotion.sim.scenario`: scenarios built from a config, and their metrics;
* :mod:`~headmotion.sim.procedure`: whole procedures under the device controller, with faults.
"""
