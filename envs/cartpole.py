"""The cart-pole of the gym-cartpole-swingup package, restricted to balancing.

A pole hinges on a cart that runs on a rail; the action pushes the cart. The
state is ``(x, x_dot, theta, theta_dot)`` with ``theta = 0`` upright. Leaving
the rail (``|x| > x_limit``) or letting the pole lean past ``theta_limit`` is
failure.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from brax.envs.base import State
from flax import struct

from envs.base import PhysicsEnv


@struct.dataclass
class CartPoleParams:
    """Physical constants of gym-cartpole-swingup, and the failure limits."""

    cart_mass: float = 0.5
    pole_mass: float = 0.5
    pole_length: float = 0.6
    friction: float = 0.1
    gravity: float = 9.82
    force_scale: float = 10.0
    dt: float = 0.01
    x_limit: float = 2.4
    theta_limit: float = math.pi / 4


def is_failed(state, params: CartPoleParams):
    return (jnp.abs(state[0]) > params.x_limit) | (jnp.abs(state[2]) > params.theta_limit)


def accelerations(state, force, params: CartPoleParams):
    """``(x_acc, theta_acc)`` at ``state`` under ``force`` (N): the cart-pole's
    equations of motion, affine in the force."""
    x, x_dot, theta, theta_dot = state
    m_p, length, b, g = params.pole_mass, params.pole_length, params.friction, params.gravity
    m = params.cart_mass + m_p
    sin, cos = jnp.sin(theta), jnp.cos(theta)
    x_acc = (
        -2.0 * m_p * length * theta_dot**2 * sin
        + 3.0 * m_p * g * sin * cos
        + 4.0 * force
        - 4.0 * b * x_dot
    ) / (4.0 * m - 3.0 * m_p * cos**2)
    theta_acc = (
        -3.0 * m_p * length * theta_dot**2 * sin * cos
        + 6.0 * m * g * sin
        + 6.0 * (force - b * x_dot) * cos
    ) / (4.0 * length * m - 3.0 * m_p * length * cos**2)
    return x_acc, theta_acc


def rate(state, force, params: CartPoleParams | None = None):
    """d(x, x_dot, theta, theta_dot)/dt in continuous time, for one sample."""
    params = CartPoleParams() if params is None else params
    x_acc, theta_acc = accelerations(state, force, params)
    return jnp.stack([state[1], x_acc, state[3], theta_acc])


def failure_margin(state, params: CartPoleParams | None = None):
    """How far ``state`` is from failure, each limit's margin relative to the
    limit: positive inside the rail and angle limits, 0 on them."""
    params = CartPoleParams() if params is None else params
    x_margin = (params.x_limit - jnp.abs(state[0])) / params.x_limit
    theta_margin = (params.theta_limit - jnp.abs(state[2])) / params.theta_limit
    return jnp.minimum(x_margin, theta_margin)


def transition(state, force, params: CartPoleParams | None = None):
    """One explicit Euler step of the cart-pole, for one sample.

    Args:
      state: ``(x, x_dot, theta, theta_dot)``, a length-4 array.
      force: the force on the cart in Newtons, a scalar.
      params: physical constants; the defaults without it.

    Returns:
      ``(next_state, failed)``: the state ``params.dt`` seconds later and
      whether it is past the rail or angle limit. As in gym-cartpole-swingup,
      the positions advance with the old velocities. A state that has already
      failed stays where it is, failed.
    """
    params = CartPoleParams() if params is None else params
    state = jnp.asarray(state, jnp.float32)
    f = jnp.asarray(force, jnp.float32)
    x, x_dot, theta, theta_dot = state
    x_acc, theta_acc = accelerations(state, f, params)
    dt = params.dt
    next_state = jnp.stack(
        [x + x_dot * dt, x_dot + x_acc * dt, theta + theta_dot * dt, theta_dot + theta_acc * dt]
    )
    next_state = jnp.where(is_failed(state, params), state, next_state)
    return next_state, is_failed(next_state, params)


def push_onto_nearer_limit(state, x_index: int, theta_index: int, x_limit, theta_limit):
    """The failure state closest to ``state``: whichever of its cart position
    (``state[x_index]``) and pole angle (``state[theta_index]``) has the
    smaller margin, relative to its own limit, pushed onto that limit on its
    own side (a tie goes to x, a zero to the positive side); the other
    components stay."""
    x, theta = state[x_index], state[theta_index]
    x_margin = (x_limit - jnp.abs(x)) / x_limit
    theta_margin = (theta_limit - jnp.abs(theta)) / theta_limit
    x_edge = jnp.where(x < 0.0, -x_limit, x_limit)
    theta_edge = jnp.where(theta < 0.0, -theta_limit, theta_limit)
    return jnp.where(
        x_margin <= theta_margin,
        state.at[x_index].set(x_edge),
        state.at[theta_index].set(theta_edge),
    )


def force_from_action(action, params: CartPoleParams):
    """Action in [-1, 1] maps linearly onto force in [-force_scale, force_scale]."""
    return params.force_scale * jnp.clip(action, -1.0, 1.0)


def task_reward(physics, goal: float = 1.5):
    """The balancing reward of eq. 5.2 for the target position ``goal``.

    Upright pays up to 1; the cart's position pays up to 1 more, rising
    linearly from x = 0 to the goal and falling to 0 at goal + 0.5. The paper's
    goal is 1.5: (2/3)·x up to it, 4 - 2x after it.
    """
    x = physics[0]
    upright = 0.5 * (1.0 + jnp.cos(physics[2]))
    ramp_up = upright + (1.0 / goal) * x
    ramp_down = upright - 2.0 * x + (1.0 + 2.0 * goal)
    return jnp.where(
        (x >= 0.0) & (x <= goal),
        ramp_up,
        jnp.where((x > goal) & (x <= goal + 0.5), ramp_down, upright),
    )


class CartPole(PhysicsEnv):
    """The cart-pole as a Brax env.

    Observation ``(x, x_dot, cos theta, sin theta, theta_dot)``; action in
    [-1, 1], mapped onto a force in [-10, 10] N. ``state.info["failed"]`` flags
    failure, which also sets ``done``.

    Args:
      params: physical constants.
      init_std: each state component starts at ``init_state`` plus Gaussian
        noise of this standard deviation; 0 gives an exact start.
      init_state: the mean start ``(x, x_dot, theta, theta_dot)``.
      task_reward: pay the reward of eq. 5.2; otherwise r = 0 everywhere, the
        safety-learning task.
      goal: the task's target cart position, in (0, x_limit - 0.5].
    """

    def __init__(
        self,
        params: CartPoleParams | None = None,
        *,
        init_std: float = 0.2,
        init_state: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        task_reward: bool = False,
        goal: float = 1.5,
        backend: str = "jax",
    ):
        super().__init__(backend)
        self.params = params or CartPoleParams()
        self.init_std = float(init_std)
        self.init_state = tuple(float(v) for v in init_state)
        self.task_reward = bool(task_reward)
        self.goal = float(goal)
        if not 0.0 < self.goal <= self.params.x_limit - 0.5:
            raise ValueError(
                f"goal={self.goal!r}: must be in (0, {self.params.x_limit - 0.5:g}], so that "
                "the reward's ramp ends on the rail"
            )

    @property
    def observation_size(self) -> int:
        return 5

    @property
    def action_size(self) -> int:
        return 1

    def observe(self, physics):
        x, x_dot, theta, theta_dot = physics
        return jnp.stack([x, x_dot, jnp.cos(theta), jnp.sin(theta), theta_dot])

    def initial_physics(self, rng):
        mean = jnp.asarray(self.init_state, jnp.float32)
        return mean + self.init_std * jax.random.normal(rng, (4,), jnp.float32)

    def failure_obs(self, state: State):
        """The observation of the failure state closest to ``state``
        (``push_onto_nearer_limit`` on its physical state)."""
        pushed = push_onto_nearer_limit(
            state.pipeline_state, 0, 2, self.params.x_limit, self.params.theta_limit
        )
        return self.observe(pushed)

    def failure_margin(self, obs):
        """``failure_margin`` of the physical state that ``obs`` observes."""
        theta = jnp.arctan2(obs[3], obs[2])
        return failure_margin(jnp.stack([obs[0], obs[1], theta, obs[4]]), self.params)

    def physics_step(self, physics, action):
        return transition(
            physics, force_from_action(jnp.reshape(action, ()), self.params), self.params
        )

    def task(self, physics_next):
        if not self.task_reward:
            return jnp.zeros((), jnp.float32), jnp.zeros((), bool)
        reward = task_reward(physics_next, self.goal)
        return reward, jnp.zeros((), bool)
