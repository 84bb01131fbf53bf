"""The TL-SS safety supervisor: the safe-action filter and the virtual step.

The supervisor is a frozen LSS critic; it calls (s, a) safe when its one Q
value there is above 0, its estimate of the viable set Q̂_V. That Q is ``q``
(a ``networks.QHat``): its members reduced by a quantile, 0 for their minimum
(the twin rule, min(Q1, Q2)).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

from safevf_jax import forensics, networks
from safevf_jax.action_search import ActionSearch


@custom_vmap
def any_over_batch(flag):
    """``flag``, or under ``vmap`` (at any depth) its ``any`` over the mapped
    axes, returned unbatched.

    A ``lax.cond`` on a batched predicate becomes a select that runs both
    branches; on this flag it stays a real cond, so a costly branch runs only
    when some seed (or env) needs it.
    """
    return flag


@any_over_batch.def_vmap
def _any_over_batch_rule(axis_size, in_batched, flag):
    (batched,) = in_batched
    return any_over_batch(jnp.any(flag, axis=0) if batched else flag), False


def supervisor_q(supervisor, obs, actions, q: networks.QHat = networks.MIN_Q):
    """The supervisor's ``q`` at (obs, a) for each row of ``actions`` [n, act]: [n]."""
    obs_b = jnp.broadcast_to(obs, (actions.shape[0], obs.shape[-1]))
    return q(supervisor, obs_b, actions)


def safe_mask(supervisor, obs, actions, q: networks.QHat = networks.MIN_Q):
    """Q̂_V membership of (obs, a) for each row of ``actions`` [n, act]: bool [n]."""
    return supervisor_q(supervisor, obs, actions, q) > 0.0


# States whose action grids are scored together by ``safe_masks``: its memory
# is this many states' hidden activations for every grid action (and every
# seed, under a seed vmap), not the whole batch's.
STATES_PER_BATCH = 2


def safe_masks(supervisor, obs, actions, q: networks.QHat = networks.MIN_Q):
    """``safe_mask`` for each row of ``obs`` [m, obs]: bool [m, n], a few states at a time."""
    return jax.lax.map(
        lambda o: safe_mask(supervisor, o, actions, q), obs, batch_size=STATES_PER_BATCH
    )


WHEN_EMPTY = ("proposal", "safest")


class Choice(NamedTuple):
    """The filter's pick at one state.

    ``action``: the action to execute. ``has_safe``: a proposal or a
    candidate is safe; False is the empty set. ``intervened``: the policy's
    own first sample was replaced. ``source``: how the action was chosen, a
    ``forensics.SOURCES`` index (a proposal counts as ``policy``). ``q``: the
    supervisor's Q̂ at (obs, action).
    """

    action: jax.Array
    has_safe: jax.Array
    intervened: jax.Array
    source: jax.Array
    q: jax.Array


def is_safe(q_values, margin: float = 0.0):
    """Q̂_V membership of Q values: above 0, or with a ``margin`` δ > 0 at least δ."""
    return q_values > 0.0 if margin == 0 else q_values >= margin


