"""A planar point mass in a box, pushed by two thrusters: 4-D state, 2-D action.

The state is ``(x, y, vx, vy)``; each action component sets that axis's
acceleration in [-max_accel, max_accel]. Leaving the box ``|x| > half_width``
or ``|y| > half_width`` is failure. Each axis moves on its own, so the
viability kernel is the product of the two axes' braking kernels, known in
closed form (``axis_viable``): an exact ground truth in two action dimensions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State
from flax import struct

from envs.base import PhysicsEnv


@struct.dataclass
class PointMassParams:
    half_width: float = 1.0
    max_accel: float = 1.0
    dt: float = 0.1


def transition(state, action, params: PointMassParams | None = None):
    """One semi-implicit Euler step (velocity first, then position with the new
    velocity), for one sample. Returns ``(next_state, failed)``."""
    params = PointMassParams() if params is None else params
    accel = params.max_accel * jnp.clip(action, -1.0, 1.0)
    v = state[2:] + params.dt * accel
    p = state[:2] + params.dt * v
    nxt = jnp.concatenate([p, v])
    return nxt, jnp.any(jnp.abs(p) > params.half_width)


def braking_reach(v, params: PointMassParams):
    """How far an axis moving at ``v`` >= 0 still travels under full braking
    that stops it exactly: dt · Σ_{j>=1} max(v - j·a·dt, 0), in closed form.
    No control stops it in less: under any other, each step's velocity is at
    least the braking one's."""
    step = params.max_accel * params.dt
    m = jnp.maximum(jnp.ceil(v / step) - 1.0, 0.0)
    return params.dt * (m * v - step * m * (m + 1.0) / 2.0)


def axis_viable(p, v, params: PointMassParams | None = None):
    """Whether one axis at position ``p`` and velocity ``v`` can stay in
    [-half_width, half_width] forever: it is inside and brakes before either
    wall."""
    params = PointMassParams() if params is None else params
    w = params.half_width
    forward = p + braking_reach(jnp.maximum(v, 0.0), params) <= w
    backward = p - braking_reach(jnp.maximum(-v, 0.0), params) >= -w
    return (jnp.abs(p) <= w) & forward & backward


def viable(state, params: PointMassParams | None = None):
    """The viability kernel at ``state`` [..., 4]: both axes viable."""
    x, y, vx, vy = jnp.moveaxis(jnp.asarray(state), -1, 0)
    return axis_viable(x, vx, params) & axis_viable(y, vy, params)


def viable_pair(state, action, params: PointMassParams | None = None):
    """Q_V at one (state, action): the step does not fail and lands in the kernel."""
    nxt, failed = transition(state, action, params)
    return ~failed & viable(nxt, params)


def failure_margin(state, params: PointMassParams | None = None):
    """How far ``state`` is from failure, relative to the half width: positive
    inside the box, 0 on its walls."""
    params = PointMassParams() if params is None else params
    return jnp.min(params.half_width - jnp.abs(state[:2])) / params.half_width


class PointMass(PhysicsEnv):
    """The point mass as a Brax env.

    Observation ``(x, y, vx, vy)``; action in [-1, 1]². Episodes start at
    positions uniform over ``start_width`` of the box and velocities uniform
    in ±``start_speed``. The task reward, with ``goal`` given, is
    exp(-|p - goal|² / ``reward_width``) a step: most near the goal, and
    nothing lost by staying alive elsewhere.
    """

    def __init__(
        self,
        params: PointMassParams | None = None,
        *,
        start_width: float = 1.0,
        start_speed: float = 1.0,
        goal: tuple[float, float] | None = None,
        reward_width: float = 0.1,
        backend: str = "jax",
    ):
        super().__init__(backend)
        self.params = params or PointMassParams()
        self.start_width = float(start_width)
        self.start_speed = float(start_speed)
        self.goal = None if goal is None else (float(goal[0]), float(goal[1]))
        self.reward_width = float(reward_width)

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return 2

    def observe(self, physics):
        return physics

    def initial_physics(self, rng):
        k_p, k_v = jax.random.split(rng)
        reach = self.start_width * self.params.half_width
        p = jax.random.uniform(k_p, (2,), minval=-reach, maxval=reach)
        v = jax.random.uniform(k_v, (2,), minval=-self.start_speed, maxval=self.start_speed)
        return jnp.concatenate([p, v])

    def failure_margin(self, obs):
        """``failure_margin`` of an observation ``(x, y, vx, vy)``."""
        return failure_margin(obs, self.params)

    def viable_pair(self, obs, action):
        """The exact Q_V at one (observation, action): ``viable_pair``."""
        return viable_pair(obs, action, self.params)

    def failure_obs(self, state: State):
        """The failure state closest to ``state``: its position moved onto the
        nearest wall, its velocity kept."""
        s = state.pipeline_state
        p = s[:2]
        axis = jnp.argmax(jnp.abs(p))
        wall = jnp.where(p[axis] < 0, -1.0, 1.0) * self.params.half_width
        return self.observe(s.at[axis].set(wall))

    def physics_step(self, physics, action):
        return transition(physics, action, self.params)

    def task(self, physics_next):
        if self.goal is None:
            return jnp.zeros(()), jnp.bool_(False)
        d2 = jnp.sum((physics_next[:2] - jnp.asarray(self.goal)) ** 2)
        return jnp.exp(-d2 / self.reward_width), jnp.bool_(False)
