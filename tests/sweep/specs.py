"""Small sweep specs shared by the sweep tests, and a helper that writes one to a file."""

from __future__ import annotations

from pathlib import Path

from headmotion.sweep.check import load_spec
from headmotion.sweep.plan import SweepPlan

SIMULATION = """
[sweep]
samples = 2
seed = 5
chunk_size = 5

[fixed]
"experiment.duration_s" = 2.0
"experiment.window_start_s" = 0.5
head_motion = "sine:{head.frequency_hz}:1"

[grid]
mode = ["force", "force+dob"]
"membrane.stiffness_ratio" = [0.5, 1.0, 2.0]
"head.frequency_hz" = [0.1, 0.2]

[random]
"force_sensor.noise_std_n" = {distribution = "uniform", low = 0.0005, high = 0.002}
"head.phase_rad" = {distribution = "uniform", low = 0.0, high = 6.283185307179586}
"""
"""24 scenarios of 2 s: two modes, three membranes, two frequencies, two replicates."""

PROCEDURE = """
[sweep]
kind = "procedure"
samples = 3
seed = 2
chunk_size = 4
metrics = ["reason", "max_true_force_n", "engaged_max_relative_mm"]

[fixed]
head_motion = "sine:0.05:{head.amplitude_mm}"

[grid]
mode = ["force", "force+dob"]
"head.amplitude_mm" = [0.5, 1.0]

[random]
"membrane.stiffness_ratio" = {distribution = "uniform", low = 0.6, high = 1.4}
"dob.natural_frequency_hz" = {distribution = "choice", values = [3.0, 4.0]}
"head.phase_rad" = {distribution = "uniform", low = 0.0, high = 6.283185307179586}
"""
"""12 whole procedures whose configs differ in the membrane and the Q-filter."""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def plan_of(tmp_path: Path, text: str) -> SweepPlan:
    return load_spec(write(tmp_path, text))
