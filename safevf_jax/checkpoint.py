"""Checkpoints, through orbax and JSON only (nothing is pickled).

- A learner checkpoint (the end of a phase) holds every seed's actor, critics,
  target critics, optimizer states and penalty (leading seed axis), beside
  ``config.json`` with the env name, the seed count, the ``TrainConfig`` and a
  checksum of every state file.
- ``ChunkCheckpoints`` hold a phase in progress, for resuming it.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from safevf_jax import provenance, sharding
from safevf_jax.config import TrainConfig

CONFIG_FILE = "config.json"
STATE_DIR = "state"


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or does not fit the run."""


def save_learner(
    path: Path, learner, *, cfg: TrainConfig, env_name: str, extra: dict | None = None
) -> Path:
    """Saves every seed's learner (leading seed axis) into a new folder
    ``path``; across hosts every process calls it (each writes its own seeds),
    and the primary writes ``config.json``, which records what rebuilds the
    networks: the env name, the seed count, the observation and action sizes
    and the ``TrainConfig``."""
    path = Path(path).absolute()
    first_layer, last_layer = learner.actor[0]["w"], learner.actor[-1]["w"]
    if sharding.is_primary():
        path.mkdir(parents=True, exist_ok=False)
    sharding.barrier(f"made {path}")
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(path / STATE_DIR, learner)
    checkpointer.wait_until_finished()
    sharding.barrier(f"saved {path}")
    if sharding.is_primary():
        meta = {
            "env": env_name,
            "seeds": int(first_layer.shape[0]),
            "obs_size": int(first_layer.shape[-2]),
            "action_size": int(last_layer.shape[-1]) // 2,
            "config": cfg.to_dict(),
            "sha256": _digests(path / STATE_DIR),
            "provenance": provenance.record(),
            **(extra or {}),
        }
        (path / CONFIG_FILE).write_text(json.dumps(meta, indent=2))
    sharding.barrier(f"described {path}")
    return path


def _digests(state_dir: Path) -> dict:
    return {
        str(f.relative_to(state_dir)): hashlib.sha256(f.read_bytes()).hexdigest()
        for f in sorted(state_dir.rglob("*"))
        if f.is_file()
    }


def _verify(path: Path, recorded: dict) -> None:
    """Compares the state files with the checksums recorded at save time, so
    that a truncated or corrupt checkpoint is refused before orbax reads it
    (orbax's failed parallel reads print tracebacks from its threads)."""
    found = _digests(path / STATE_DIR)
    for name, digest in recorded.items():
        if name not in found:
            raise CheckpointError(
                f"checkpoint {str(path)!r} is incomplete: {STATE_DIR}/{name} missing"
            )
        if found[name] != digest:
            raise CheckpointError(
                f"checkpoint {str(path)!r} is corrupt or truncated: {STATE_DIR}/{name} "
                "differs from the checksum recorded when it was saved"
            )


def read_meta(path: Path) -> dict:
    """The checkpoint's ``config.json``, every entry checked. The state files
    are checked against their checksums when they are restored."""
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
        # Each conversion raises on a missing or mistyped entry.
        TrainConfig.from_dict(meta["config"])
        meta["seeds"], meta["env"] = int(meta["seeds"]), str(meta["env"])
        meta["obs_size"], meta["action_size"] = int(meta["obs_size"]), int(meta["action_size"])
        meta["sha256"] = dict(meta["sha256"])
    except KeyError as err:
        raise CheckpointError(f"{str(meta_file)!r} has no {err.args[0]!r} entry") from err
    except (ValueError, TypeError) as err:
        raise CheckpointError(
            f"{str(meta_file)!r} is not a valid checkpoint config: {err}"
        ) from err
    return meta


# Files every complete orbax pytree checkpoint has; checking them first turns a
# half-deleted checkpoint into a clear error instead of orbax's background noise.
_ORBAX_FILES = ("_METADATA", "manifest.ocdbt")


