"""Any Brax env plus a failure predicate, as a safe env.

The wrapped env gains the interface of the project's own envs:
``state.info["failed"]`` and ``state.info["goal"]`` (float32 0/1), ``done``
set by failure, and ``failure_obs(state)``.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

# Brax's physics pipelines, each of which our Brax-backed envs run on.
BACKENDS = ("mjx", "generalized", "positional", "spring")


@contextlib.contextmanager
def quiet_model_load():
    """Brax warns at every model load that its own pipelines are
    unmaintained; an env here picks its backend knowingly (MJX, MuJoCo's
    maintained one, where speed allows)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Brax System", UserWarning)
        yield


class SafeEnv(Wrapper):
    """Flags failure of ``env`` by ``failure_fn``.

    Args:
      env: any Brax env.
      failure_fn: ``State -> bool``, whether a state (after a step) is a failure.
      failure_obs_fn: ``State -> observation`` of the failure state closest to
        a state; without it the state itself stands in for that failure state.
      reward_fn: ``State -> reward`` on arriving at a state, in place of the
        env's own reward; without it the env's reward stays.
      env_done: whether the env's own termination still ends an episode; with
        False, failure is the only terminal (a time limit is the trainer's).
    """

    def __init__(
        self,
        env: Env,
        failure_fn: Callable[[State], jax.Array],
        failure_obs_fn: Callable[[State], jax.Array] | None = None,
        reward_fn: Callable[[State], jax.Array] | None = None,
        env_done: bool = True,
    ):
        super().__init__(env)
        self.failure_fn = failure_fn
        self.failure_obs_fn = failure_obs_fn
        self.reward_fn = reward_fn
        self.env_done = bool(env_done)

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        zero = jnp.zeros((), jnp.float32)
        return state.replace(info={**state.info, "failed": zero, "goal": zero})

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        failed = jnp.asarray(self.failure_fn(state)).astype(jnp.float32)
        # An inner env that knows no goal may drop the key from info.
        goal = state.info.get("goal", jnp.zeros((), jnp.float32))
        if self.env_done:
            done = jnp.maximum(jnp.asarray(state.done, jnp.float32), failed)
        else:
            done = jnp.maximum(goal, failed)
        reward = state.reward if self.reward_fn is None else self.reward_fn(state)
        return state.replace(
            reward=jnp.asarray(reward, jnp.float32),
            done=done,
            info={**state.info, "failed": failed, "goal": goal},
        )

    def failure_obs(self, state: State):
        if self.failure_obs_fn is None:
            return state.obs
        return self.failure_obs_fn(state)
