"""``metrics.npz``: every phase's per-period metrics and evaluations, for plain numpy.

    m = numpy.load("runs/hovership-YYYYmmdd-HHMMSS/metrics.npz")
    m["lss/penalty"]        # [seed, period], the penalty p after each update period
    m["lss/env_steps"]      # [period], env steps done at each period's end
    m["sacpa/test_return"]  # [seed, evaluation], at the env steps m["sacpa/eval_steps"]

Per phase (``lss``, ``tlss``, ``sacpa``): penalty, q_loss (critic loss),
violation (fraction of sampled pairs that raise p), alpha, failures,
virtual_steps, interventions and episodes per period; the test episodes'
test_return, test_discounted_return, test_reached_goal and test_failed; LSS's
Q̂_V errors against a ground truth, when the study has one, and its maps.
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


def write_phase(run_dir: Path, name: str, arrays: dict) -> None:
    """Adds (or replaces) phase ``name``'s arrays, through a temporary file and
    a rename so that a kill mid-write leaves the previous file whole. Only the
    primary process writes."""
    if not sharding.is_primary():
        return
    others = {k: v for k, v in read(run_dir).items() if not k.startswith(f"{name}/")}
    path = Path(run_dir) / FILE
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez(f, **others, **{f"{name}/{k}": np.asarray(v) for k, v in arrays.items()})
    os.replace(tmp, path)
