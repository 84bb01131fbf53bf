"""``metrics.npz``: every phase's per-period metrics and evaluations, for plain numpy.

    m = numpy.load("runs/hovership-YYYYmmdd-HHMMSS/metrics.npz")
    m["lss/penalty"]        # [seed, period], the penalty p after each update period
    m["lss/env_steps"]      # [period], env steps done at each period's end
    m["sacpa/test_return"]  # [seed, evaluation], at the env steps m["sacpa/eval_steps"]

Per phase (``lss``, ``tlss``, ``sacpa``): the per-period metrics of
``metric_names.PERIOD``; the evaluations of ``metric_names.EVALUATIONS`` it
has (test episodes for the task phases, Q̂_V's errors against a ground truth
for LSS when the study has one); and what the study adds (LSS's Q̂_V maps).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from safevf_jax import sharding

FILE = "metrics.npz"


def read(run_dir: Path) -> dict[str, np.ndarray]:
    """Every array of the run's ``metrics.npz``; empty when there is none yet."""
    path = Path(run_dir) / FILE
    if not path.is_file():
        return {}
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def phase(arrays: dict, name: str) -> dict[str, np.ndarray]:
    """The arrays of phase ``name``, without its prefix."""
    prefix = f"{name}/"
    return {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}


def write(run_dir: Path, phases: dict[str, dict]) -> None:
    """Writes every phase's arrays, ``{phase: {name: array}}``, through a
    temporary file and a rename so that a kill mid-write leaves the previous
    file whole. Only the primary process writes."""
    if not sharding.is_primary():
        return
    path = Path(run_dir) / FILE
    tmp = path.with_name(path.name + ".tmp")
    arrays = {f"{p}/{k}": np.asarray(v) for p, named in phases.items() for k, v in named.items()}
    with tmp.open("wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)
