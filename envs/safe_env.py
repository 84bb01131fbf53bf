"""Any Brax env plus a failure predicate, as a safe env.

The wrapped env gains the interface of the project's own envs:
``state.info["failed"]`` and ``state.info["goal"]`` (float32 0/1), ``done``
set by failure, and ``failure_obs(state)``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from brax.envs.base import Env, State, Wrapper


class SafeEnv(Wrapper):
    """Flags failure of ``env`` by ``failure_fn``.

    Args:
      env: any Brax env.
      failure_fn: ``State -> bool``, whether a state (after a step) is a failure.
      failure_obs_fn: ``State -> observation`` of the failure state closest to
        a state; without it the state itself stands in for that failure state.
    """

    def __init__(
        self,
        env: Env,
        failure_fn: Callable[[State], jax.Array],
        failure_obs_fn: Callable[[State], jax.Array] | None = None,
    ):
        super().__init__(env)
        self.failure_fn = failure_fn
        self.failure_obs_fn = failure_obs_fn

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        zero = jnp.zeros((), jnp.float32)
        return state.replace(info={**state.info, "failed": zero, "goal": zero})

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        failed = jnp.asarray(self.failure_fn(state)).astype(jnp.float32)
        done = jnp.maximum(jnp.asarray(state.done, jnp.float32), failed)
        # An inner env that knows no goal may drop the key from info.
        goal = state.info.get("goal", jnp.zeros((), jnp.float32))
        return state.replace(done=done, info={**state.info, "failed": failed, "goal": goal})

    def failure_obs(self, state: State):
        if self.failure_obs_fn is None:
            return state.obs
        return self.failure_obs_fn(state)


def _pendulum_fell(state: State):
    """Brax's own termination test of ``inverted_pendulum``: the hinge past 0.2 rad."""
    return jnp.abs(state.obs[1]) > 0.2


def safe_inverted_pendulum(**kwargs) -> SafeEnv:
    """Brax's ``inverted_pendulum`` (``kwargs`` go to it), failing when it terminates."""
    return SafeEnv(brax_envs.get_environment("inverted_pendulum", **kwargs), _pendulum_fell)
