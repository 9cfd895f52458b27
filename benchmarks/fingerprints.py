"""Fingerprints of the project's outputs, to show that a refactor changes no number.

Records, or checks against a recorded file, the sha256 of:

* ``headmotion reproduce --json``;
* ``headmotion compare --json``;
* ``headmotion faults --runs 200 --seed 7 --json``, less its wall time;
* the rows of a sweep's ``results.parquet`` (``examples/qfilter-membrane-map.toml``), in
  scenario order, less the columns that time the run;
* the commands the runtime's loop sends on a recorded ReplayDevice run (force+dob, the
  default head motion), as float64 bytes.

Usage::

    python benchmarks/fingerprints.py --record benchmarks/fingerprints-before.json
    python benchmarks/fingerprints.py --check benchmarks/fingerprints-before.json

``--check`` prints one line per output, ``same`` or ``DIFFERENT``, and exits 1 if any differs.
Run it on a quiet machine: it takes about two minutes on 2 cores with a warm numba cache.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TIMING_KEYS = {"wall_s", "elapsed_s", "scenarios_per_s"}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def headmotion_json(*args: str) -> Any:
    """Run ``headmotion ARGS --json`` and parse what it prints."""
    with tempfile.TemporaryDirectory() as out:
        completed = subprocess.run(
            [sys.executable, "-m", "headmotion", *args, "--json", "--out", out],
            capture_output=True,
            text=True,
            check=True,
            cwd=ROOT,
        )
    return json.loads(completed.stdout)


def without_timing(value: Any) -> Any:
    """``value`` with every key that times the run removed, recursively."""
    if isinstance(value, dict):
        return {k: without_timing(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [without_timing(v) for v in value]
    return value


def canonical(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, allow_nan=True).encode()


def sweep_rows() -> str:
    import pyarrow.parquet as pq

    with tempfile.TemporaryDirectory() as out:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "headmotion",
                "sweep",
                str(ROOT / "examples" / "qfilter-membrane-map.toml"),
                "--out",
                out,
            ],
            capture_output=True,
            check=True,
            cwd=ROOT,
        )
        table = pq.read_table(Path(out) / "results.parquet")
    columns = sorted(name for name in table.column_names if name not in TIMING_KEYS)
    rows = table.select(columns).to_pylist()
    rows.sort(key=lambda row: json.dumps(row, sort_keys=True, default=str))
    return sha256(canonical(rows))


def replay_commands() -> str:
    from headmotion.config import load_config
    from headmotion.control.cascade import Mode
    from headmotion.plant.head import parse_head_motion
    from headmotion.runtime.loop import SYNC_SAMPLES, run_loop
    from headmotion.sim.procedure import simulate_procedure

    try:  # where the replay device lives moved in issue 15
        from headmotion.runtime.devicesim import ReplayDevice
    except ImportError:  # the code before it, for the recorded fingerprints
        from headmotion.runtime.device import ReplayDevice  # type: ignore[no-redef,attr-defined]

    config = load_config()
    motion = parse_head_motion(config.procedure.head_motion)
    batch = simulate_procedure(config, Mode.FORCE_DOB, motion, record=True)
    n = 1 + int(np.count_nonzero(batch.column("t_s")))
    force = batch.column("force_measured_n")[:n]
    device = ReplayDevice(
        config.simulation.control_period_s,
        batch.column("t_s")[:n],
        batch.column("encoder_mm")[:n],
        np.nan_to_num(force),
        np.isfinite(force).astype(float),
        batch.column("cutter_mm")[:n],
    )
    # in lock-step the loop keeps no wall clock, so the run and its length are deterministic
    result = run_loop(device, config, Mode.FORCE_DOB, False, None, realtime=False, lockstep=True)
    sent = n - SYNC_SAMPLES - 1  # the prefix recorded before issue 15 (a real-time run's)
    assert result.samples - 1 >= sent, (result.samples, sent)
    return sha256(np.ascontiguousarray(device.commands[:sent], dtype=np.float64).tobytes())


def fingerprints() -> dict[str, str]:
    found: dict[str, str] = {}
    steps = {
        "reproduce --json": lambda: sha256(canonical(headmotion_json("reproduce"))),
        "compare --json": lambda: sha256(canonical(without_timing(headmotion_json("compare")))),
        "faults --runs 200 --seed 7 --json (less wall time)": lambda: sha256(
            canonical(without_timing(headmotion_json("faults", "--runs", "200", "--seed", "7")))
        ),
        "sweep qfilter-membrane-map results.parquet rows": sweep_rows,
        "runtime commands on a ReplayDevice run": replay_commands,
    }
    for name, step in steps.items():
        print(f"  {name} ...", file=sys.stderr, flush=True)
        found[name] = step()
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--record", type=Path, help="write the fingerprints to this file")
    group.add_argument("--check", type=Path, help="compare with the fingerprints in this file")
    args = parser.parse_args()
    found = fingerprints()
    if args.record:
        args.record.write_text(json.dumps(found, indent=2) + "\n")
        for name, digest in found.items():
            print(f"{digest}  {name}")
        return 0
    recorded = json.loads(args.check.read_text())
    differs = False
    for name, digest in found.items():
        same = recorded.get(name) == digest
        differs |= not same
        print(f"{'same     ' if same else 'DIFFERENT'}  {digest}  {name}")
    return 1 if differs else 0


if __name__ == "__main__":
    sys.exit(main())