def _check_complete(state_dir: Path, name: Path) -> None:
    missing = [f for f in _ORBAX_FILES if not (state_dir / f).is_file()]
    if missing:
        raise CheckpointError(
            f"checkpoint {str(name)!r} is incomplete: {', '.join(missing)} missing"
        )


def restore_learner(path: Path, meta: dict, abstract_learner):
    """Restores the checkpoint that ``meta`` (its ``read_meta``) describes into
    the structure of ``abstract_learner`` (shapes, dtypes and shardings, e.g.
    from ``SeedRunner.abstract``), once its state files match the checksums
    in ``meta``; ``config.json`` is not read again."""
    path = Path(path).absolute()
    _verify(path, meta["sha256"])
    target = jax.tree.map(ocp.utils.to_shape_dtype_struct, abstract_learner)
    try:
        return ocp.StandardCheckpointer().restore(path / STATE_DIR, target)
    except Exception as err:  # orbax raises many types for truncated or mismatched files
        raise CheckpointError(f"cannot restore {str(path)!r}: {_first_line(err)}") from err


class ChunkCheckpoints:
    """Checkpoints of a run in progress, written between chunks.

    Each holds every seed's train state (networks, optimizer states, penalty,
    replay buffer, env state, key) and the run's record so far: the per-period
    metrics and the per-chunk evaluations. orbax writes each into a temporary
    folder and renames it when complete, so a write that is killed leaves the
    previous checkpoint the latest; the last ``keep`` are kept.
    """

    def __init__(self, path: Path, *, every_steps: int, keep: int):
        if every_steps < 1 or keep < 1:
            raise ValueError(f"every_steps={every_steps}, keep={keep}: both must be >= 1")
        self.path = Path(path).absolute()
        self.every_steps = every_steps
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False)
        self._manager = ocp.CheckpointManager(self.path, options=options)

    def latest_step(self) -> int | None:
        """Env steps done at the latest complete checkpoint, or None."""
        return self._manager.latest_step()

    def save(self, steps_done: int, states, record: dict) -> None:
        self._manager.save(
            steps_done,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(_filled_leaves(states)),
                record=ocp.args.StandardSave(record),
            ),
        )
        self._manager.wait_until_finished()

    def restore(self, like_states):
        """``(steps_done, states, record)`` of the latest checkpoint, the states
        in the structure, dtypes and shardings of ``like_states``; None when
        there is none yet."""
        steps = sorted(self._manager.all_steps(), reverse=True)
        if not steps:
            return None
        target = [ocp.utils.to_shape_dtype_struct(x) for x in _filled_leaves(like_states)]
        errors = []
        # The newest that restores: an older one is kept for when the latest is damaged.
        for step in steps:
            try:
                for item in ("state", "record"):
                    _check_complete(self.path / str(step) / item, self.path / str(step))
                out = self._manager.restore(
                    step,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardRestore(target), record=ocp.args.StandardRestore()
                    ),
                )
                return step, _with_filled_leaves(like_states, out["state"]), out["record"]
            except Exception as err:  # orbax raises many types for truncated or mismatched files
                errors.append(f"step {step}: {_first_line(err)}")
        raise CheckpointError(
            f"cannot restore any checkpoint in {str(self.path)!r}: {'; '.join(errors)}"
        )


def _filled_leaves(tree) -> list:
    """The leaves of ``tree`` that hold data. orbax refuses zero-size arrays,
    which physics states have (MJX's ``Data`` for a model without actuator
    activations); they carry nothing to save."""
    return [x for x in jax.tree.leaves(tree) if x.size]


def _with_filled_leaves(like, filled: list):
    """``like`` with its data-holding leaves replaced by ``filled``, in order."""
    leaves, treedef = jax.tree.flatten(like)
    it = iter(filled)
    return jax.tree.unflatten(treedef, [next(it) if x.size else x for x in leaves])


def _first_line(err: Exception) -> str:
    """The gist of an orbax / tensorstore error: its first line, without the spec dump."""
    text = str(err).strip()
    text = text.splitlines()[0] if text else type(err).__name__
    return text.split(" [tensorstore_spec=")[0]
