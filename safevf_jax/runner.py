"""Runs a trainer for many seeds at once, in jitted chunks, with a progress bar.

A chunk is a fixed number of update periods, so every chunk has the same
shape and the chunk function compiles once. Between chunks the driver shows
progress, calls ``on_chunk`` (evaluation) and writes checkpoints; given
checkpoints from an earlier, interrupted call, it goes on from the latest.
"""

from __future__ import annotations

import signal
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from safevf_jax import sharding
from safevf_jax.checkpoint import ChunkCheckpoints
from safevf_jax.train import Trainer


def chunk_size(n_periods: int, wanted: int) -> int:
    """The largest divisor of ``n_periods`` that is at most ``wanted``, so that
    all chunks share one shape."""
    wanted = max(1, min(wanted, n_periods))
    return max(d for d in range(1, wanted + 1) if n_periods % d == 0)


def _record(metrics: list, evals: list) -> dict:
    """The run so far: metrics [seed, period] and evaluations [chunk, ...]."""
    record = {"metrics": {k: np.concatenate([m[k] for m in metrics], axis=1) for k in metrics[0]}}
    if evals:
        record["evals"] = {k: np.stack([e[k] for e in evals]) for k in evals[0]}
    return record


def _split_record(record: dict):
    """The record's metrics and evaluations as the per-chunk lists the loop appends to."""
    metrics = [{k: np.asarray(v) for k, v in record["metrics"].items()}]
    stacked = record.get("evals", {})
    n = len(next(iter(stacked.values()))) if stacked else 0
    evals = [{k: np.asarray(v[i]) for k, v in stacked.items()} for i in range(n)]
    return metrics, evals


class _StopRequest:
    """Turns a first Ctrl-C into a request honoured between chunks, so that the
    state saved is a whole chunk's; a second Ctrl-C stops at once. (A Ctrl-C
    during a jitted chunk is only seen when the chunk returns anyway.)"""

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.requested = False

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        tqdm.write("Ctrl-C: saving a checkpoint after this chunk (Ctrl-C again to stop now)")

    def __enter__(self):
        if self.enabled:
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        if self.enabled:
            signal.signal(signal.SIGINT, self._previous)
        return False


def run_seeds(
    trainer: Trainer,
    states,
    *,
    chunk_periods: int,
    desc: str,
    on_chunk=None,
    disable_progress: bool = False,
    checkpoints: ChunkCheckpoints | None = None,
):
    """Advances every seed of ``states`` (leading seed axis) to the end, the
    seeds sharded over all devices.

    ``on_chunk(states, env_steps_done)`` runs after each chunk and returns
    None or a dict of arrays, the same shapes every chunk; they come back
    stacked, one row per chunk.

    With ``checkpoints``, the run starts from their latest checkpoint if there
    is one, and saves one every ``checkpoints.every_steps`` env steps, after the
    last chunk, and on Ctrl-C, which it then raises as KeyboardInterrupt.

    Returns ``(states, metrics, evals, wall_seconds)``: ``metrics`` maps each
    name to an array [seed, period], ``evals`` each name to [chunk, ...].
    """
    cfg = trainer.cfg
    per = chunk_size(trainer.n_periods, chunk_periods)
    run = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)))
    n_seeds = jax.tree.leaves(states)[0].shape[0]
    states = sharding.shard_seeds(states, n_seeds)
    collected, evals = [], []
    first_period = 0
    saved_at = None
    if checkpoints is not None and (restored := checkpoints.restore(states)) is not None:
        saved_at, states, record = restored
        first_period = saved_at // cfg.update_every
        collected, evals = _split_record(record)
    failures = sum(float(np.sum(m["failures"])) for m in collected)
    start = time.perf_counter()
    done = first_period * cfg.update_every
    with (
        tqdm(
            total=cfg.total_steps,
            initial=done,
            desc=desc,
            unit="step",
            disable=disable_progress or not sharding.is_primary(),
            dynamic_ncols=True,
        ) as bar,
        _StopRequest(enabled=checkpoints is not None) as stop,
    ):
        for first in range(first_period, trainer.n_periods, per):
            states, metrics = run(states, jnp.arange(first, first + per))
            metrics = sharding.to_host(metrics)
            collected.append(metrics)
            failures += float(np.sum(metrics["failures"]))
            done = (first + per) * cfg.update_every
            if on_chunk is not None and (out := on_chunk(states, done)) is not None:
                evals.append(sharding.to_host(out))
            due = first + per == trainer.n_periods or stop.requested
            if checkpoints is not None and (
                due or done - (saved_at or 0) >= checkpoints.every_steps
            ):
                checkpoints.save(done, states, _record(collected, evals))
                saved_at = done
            if stop.requested:
                raise KeyboardInterrupt
            diverged = np.concatenate([m["nonfinite"] for m in collected], axis=1).any(axis=1)
            rate = (
                (done - first_period * cfg.update_every) * n_seeds / (time.perf_counter() - start)
            )
            bar.set_postfix(
                seeds=n_seeds,
                steps_s=f"{rate:,.0f}",
                p=f"{float(np.nanmean(metrics['penalty'][:, -1])):.2f}",
                failures=int(failures),
                diverged=int(diverged.sum()),
                refresh=False,
            )
            bar.update(per * cfg.update_every)
    jax.block_until_ready(states)
    record = _record(collected, evals)
    return states, record["metrics"], record.get("evals", {}), time.perf_counter() - start
