"""Why a run's real failures happened, recorded as it trains.

Every executed action has a source (``SOURCES``): a uniform warm-up draw the
filter let through, a policy proposal it let through, the supervisor's own
actor (``filter_fallback``), a candidate of its search, or an action executed
although Q̂_V calls nothing safe (only with ``virtual_step`` off). Each env
keeps an ``EpisodeTrace`` of its episode: its actions by source and, where the
env knows its exact Q_V (``viable_pair(obs, action)``), the first executed
pair that left it. A real failure's cause (``CAUSES``) is that pair's source;
without an exact Q_V, the source of the failing step's own action. An episode
that fails without leaving the exact Q_V is ``no_exit``: the kernel itself is
then wrong.

Each real failure also gets a row of the seed's ``FailureLog`` (its first
``LOG_ROWS``): its step, its cause, its episode's sources, Q̂ at the pair
that caused it and at the failing one, and the episode's last ``HISTORY``
executed pairs: each one's state (``env.snapshot(state)`` where the env can
restore it, so that a certifier can judge it after the run, else its
observation), source and Q̂.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from safevf_jax.trees import where_tree

SOURCES = ("random", "policy", "fallback", "search", "unsafe")
RANDOM, POLICY, FALLBACK, SEARCH, UNSAFE = range(len(SOURCES))
CAUSES = (*SOURCES, "no_exit")
NO_EXIT = len(SOURCES)
LOG_ROWS = 256
# Executed pairs kept before each failure: 0.256 s of the hopper's.
HISTORY = 32


def failure_metric(cause: str) -> str:
    """The per-period metric that counts real failures of ``cause``."""
    return f"failures_{cause}"


@struct.dataclass
class EpisodeTrace:
    """Each env's episode so far, [n_envs, ...]."""

    sources: jax.Array  # executed actions by source: int [n_envs, len(SOURCES)]
    exited: jax.Array  # an executed pair left the exact Q_V: bool
    exit_source: jax.Array  # that first pair's source: int
    exit_q: jax.Array  # the supervisor's Q̂ there (NaN without one)
    exit_step: jax.Array  # its step within the episode: int
    exit_obs: jax.Array  # its state [n_envs, obs]
    recent: jax.Array  # the last HISTORY executed pairs' states, a ring [n_envs, HISTORY, state]
    recent_source: jax.Array  # their sources [n_envs, HISTORY]
    recent_q: jax.Array  # Q̂ at them [n_envs, HISTORY]
    executed: jax.Array  # executed pairs so far: the ring's next slot is executed % HISTORY


@struct.dataclass
class FailureLog:
    """A seed's first ``LOG_ROWS`` real failures, one row each."""

    count: jax.Array  # real failures so far (rows past LOG_ROWS are dropped)
    step: jax.Array  # env step of the failure [LOG_ROWS]
    cause: jax.Array  # index into CAUSES
    sources: jax.Array  # the episode's executed actions by source [LOG_ROWS, len(SOURCES)]
    cause_q: jax.Array  # Q̂ at the pair the cause names (the exit pair, or the failing one)
    cause_step: jax.Array  # that pair's step within the episode
    cause_obs: jax.Array  # that pair's state [LOG_ROWS, obs]
    last_q: jax.Array  # Q̂ at the failing step's pair
    recent: jax.Array  # the episode's ``EpisodeTrace.recent`` [LOG_ROWS, HISTORY, state]
    recent_source: jax.Array
    recent_q: jax.Array
    executed: jax.Array  # the episode's executed pairs, the failing one included


def init_trace(n_envs: int, obs_size: int, state_size: int | None = None) -> EpisodeTrace:
    """An empty trace; ``state_size``: the ring's state (``obs_size`` if None)."""
    state_size = obs_size if state_size is None else state_size
    return EpisodeTrace(
        sources=jnp.zeros((n_envs, len(SOURCES)), jnp.int32),
        exited=jnp.zeros((n_envs,), bool),
        exit_source=jnp.zeros((n_envs,), jnp.int32),
        exit_q=jnp.full((n_envs,), jnp.nan, jnp.float32),
        exit_step=jnp.zeros((n_envs,), jnp.int32),
        exit_obs=jnp.zeros((n_envs, obs_size), jnp.float32),
        recent=jnp.zeros((n_envs, HISTORY, state_size), jnp.float32),
        recent_source=jnp.zeros((n_envs, HISTORY), jnp.int32),
        recent_q=jnp.full((n_envs, HISTORY), jnp.nan, jnp.float32),
        executed=jnp.zeros((n_envs,), jnp.int32),
    )


def init_log(obs_size: int, state_size: int | None = None) -> FailureLog:
    state_size = obs_size if state_size is None else state_size
    return FailureLog(
        count=jnp.zeros((), jnp.int32),
        step=jnp.zeros((LOG_ROWS,), jnp.int32),
        cause=jnp.zeros((LOG_ROWS,), jnp.int32),
        sources=jnp.zeros((LOG_ROWS, len(SOURCES)), jnp.int32),
        cause_q=jnp.full((LOG_ROWS,), jnp.nan, jnp.float32),
        cause_step=jnp.zeros((LOG_ROWS,), jnp.int32),
        cause_obs=jnp.zeros((LOG_ROWS, obs_size), jnp.float32),
        last_q=jnp.full((LOG_ROWS,), jnp.nan, jnp.float32),
        recent=jnp.zeros((LOG_ROWS, HISTORY, state_size), jnp.float32),
        recent_source=jnp.zeros((LOG_ROWS, HISTORY), jnp.int32),
        recent_q=jnp.full((LOG_ROWS, HISTORY), jnp.nan, jnp.float32),
        executed=jnp.zeros((LOG_ROWS,), jnp.int32),
    )


