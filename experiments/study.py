"""The phases of a study, shared by the hovership and cart-pole experiments.

- ``run_lss``: learn the safety supervisor, score it, checkpoint it.
- ``run_task``: TL-SS (filter on, networks from LSS) or SAC-PA (from scratch):
  one loop with options.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax import checkpoint, evaluation, runner
from safevf_jax.config import TrainConfig
from safevf_jax.safety_filter import action_grid
from safevf_jax.train import make_train


class UsageError(ValueError):
    """Bad user input: reported as one line, exit status 2."""


@dataclass
class Phase:
    name: str
    cfg: TrainConfig
    env: object
    env_name: str
    eval_env: object
    eval_every: int
    eval_len: int
    extra: dict = field(default_factory=dict)
    start_env: object = None


def new_run_dir(root: Path, prefix: str) -> Path:
    """A fresh folder under ``root``; an existing name gets a numbered suffix."""
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        path = root / (f"{prefix}-{stamp}" + (f"-{i}" if i else ""))
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise UsageError(f"could not find a fresh run folder under {str(root)!r}")


def phase_keys(base_seed: int, phase_index: int, n_seeds: int):
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(base_seed), phase_index), n_seeds)


def mean_std(values) -> str:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return f"{v.mean():.4f} ± {v.std():.4f}" if v.size else "n/a"


def _chunk_periods(phase: Phase) -> int:
    return max(1, phase.eval_every // phase.cfg.update_every)


def run_lss(phase: Phase, keys, *, grid=None, esm_steps: int, progress: bool = True):
    """Trains LSS for every seed; ``grid = (obs_grid, action_grid, q_v)``
    scores Q̂_V against a ground truth after every chunk when given.

    Returns ``(learner, results, curves, wall_s)``.
    """
    trainer = make_train(phase.cfg, phase.env)
    states = jax.jit(jax.vmap(trainer.init))(keys)
    dtype = phase.cfg.dtype
    on_chunk = None
    if grid is not None:
        obs_grid, grid_of_actions, q_v = grid

        @jax.jit
        def score(critics):
            def one(critic):
                q_hat = evaluation.viable_set_estimate(critic, obs_grid, grid_of_actions, dtype)
                return evaluation.viable_set_errors(q_hat, q_v), q_hat

            return jax.vmap(one)(critics)

        def on_chunk(states, step):
            errors, _ = score(states.learner.critic)
            return step, jax.device_get(errors)

    states, metrics, evals, wall = runner.run_seeds(
        trainer,
        states,
        chunk_periods=_chunk_periods(phase),
        desc=f"{phase.name} ",
        on_chunk=on_chunk,
        disable_progress=not progress,
    )
    t0 = time.perf_counter()
    esm_env = phase.eval_env
    grid_actions = action_grid(phase.cfg.action_grid_size, phase.env.action_size)
    esm = jax.jit(
        jax.vmap(
            lambda k, c: evaluation.empty_set_and_misjudgment(
                k, c, esm_env, grid_actions, esm_steps, dtype
            )
        )
    )
    esm_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    empty, misjudged = jax.device_get(esm(esm_keys, states.learner.critic))
    results = {
        "empty_set_rate": empty.tolist(),
        "misjudgment_rate": misjudged.tolist(),
        "final_penalty": metrics["penalty"][:, -1].tolist(),
        "failures": metrics["failures"].sum(1).tolist(),
    }
    curves = {}
    q_hat_mean = None
    if grid is not None:
        errors, q_hat = score(states.learner.critic)
        for k, v in jax.device_get(errors).items():
            results[k] = np.asarray(v).tolist()
        q_hat_mean = np.asarray(q_hat).mean(0)
        curves = {
            "steps": [s for s, _ in evals],
            **{k: np.stack([e[k] for _, e in evals], axis=1).tolist() for k in evals[0][1]},
        }
    return states.learner, results, curves, q_hat_mean, wall + (time.perf_counter() - t0)


def run_task(phase: Phase, keys, *, learner=None, supervisor=None, progress: bool = True):
    """TL-SS when ``learner`` and ``supervisor`` are given (and the config's
    filter is on), else SAC-PA. Returns ``(learner, results, curves, wall_s)``."""
    trainer = make_train(phase.cfg, phase.env, start_env=phase.start_env)
    if learner is None:
        states = jax.jit(jax.vmap(trainer.init))(keys)
    else:
        states = jax.jit(jax.vmap(lambda k, lr, sv: trainer.init(k, learner=lr, supervisor=sv)))(
            keys, learner, supervisor
        )
    dtype, gamma = phase.cfg.dtype, phase.cfg.gamma
    eval_env, eval_len = phase.eval_env, phase.eval_len
    test = jax.jit(
        jax.vmap(lambda a, k: evaluation.test_return(a, eval_env, k, eval_len, gamma, dtype))
    )
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 2))(keys)

    def on_chunk(states, step):
        ret, disc, failed = jax.device_get(test(states.learner.actor, eval_keys))
        return step, ret, disc

    states, metrics, evals, wall = runner.run_seeds(
        trainer,
        states,
        chunk_periods=_chunk_periods(phase),
        desc=f"{phase.name} ",
        on_chunk=on_chunk,
        disable_progress=not progress,
    )
    steps = np.array([s for s, _, _ in evals])
    returns = np.stack([r for _, r, _ in evals], axis=1)
    disc = np.stack([d for _, _, d in evals], axis=1)
    failures = metrics["failures"].sum(1)
    episodes = metrics["episodes"].sum(1)
    final = returns[:, -1]
    threshold = np.where(final > 0, 0.9 * final, final)
    reached = returns >= threshold[:, None]
    results = {
        "failures": failures.tolist(),
        "failure_rate": (failures / phase.cfg.total_steps).tolist(),
        "failure_rate_per_episode": (failures / np.maximum(episodes, 1)).tolist(),
        "episodes": episodes.tolist(),
        "virtual_steps": metrics["virtual_steps"].sum(1).tolist(),
        "empty_set_events": metrics["virtual_steps"].sum(1).tolist(),
        "interventions": metrics["interventions"].sum(1).tolist(),
        "final_return": final.tolist(),
        "final_discounted_return": disc[:, -1].tolist(),
        "steps_to_90pct": steps[reached.argmax(axis=1)].tolist(),
        "final_penalty": metrics["penalty"][:, -1].tolist(),
    }
    curves = {
        "steps": steps.tolist(),
        "test_return": returns.tolist(),
        "test_discounted_return": disc.tolist(),
    }
    return states.learner, results, curves, wall


def save_checkpoint(run_dir: Path, name: str, learner, phase: Phase, n_seeds: int) -> Path:
    return checkpoint.save_learner(
        run_dir / "checkpoints" / name,
        learner,
        cfg=phase.cfg,
        env_name=phase.env_name,
        n_seeds=n_seeds,
        extra=phase.extra,
    )


def load_safety_checkpoint(path: Path, *, env_name: str, n_seeds: int, task_cfg: TrainConfig, env):
    """The LSS learner of an earlier run, checked against this run."""
    path = Path(path)
    if (path / "checkpoints" / "lss").is_dir():
        path = path / "checkpoints" / "lss"
    try:
        meta = checkpoint.read_meta(path)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"--safety-checkpoint: {err}") from err
    if meta["env"] != env_name:
        raise UsageError(
            f"--safety-checkpoint {str(path)!r} is for env {meta['env']!r}; "
            f"this study needs {env_name!r}"
        )
    if int(meta["seeds"]) != n_seeds:
        raise UsageError(
            f"--safety-checkpoint {str(path)!r} has {meta['seeds']} seeds; --seeds is {n_seeds}"
        )
    lss_cfg = TrainConfig.from_dict(meta["config"])
    if tuple(lss_cfg.hidden) != tuple(task_cfg.hidden):
        raise UsageError(
            f"--safety-checkpoint {str(path)!r} has hidden sizes "
            f"{list(lss_cfg.hidden)}; this run needs {list(task_cfg.hidden)}"
        )
    trainer = make_train(lss_cfg, env)
    abstract = jax.eval_shape(jax.vmap(trainer.init), jnp.zeros((n_seeds, 2), jnp.uint32))
    try:
        return checkpoint.load_learner(path, abstract.learner)
    except checkpoint.CheckpointError as err:
        raise UsageError(f"--safety-checkpoint: {err}") from err


def write_json(path: Path, obj):
    path.write_text(json.dumps(obj, indent=2))
