"""The skeleton our physics envs share, as a Brax ``Env``.

A subclass supplies the physics (``physics_step``, ``initial_physics``,
``observe``), its task (``task``) and ``failure_obs``. ``pipeline_state``
holds the raw physical state; ``info["failed"]`` flags failure and
``info["goal"]`` an episode-ending goal, either of which sets ``done``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State


class PhysicsEnv(Env):
    def __init__(self, backend: str = "jax"):
        self._backend = backend

    @property
    def backend(self) -> str:
        return self._backend

    def physics_step(self, physics, action):
        """``(next_physics, failed)`` for one env action."""
        raise NotImplementedError

    def initial_physics(self, rng):
        raise NotImplementedError

    def observe(self, physics):
        raise NotImplementedError

    def task(self, physics_next):
        """``(reward, goal_reached)`` on arriving at ``physics_next``."""
        raise NotImplementedError

    def failure_obs(self, state: State):
        """The observation of the failure state closest to ``state``."""
        raise NotImplementedError

    def reset_to(self, physics) -> State:
        physics = jnp.asarray(physics, jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        return State(physics, self.observe(physics), zero, zero, {}, {"failed": zero, "goal": zero})

    def reset(self, rng: jax.Array) -> State:
        return self.reset_to(self.initial_physics(rng))

    def step(self, state: State, action: jax.Array) -> State:
        physics, failed = self.physics_step(state.pipeline_state, action)
        reward, goal = self.task(physics)
        failed = failed.astype(jnp.float32)
        goal = goal.astype(jnp.float32)
        return state.replace(
            pipeline_state=physics,
            obs=self.observe(physics),
            reward=jnp.asarray(reward, jnp.float32),
            done=jnp.maximum(failed, goal),
            info={**state.info, "failed": failed, "goal": goal},
        )
