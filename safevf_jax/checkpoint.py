"""Checkpoints: an orbax pytree plus a JSON that rebuilds its structure.

A learner checkpoint holds every seed's actor, critics, target critics,
optimizer states and penalty (leading seed axis), beside ``config.json`` with
the env name, the seed count and the ``TrainConfig``. Nothing is pickled.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from safevf_jax.config import TrainConfig

CONFIG_FILE = "config.json"
STATE_DIR = "state"


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or does not fit the run."""


def save_learner(
    path: Path, learner, *, cfg: TrainConfig, env_name: str, n_seeds: int, extra: dict | None = None
) -> Path:
    path = Path(path).absolute()
    path.mkdir(parents=True, exist_ok=False)
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(path / STATE_DIR, learner)
    checkpointer.wait_until_finished()
    meta = {"env": env_name, "seeds": n_seeds, "config": cfg.to_dict(), **(extra or {})}
    (path / CONFIG_FILE).write_text(json.dumps(meta, indent=2))
    return path


def read_meta(path: Path) -> dict:
    path = Path(path)
    meta_file = path / CONFIG_FILE
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    if not meta_file.is_file() or not (path / STATE_DIR).is_dir():
        raise CheckpointError(
            f"{str(path)!r} is not a learner checkpoint: it needs {CONFIG_FILE} and {STATE_DIR}/"
        )
    try:
        meta = json.loads(meta_file.read_text())
        TrainConfig.from_dict(meta["config"])
        int(meta["seeds"]), str(meta["env"])
    except (ValueError, KeyError, TypeError) as err:
        raise CheckpointError(
            f"{str(meta_file)!r} is not a valid checkpoint config: {err}"
        ) from err
    return meta


def load_learner(path: Path, abstract_learner):
    """Restores into the structure of ``abstract_learner`` (from ``jax.eval_shape``)."""
    path = Path(path).absolute()
    target = jax.tree.map(ocp.utils.to_shape_dtype_struct, abstract_learner)
    try:
        return ocp.StandardCheckpointer().restore(path / STATE_DIR, target)
    except Exception as err:  # orbax raises many types for truncated or mismatched files
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"cannot restore {str(path)!r}: {first_line}") from err
