"""The hovership of the vibly project (sheim/vibly, ``models/hovership.py``).

A ship hovers over a planet whose gravity grows near the ground. Its state is
the height ``h`` in [0, 2]; the action is a thrust. Touching the ground
(``h < 0``) is failure, and the ceiling at ``h = 2`` caps the height.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from brax.envs.base import State
from flax import struct

from envs.base import PhysicsEnv


@struct.dataclass
class HovershipParams:
    """Physical constants, the values of vibly's ``hovership`` demo."""

    base_gravity: float = 0.1
    gravity: float = 1.0
    max_thrust: float = 0.8
    ceiling: float = 2.0
    control_period: float = 1.0
    # 20 RK4 steps of 0.05 s agree with a tolerance-1e-10 solve to ~1e-6.
    substeps: int = struct.field(pytree_node=False, default=20)


def height_rate(h, thrust, params: HovershipParams):
    """dh/dt. The gravity field only pulls below the ceiling."""
    field = jnp.maximum(0.0, jnp.tanh(0.75 * (params.ceiling - h))) * params.gravity
    return -params.base_gravity - field + thrust


def transition(h, thrust, params: HovershipParams | None = None):
    """One control period of the hovership, for one sample.

    Args:
      h: height, a scalar.
      thrust: thrust, a scalar; it is clipped to ``params.max_thrust``.
      params: physical constants; the defaults when None.

    Returns:
      ``(h_next, failed)``: the height after ``params.control_period`` seconds,
      capped at the ceiling, and whether it is below the ground. A state that
      has already failed stays where it is, failed.
    """
    params = params or HovershipParams()
    h = jnp.asarray(h, jnp.float32)
    u = jnp.minimum(jnp.asarray(thrust, jnp.float32), params.max_thrust)
    dt = params.control_period / params.substeps

    def rk4(y, _):
        k1 = height_rate(y, u, params)
        k2 = height_rate(y + 0.5 * dt * k1, u, params)
        k3 = height_rate(y + 0.5 * dt * k2, u, params)
        k4 = height_rate(y + dt * k3, u, params)
        return y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4), None

    h_end, _ = jax.lax.scan(rk4, h, None, length=params.substeps)
    # Above the ceiling the rate is the constant thrust - base_gravity, so a
    # ship that crosses it never comes back down within the period: capping
    # at the end equals vibly's terminal ceiling event.
    h_next = jnp.minimum(h_end, params.ceiling)
    already_failed = h < 0.0
    h_next = jnp.where(already_failed, h, h_next)
    return h_next, h_next < 0.0


def kernel_floor(params: HovershipParams | None = None) -> float:
    """The lowest viable height, where full thrust just holds the ship:
    base_gravity + tanh(0.75 (ceiling - h)) · gravity = max_thrust. Above it
    full thrust climbs and the field weakens; below it no thrust stops the
    fall. So the kernel is [kernel_floor, ceiling]."""
    params = params or HovershipParams()
    lift = (params.max_thrust - params.base_gravity) / params.gravity
    return float(params.ceiling - math.atanh(lift) / 0.75)


def viable_pair(h, action, params: HovershipParams | None = None):
    """Q_V at one (height, action): the step does not fail and lands in the kernel."""
    params = params or HovershipParams()
    h_next, failed = transition(h, thrust_from_action(action, params), params)
    return ~failed & (h_next >= kernel_floor(params))


def thrust_from_action(action, params: HovershipParams):
    """Action in [-1, 1] maps linearly onto thrust in [0, max_thrust]."""
    a = jnp.clip(action, -1.0, 1.0)
    return (a + 1.0) * 0.5 * params.max_thrust


def action_from_thrust(thrust, params: HovershipParams):
    return thrust / params.max_thrust * 2.0 - 1.0


class Hovership(PhysicsEnv):
    """The hovership as a Brax env.

    Observation ``[h]``; action in [-1, 1], mapped onto thrust [0, 0.8].
    ``state.info["failed"]`` flags failure, which also sets ``done``.

    Args:
      params: physical constants.
      init_height: the start height.
      random_start: start at a height drawn uniformly from ``start_range``.
      start_range: the range for ``random_start``.
      goal_reward: reward while the height is within ``goal_height ±
        goal_tolerance``; 0 is the safety-learning task (r = 0 everywhere).
      end_at_goal: reaching the goal ends the episode (not a failure).
    """

    def __init__(
        self,
        params: HovershipParams | None = None,
        *,
        init_height: float = 1.8,
        random_start: bool = False,
        start_range: tuple[float, float] = (0.0, 2.0),
        goal_height: float = 1.3,
        goal_tolerance: float = 0.01,
        goal_reward: float = 0.0,
        end_at_goal: bool = False,
        backend: str = "jax",
    ):
        super().__init__(backend)
        self.params = params or HovershipParams()
        self.init_height = float(init_height)
        self.random_start = bool(random_start)
        self.start_range = (float(start_range[0]), float(start_range[1]))
        self.goal_height = float(goal_height)
        self.goal_tolerance = float(goal_tolerance)
        self.goal_reward = float(goal_reward)
        self.end_at_goal = bool(end_at_goal)

    @property
    def observation_size(self) -> int:
        return 1

    @property
    def action_size(self) -> int:
        return 1

    def observe(self, physics):
        return physics

    def initial_physics(self, rng):
        if self.random_start:
            lo, hi = self.start_range
            return jax.random.uniform(rng, (1,), minval=lo, maxval=hi)
        return jnp.full((1,), self.init_height, jnp.float32)

    def viable_pair(self, obs, action):
        """The exact Q_V at one (observation, action): ``viable_pair``."""
        return viable_pair(obs[0], jnp.reshape(action, ()), self.params)

    def failure_obs(self, state: State):
        """The observation of the failure state closest to ``state``: the ground."""
        return self.observe(jnp.zeros_like(state.pipeline_state))

    def physics_step(self, physics, action):
        thrust = thrust_from_action(jnp.reshape(action, ()), self.params)
        h_next, failed = transition(physics[0], thrust, self.params)
        return jnp.reshape(h_next, (1,)), failed

    def task(self, physics_next):
        at_goal = jnp.abs(physics_next[0] - self.goal_height) <= self.goal_tolerance
        return jnp.where(at_goal, self.goal_reward, 0.0), at_goal & self.end_at_goal
