"""Population sweeps: many scenarios drawn from one spec, run locally or on a Dask cluster.

* :mod:`headmotion.sweep.spec`: the spec (TOML), its validation, and the plan that turns a
  scenario index into its parameters, seed and config;
* :mod:`headmotion.sweep.chunk`: one chunk of scenarios, built and run in the batched kernels;
* :mod:`headmotion.sweep.run`: the executors (in-process, Dask), chunk files and resume;
* :mod:`headmotion.sweep.report`: ``summary.json`` and the figures.
"""