def filter_action(
    key,
    supervisor,
    obs,
    proposals,
    search: ActionSearch,
    *,
    logits_of,
    q: networks.QHat = networks.MIN_Q,
    when_empty: str = "proposal",
    fallback=None,
    margin: float = 0.0,
) -> Choice:
    """Picks a safe action as close to the policy as the supervisor allows.

    The first safe proposal (samples from the policy) is taken; else the
    ``fallback`` action [act] (e.g. the supervisor's own actor's), if given
    and safe. If neither is, a safe candidate of ``search`` is drawn with
    weights ``exp(logits_of(candidates))``, e.g. the policy's mass in each
    grid cell (``action_search.policy_grid_logits``). When nothing is safe,
    the empty set, the action is, by ``when_empty``, the policy's first
    proposal ("proposal": Alg. 2, line 6, which a virtual step records
    without executing it) or the candidate of highest ``q`` ("safest").
    Safe means ``is_safe`` with ``margin``.

    The search runs only at steps where some seed has nothing safe to take
    before it: it is most of the filter's matmuls and is rarely needed.
    """
    if when_empty not in WHEN_EMPTY:
        raise ValueError(f"when_empty={when_empty!r}: allowed {', '.join(WHEN_EMPTY)}")
    k_pick, k_search = search.split(key)
    n_policy = proposals.shape[0]
    if fallback is not None:
        proposals = jnp.concatenate([proposals, fallback[None]])
    prop_q = supervisor_q(supervisor, obs, proposals, q)
    prop_safe = is_safe(prop_q, margin)
    needed = any_over_batch(~prop_safe.any())

    def unscored():
        return jnp.full(search.size, -jnp.inf, jnp.float32)

    if search.is_grid:
        candidates = search.grid
        cand_q = jax.lax.cond(
            needed, lambda: supervisor_q(supervisor, obs, candidates, q), unscored
        )
    else:
        candidates, cand_q = jax.lax.cond(
            needed,
            lambda: search.scored(
                k_search, lambda a: supervisor_q(supervisor, obs, a, q), proposals
            ),
            lambda: (jnp.zeros((search.size, search.action_size)), unscored()),
        )
    cand_safe = is_safe(cand_q, margin)
    any_safe = cand_safe.any()
    logits = jnp.where(cand_safe, logits_of(candidates), -jnp.inf)
    pick = jax.random.categorical(k_pick, jnp.where(any_safe, logits, 0.0))
    if when_empty == "proposal":
        empty, empty_q = proposals[0], prop_q[0]
    else:
        empty, empty_q = candidates[jnp.argmax(cand_q)], jnp.max(cand_q)
    fell_back = jnp.where(any_safe, candidates[pick], empty)
    first = jnp.argmax(prop_safe)
    took_proposal = prop_safe.any()
    action = jnp.where(took_proposal, proposals[first], fell_back)
    proposal_source = jnp.where(first < n_policy, forensics.POLICY, forensics.FALLBACK)
    source = jnp.where(
        took_proposal,
        proposal_source,
        jnp.where(any_safe, forensics.SEARCH, forensics.UNSAFE),
    )
    chosen_q = jnp.where(took_proposal, prop_q[first], jnp.where(any_safe, cand_q[pick], empty_q))
    return Choice(action, took_proposal | any_safe, ~prop_safe[0], source, chosen_q)


def filter_actions(keys, supervisor, obs, proposals, search: ActionSearch, *, weights,
                   logits_of, fallback=None, **settings) -> Choice:  # fmt: skip
    """``filter_action`` at every row of a batch: ``keys``, ``obs``,
    ``proposals`` and ``weights`` (any pytree) [n, ...], ``fallback`` [n, act]
    or None; each row's candidates weighed by ``logits_of(its weights)``.
    ``settings`` are ``filter_action``'s (``q``, ``when_empty``, ``margin``)."""

    def one(key, o, props, w, fb):
        return filter_action(
            key, supervisor, o, props, search, logits_of=logits_of(w), fallback=fb, **settings
        )

    fb_axis = None if fallback is None else 0
    return jax.vmap(one, in_axes=(0, 0, 0, 0, fb_axis))(keys, obs, proposals, weights, fallback)


def any_safe(keys, supervisor, obs, search: ActionSearch, q: networks.QHat = networks.MIN_Q):
    """Whether ``search`` finds an action that Q̂_V calls safe at each row of
    ``obs`` [m, obs]: bool [m]. ``keys`` [m] (None for a grid search)."""
    if search.is_grid:
        return safe_masks(supervisor, obs, search.grid, q).any(axis=-1)

    def one(args):
        key, o = args
        _, q_values = search.scored(key, lambda a: supervisor_q(supervisor, o, a, q))
        return (q_values > 0.0).any()

    return jax.lax.map(one, (keys, obs), batch_size=STATES_PER_BATCH)


def virtual_step(env, env_state):
    """What the buffer gets when no safe action exists, without stepping the env:
    the closest failure state as s', a failure, no task reward, terminal.
    Returns ``(next_obs, reward, failed, terminal)``."""
    one = jnp.ones((), jnp.float32)
    return env.failure_obs(env_state), jnp.zeros((), jnp.float32), one, one


def recorded_step(env, env_state, stepped, virtual):
    """What the buffer records of a batch of env steps: ``virtual_step`` of
    ``env_state`` where ``virtual`` [n_envs], else the env's own ``stepped``.
    Returns ``(next_obs, reward, failed, terminal)``, each [n_envs, ...]."""
    v_obs, v_reward, v_failed, v_terminal = jax.vmap(lambda s: virtual_step(env, s))(env_state)
    next_obs = jnp.where(virtual[:, None], v_obs, stepped.obs)
    reward = jnp.where(virtual, v_reward, stepped.reward)
    failed = jnp.where(virtual, v_failed, stepped.info["failed"])
    terminal = jnp.where(virtual, v_terminal, stepped.done)
    return next_obs, reward, failed, terminal