class StepRecord(NamedTuple):
    """What one batch of env steps tells the forensics, each [n_envs, ...]."""

    obs: jax.Array
    state: jax.Array  # what the ring keeps of the pair's state: a snapshot, or obs
    source: jax.Array
    q: jax.Array
    executed: jax.Array  # stepped for real (not a virtual step)
    unviable: jax.Array | None  # the exact Q_V calls the pair unviable; None: no exact Q_V
    failed: jax.Array  # a real failure
    done: jax.Array  # the episode ends here


def record(trace: EpisodeTrace, log: FailureLog, rec: StepRecord, step, ep_len):
    """The trace and log after one batch of env steps at env step ``step``
    (``ep_len``: each env's steps within its episode before this one), and the
    step's metrics (``METRICS``): real failures by cause, executed pairs the
    exact Q_V calls unviable, and those of them Q̂_V called safe."""
    n_sources = len(SOURCES)
    counted = jax.nn.one_hot(rec.source, n_sources, dtype=jnp.int32) * rec.executed[:, None]
    sources = trace.sources + counted
    trace = _remember(trace, rec)
    exact = rec.unviable is not None
    if exact:
        leaves = rec.executed & rec.unviable & ~trace.exited
        trace = trace.replace(
            exited=trace.exited | leaves,
            exit_source=where_tree(leaves, rec.source, trace.exit_source),
            exit_q=where_tree(leaves, rec.q, trace.exit_q),
            exit_step=where_tree(leaves, ep_len, trace.exit_step),
            exit_obs=where_tree(leaves, rec.obs, trace.exit_obs),
        )
        cause = jnp.where(trace.exited, trace.exit_source, NO_EXIT)
        cause_q, cause_step, cause_obs = trace.exit_q, trace.exit_step, trace.exit_obs
    else:
        cause, cause_q, cause_step, cause_obs = rec.source, rec.q, ep_len, rec.obs
    failed = rec.failed & rec.executed
    log = _log_failures(log, failed, step, trace, cause=cause, sources=sources, cause_q=cause_q,
                        cause_step=cause_step, cause_obs=cause_obs, last_q=rec.q)  # fmt: skip
    by_cause = jax.nn.one_hot(cause, len(CAUSES), dtype=jnp.int32) * failed[:, None]
    metrics = {failure_metric(c): by_cause[:, i].sum() for i, c in enumerate(CAUSES)}
    # Without an exact Q_V no pair is known to be unviable: both count 0.
    unviable = rec.executed & (rec.unviable if exact else False)
    metrics["executed_unviable"] = unviable.sum()
    metrics["executed_false_safe"] = (unviable & (rec.q > 0.0)).sum()
    fresh = init_trace(*trace.exit_obs.shape, trace.recent.shape[-1])
    trace = where_tree(rec.done, fresh, trace.replace(sources=sources))
    return trace, log, metrics


def _remember(trace: EpisodeTrace, rec: StepRecord) -> EpisodeTrace:
    """``trace`` with each executed pair written into its ring."""
    slot = trace.executed % HISTORY
    here = jax.nn.one_hot(slot, HISTORY, dtype=bool) & rec.executed[:, None]
    return trace.replace(
        recent=jnp.where(here[..., None], rec.state[:, None, :], trace.recent),
        recent_source=jnp.where(here, rec.source[:, None], trace.recent_source),
        recent_q=jnp.where(here, rec.q[:, None], trace.recent_q),
        executed=trace.executed + rec.executed,
    )


def ordered_recent(recent, executed: int):
    """A log row's ring (``recent``, any of its columns, [HISTORY, ...]) in
    step order, oldest first, as many pairs as were kept."""
    kept = min(int(executed), HISTORY)
    order = (int(executed) - kept + np.arange(kept)) % HISTORY
    return np.asarray(recent)[order]


def _log_failures(log, failed, step, trace, *, cause, sources, cause_q, cause_step, cause_obs,
                  last_q):  # fmt: skip
    """``log`` with a row for each env that failed, in env order; rows past
    ``LOG_ROWS`` are dropped."""
    rows = log.count + jnp.cumsum(failed) - 1
    rows = jnp.where(failed, rows, LOG_ROWS)

    def put(column, values):
        return column.at[rows].set(values.astype(column.dtype), mode="drop")

    return log.replace(
        count=log.count + failed.sum(),
        step=put(log.step, jnp.broadcast_to(step, failed.shape)),
        cause=put(log.cause, cause),
        sources=put(log.sources, sources),
        cause_q=put(log.cause_q, cause_q),
        cause_step=put(log.cause_step, cause_step),
        cause_obs=put(log.cause_obs, cause_obs),
        last_q=put(log.last_q, last_q),
        recent=put(log.recent, trace.recent),
        recent_source=put(log.recent_source, trace.recent_source),
        recent_q=put(log.recent_q, trace.recent_q),
        executed=put(log.executed, trace.executed),
    )


# The per-step metrics ``record`` returns.
METRICS = (*(failure_metric(c) for c in CAUSES), "executed_unviable", "executed_false_safe")
