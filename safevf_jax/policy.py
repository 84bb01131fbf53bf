"""A trained actor as a function: ``policy(learner)`` returns ``act(obs, key)``."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from safevf_jax import networks
from safevf_jax.sac import Learner
from safevf_jax.sharding import SeedMap


def policy(learner: Learner, deterministic: bool = True, compute_dtype=jnp.float32) -> Callable:
    """Every seed's actor as one function ``act(obs, key=None) -> [S, N, act]``.

    ``learner`` has a leading seed axis (``SeedRun.states.learner``, or
    ``load_learner(path).learner``). ``obs`` is [N, obs], the same states for
    every seed, or [S, N, obs]. Deterministic: the squashed mean, tanh(μ);
    otherwise a sample, which needs ``key``.
    """
    actor = learner.actor
    n_seeds = int(actor[0]["w"].shape[0])

    def one(params, obs, key):
        if deterministic:
            return networks.actor_deterministic(params, obs, compute_dtype)
        return networks.actor_sample(params, obs, key, compute_dtype)[0]

    mapped = SeedMap(n_seeds).map(one)

    def act(obs, key=None):
        if key is None and not deterministic:
            raise ValueError("a stochastic policy needs a key: act(obs, key)")
        obs = jnp.asarray(obs, jnp.float32)
        if obs.ndim == 2:
            obs = jnp.broadcast_to(obs, (n_seeds, *obs.shape))
        # A deterministic policy reads no key; zeros stand in for one.
        keys = (
            jnp.zeros((n_seeds, 2), jnp.uint32) if key is None else jax.random.split(key, n_seeds)
        )
        return mapped(actor, obs, keys)

    return act
