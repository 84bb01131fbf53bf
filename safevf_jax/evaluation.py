"""Scoring a learned safety supervisor and a learned policy, per seed.

Every function here is for one seed; vmap it over the seed axis.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from safevf_jax import networks, safety_filter
from safevf_jax.action_search import ActionSearch
from safevf_jax.trees import where_tree


def viable_set_estimate(critic, obs_grid, action_grid, q: networks.QHat = networks.MIN_Q):
    """Q̂_V = {(s, a): q(s, a) > 0} on a grid: bool [n_s, n_a]; ``q`` reduces
    the members (by default to their minimum, min(Q1, Q2)), as in ``safety_filter``."""
    return safety_filter.safe_masks(critic, obs_grid, action_grid, q)


# The names of ``viable_set_errors``' figures, in order.
VIABLE_SET_ERRORS = ("misclassified", "rmse", "false_safe", "false_unsafe")


def viable_set_errors(q_hat, q_v):
    """Errors of Q̂_V against the brute-force Q_V, as fractions of the grid.

    ``misclassified`` is what the paper's eq. 5.3 calls RMSE and what the
    original code computes (the mean of |Q_V - Q̂_V|, no root); ``rmse`` is its
    square root. ``false_safe`` is the dangerous error: Q̂_V says viable and
    Q_V says not.
    """
    misclassified = jnp.mean(q_hat != q_v)
    values = (
        misclassified,
        jnp.sqrt(misclassified),
        jnp.mean(q_hat & ~q_v),
        jnp.mean(~q_hat & q_v),
    )
    return dict(zip(VIABLE_SET_ERRORS, values, strict=True))


class SupervisorRates(NamedTuple):
    """Fractions of the evaluation's steps."""

    empty_set: jax.Array
    misjudgment: jax.Array


class Episode(NamedTuple):
    """One test episode: its return, its discounted return, and whether it
    failed or reached an episode-ending goal."""

    ret: jax.Array
    discounted: jax.Array
    failed: jax.Array
    reached_goal: jax.Array


def empty_set_and_misjudgment(
    key, critic, env, search: ActionSearch, n_steps: int, *, q: networks.QHat = networks.MIN_Q
) -> SupervisorRates:
    """The paper's empty-set and misjudgment rates for one supervisor.

    From the env's initial state, each of ``n_steps`` steps takes a uniformly
    random candidate of ``search`` that Q̂_V (by ``q``) calls safe. A step
    with no safe candidate is an empty set; a "safe" action that leads to
    failure is a misjudgment. Either resets the episode. Returns both as
    fractions of ``n_steps``.
    """

    def step(carry, key):
        state = carry
        k_pick, k_reset = jax.random.split(key)
        k_pick, k_search = search.split(k_pick)
        candidates, cand_q = search.scored(
            k_search, lambda a: safety_filter.supervisor_q(critic, state.obs, a, q)
        )
        safe = cand_q > 0.0
        empty = ~safe.any()
        pick = jax.random.categorical(k_pick, jnp.where(safe, 0.0, -jnp.inf))
        nxt = env.step(state, candidates[jnp.where(empty, 0, pick)])
        misjudged = ~empty & (nxt.info["failed"] > 0)
        reset = empty | (nxt.done > 0)
        state = where_tree(reset, env.reset(k_reset), nxt)
        return state, (empty, misjudged)

    k0, k_steps = jax.random.split(key)
    _, (empty, misjudged) = jax.lax.scan(step, env.reset(k0), jax.random.split(k_steps, n_steps))
    return SupervisorRates(jnp.mean(empty), jnp.mean(misjudged))


def deterministic_episode(
    actor, env, key, n_steps: int, gamma, *, compute_dtype=jnp.float32
) -> Episode:
    """One episode of the deterministic policy, at most ``n_steps`` long."""

    def step(carry, _):
        state, alive, ret, disc_ret, discount, failed, goal = carry
        action = networks.actor_deterministic(actor, state.obs, compute_dtype)
        nxt = env.step(state, action)
        r = nxt.reward * alive
        failed = failed | (alive & (nxt.info["failed"] > 0))
        goal = goal | (alive & (nxt.info["goal"] > 0))
        alive = alive & (nxt.done == 0)
        return (nxt, alive, ret + r, disc_ret + discount * r, discount * gamma, failed, goal), None

    no = jnp.bool_(False)
    init = (env.reset(key), jnp.bool_(True), 0.0, 0.0, jnp.float32(1.0), no, no)
    (_, _, ret, disc_ret, _, failed, goal), _ = jax.lax.scan(step, init, None, length=n_steps)
    return Episode(ret, disc_ret, failed, goal)
