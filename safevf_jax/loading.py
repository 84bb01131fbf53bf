"""Loading a learner checkpoint back onto the devices, every seed sharded as in training.

``load_learner(path, phase)`` does it in one call. To check what a checkpoint
describes before restoring it, read ``checkpoint.read_meta`` of
``checkpoint_path(path, phase)`` and hand it to ``load_checkpoint``, which
reads ``config.json`` no more.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp

from safevf_jax import checkpoint
from safevf_jax.config import TrainConfig
from safevf_jax.sac import Learner, learner_init
from safevf_jax.sharding import SeedMap


@dataclasses.dataclass(frozen=True)
class LoadedLearner:
    """Every seed's learner from a checkpoint, with what its ``config.json`` says."""

    learner: Learner
    cfg: TrainConfig
    env_name: str
    n_seeds: int
    obs_size: int
    action_size: int
    path: Path


def checkpoint_path(path: Path, phase: str = "lss") -> Path:
    """``path`` itself, or a run folder's ``checkpoints/<phase>``."""
    path = Path(path)
    run_checkpoint = path / "checkpoints" / phase
    return run_checkpoint if run_checkpoint.is_dir() else path


def load_checkpoint(path: Path, meta: dict) -> LoadedLearner:
    """Every seed's learner of the learner checkpoint at ``path``, which
    ``meta`` (its ``checkpoint.read_meta``) describes.

    Raises ``CheckpointError`` for a state file that is missing, corrupt or
    truncated, or that orbax cannot restore.
    """
    path = Path(path)
    cfg = TrainConfig.from_dict(meta["config"])
    n_seeds, obs_size, act_size = meta["seeds"], meta["obs_size"], meta["action_size"]
    seeds = SeedMap(n_seeds)
    abstract = seeds.abstract(
        lambda k: learner_init(k, obs_size, act_size, cfg, cfg.hparams()),
        jnp.zeros((n_seeds, 2), jnp.uint32),
    )
    learner = checkpoint.restore_learner(path, meta, abstract)
    return LoadedLearner(learner, cfg, meta["env"], n_seeds, obs_size, act_size, path)


def load_learner(path: Path, phase: str = "lss") -> LoadedLearner:
    """Every seed's learner of a learner checkpoint, or of a run folder's
    ``phase``, sharded over the devices as the seeds are in training.

    Raises ``CheckpointError`` for a missing, incomplete or corrupt checkpoint.
    """
    path = checkpoint_path(path, phase)
    return load_checkpoint(path, checkpoint.read_meta(path))
