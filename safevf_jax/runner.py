"""Runs a trainer for many seeds at once, in jitted chunks, with a progress bar.

A chunk is a fixed number of update periods, so every chunk has the same
shape and the chunk function compiles once. Between chunks the driver shows
progress and calls ``on_chunk`` (evaluation, checkpoints).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from safevf_jax import sharding
from safevf_jax.train import Trainer


def chunk_size(n_periods: int, wanted: int) -> int:
    """The largest divisor of ``n_periods`` that is at most ``wanted``, so that
    all chunks share one shape."""
    wanted = max(1, min(wanted, n_periods))
    return max(d for d in range(1, wanted + 1) if n_periods % d == 0)


def run_seeds(
    trainer: Trainer,
    states,
    *,
    chunk_periods: int,
    desc: str,
    on_chunk=None,
    disable_progress: bool = False,
):
    """Advances every seed of ``states`` (leading seed axis) to the end, the
    seeds sharded over all devices.

    ``on_chunk(states, env_steps_done)`` runs after each chunk and its
    non-None returns are collected in order.

    Returns ``(states, metrics, chunk_results, wall_seconds)``; ``metrics``
    maps each name to a numpy array [seed, period].
    """
    cfg = trainer.cfg
    per = chunk_size(trainer.n_periods, chunk_periods)
    run = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)))
    n_seeds = jax.tree.leaves(states)[0].shape[0]
    states = sharding.shard_seeds(states, n_seeds)
    collected, results = [], []
    failures = 0.0
    start = time.perf_counter()
    with tqdm(
        total=cfg.total_steps, desc=desc, unit="step", disable=disable_progress, dynamic_ncols=True
    ) as bar:
        for first in range(0, trainer.n_periods, per):
            states, metrics = run(states, jnp.arange(first, first + per))
            metrics = jax.device_get(metrics)
            collected.append(metrics)
            failures += float(np.sum(metrics["failures"]))
            done = (first + per) * cfg.update_every
            if on_chunk is not None:
                out = on_chunk(states, done)
                if out is not None:
                    results.append(out)
            elapsed = time.perf_counter() - start
            bar.update(per * cfg.update_every)
            bar.set_postfix(
                seeds=n_seeds,
                steps_s=f"{done * n_seeds / elapsed:,.0f}",
                p=f"{float(np.mean(metrics['penalty'][:, -1])):.2f}",
                failures=int(failures),
            )
    jax.block_until_ready(states)
    metrics = {k: np.concatenate([m[k] for m in collected], axis=1) for k in collected[0]}
    return states, metrics, results, time.perf_counter() - start
