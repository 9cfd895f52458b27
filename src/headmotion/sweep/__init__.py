"""Population sweeps: many scenarios drawn from one spec, run locally or on a Dask cluster.

* :mod:`headmotion.sweep.schema`: the spec file's tables (TOML) and their validation;
* :mod:`headmotion.sweep.plan`: the plan that turns a scenario index into its parameters,
  seed and config;
* :mod:`headmotion.sweep.check`: reading a spec and checking it before any work starts;
* :mod:`headmotion.sweep.metrics`: the metrics a row can hold;
* :mod:`headmotion.sweep.chunk`: one chunk of scenarios, built and run in the batched kernels;
* :mod:`headmotion.sweep.run`: the executors (in-process, Dask), chunk files and resume.

``summary.json`` and the figures are written by :mod:`headmotion.report.sweep`.
"""
