"""Active exploration on Q̂_V: where an ensemble of critics disputes its own answer.

An LSS with an ensemble of critics (``TrainConfig.critic.ensemble``) knows
where its Q̂_V is unsure: where the members disagree. ``TrainConfig.exploration.kind``
turns that into exploration, one of:

- ``disagreement``: the actor's objective gains β · the members' standard
  deviation of Q at the sampled action, so the policy seeks pairs whose value
  the ensemble has not settled;
- ``boundary``: it gains β · p · 4f(1 - f), f the members' mean soft vote
  σ(Q_i / τ) that the pair is safe: largest (β · p, the price of β failures)
  where they split evenly on safe against unsafe, 0 where they agree, whatever
  the size of Q;
- ``uncertain_starts``: a share of the episodes starts at a candidate start
  drawn with weight ``start_dispute``: how evenly the members split on the
  safety of the state's grid actions. The candidates are the env's own random
  starts, drawn and scored once per update period.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from safevf_jax import networks, safety_filter

EXPLORATIONS = ("none", "disagreement", "boundary", "uncertain_starts")
BONUSES = ("disagreement", "boundary")


def _split(votes):
    """4f(1 - f) of the members' mean vote f: 1 at an even split, 0 when they agree."""
    f = jnp.mean(votes, axis=0)
    return 4.0 * f * (1.0 - f)


def actor_bonus(q_members, exploration: str, weight, penalty_value, scale):
    """What the actor's objective gains at each sampled pair, from every
    member's Q there, [E, ...]: [...] (0 without a bonus form)."""
    if exploration == "disagreement":
        return weight * jnp.std(q_members, axis=0)
    if exploration == "boundary":
        votes = jax.nn.sigmoid(q_members / scale)
        return weight * jax.lax.stop_gradient(penalty_value) * _split(votes)
    return jnp.zeros(q_members.shape[1:], q_members.dtype)


def start_dispute(critic, obs, actions, q: networks.QHat = networks.MIN_Q):
    """For each state of ``obs`` [m, obs]: the members' split on the safety of
    each action of ``actions`` [n, act] (4f(1 - f), f the share of members with
    ``q.members`` > 0, each member voting alone), averaged over the actions:
    [m], 0 where the ensemble agrees everywhere. A few states at a time, as
    ``safety_filter.safe_masks``."""

    def one(o):
        obs_b = jnp.broadcast_to(o, (actions.shape[0], o.shape[-1]))
        members = q.members(critic, obs_b, actions)
        return jnp.mean(_split((members > 0.0).astype(jnp.float32)))

    return jax.lax.map(one, obs, batch_size=safety_filter.STATES_PER_BATCH)
