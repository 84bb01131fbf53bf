"""The benchmarks' random rollout: a batch of a Brax env's episodes under
uniformly random actions, as one jitted program of a key."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def random_rollout(env, n: int, steps: int, random_actions: bool = True):
    """``roll(key) -> (fell_at [n], obs [steps, n, obs])``: ``n`` copies of
    ``env`` from its reset for ``steps`` steps, all under one key's uniformly
    random actions in [-1, 1] (or none): the step each first fails (``steps``
    if never) and the observations after every step."""

    @jax.jit
    def roll(key):
        k_reset, k_act = jax.random.split(key)

        def body(carry, k):
            s, fell_at, t = carry
            a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a if random_actions else jnp.zeros_like(a))
            first = (s.info["failed"] > 0) & (fell_at == steps)
            return (s, jnp.where(first, t, fell_at), t + 1), s.obs

        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))
        start = (s0, jnp.full((n,), steps), jnp.int32(1))
        (_, fell_at, _), obs = jax.lax.scan(body, start, jax.random.split(k_act, steps))
        return fell_at, obs

    return roll
