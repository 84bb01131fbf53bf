"""Brax's ``inverted_pendulum`` as a safe env, on Brax's MJX physics.

The cart runs on a rail whose slider joint ends in soft stops at x = ±1; the
pole hinges on it. The observation is Brax's ``(x, theta, x_dot, theta_dot)``
with ``theta = 0`` upright, the action in [-1, 1] a motor command, held for
``CONTROL_DT`` = 0.02 s, half Brax's default. Failure is
the paper's cart-pole rule on this shorter rail: the cart past ``|x| > RAIL``,
10 cm before the end stops, or the pole past ``|theta| > 45°``. Brax's own
termination (``|theta| > 0.2``) is off, so failure is the only terminal.

``rate`` and ``transition`` are the same model in closed form, for the
Hamilton-Jacobi ground truth: the Lagrangian of a cart and a rigid pole with
the model's masses, inertia and joint damping, and MuJoCo's Euler step, whose
damping is implicit.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from brax.envs.base import State
from brax.envs.inverted_pendulum import InvertedPendulum
from flax import struct

from envs.cartpole import push_onto_nearer_limit, task_reward
from envs.safe_env import SafeEnv, quiet_model_load

# 10 cm inside the slider's end stops at ±1 (inverted_pendulum.xml), which are
# shorter than the paper's 2.4. At the stops themselves, whether |x| passes 1
# depends on how hard the cart presses into their soft constraint, not on the
# state it came from: a failure rule no critic can learn.
RAIL = 0.9
THETA_LIMIT = math.pi / 4
# Brax's MJX and generalized pipelines default to 0.04 s per step, over which
# a cart near the rail limit crosses it whatever the action: the supervisor
# would have to judge the rail a whole step early. The paper gives no step
# length; 0.02 s is one MuJoCo step of this model, and the positional and
# spring pipelines' default.
CONTROL_DT = 0.02
# Random starts (LSS) draw (x, theta, x_dot, theta_dot) uniformly within these.
START_BOX = (0.8, 0.7, 1.0, 1.0)


@struct.dataclass
class PendulumParams:
    """The constants of ``inverted_pendulum.xml`` as MuJoCo compiles it: the
    cart's and the pole's masses, the pole's centre of mass in its own frame
    (``com_x`` across, ``com_z`` along it) and its inertia about the hinge's
    axis there, both joints' damping, the motor's largest force (gear 100
    times the control range's 3); the control period and the failure limits."""

    cart_mass: float = 10.471975511965976
    pole_mass: float = 5.018591635788130
    com_x: float = 0.0005
    com_z: float = 0.3
    pole_inertia: float = 0.18874977
    damping: float = 1.0
    gravity: float = 9.81
    force_scale: float = 300.0
    dt: float = CONTROL_DT
    rail: float = RAIL
    theta_limit: float = THETA_LIMIT


def _dynamics(state, force, params: PendulumParams):
    """The mass matrix and the generalised forces (motor, damping, gravity,
    centrifugal) at ``state`` = ``(x, theta, x_dot, theta_dot)``: M q̈ = f."""
    x, theta, x_dot, theta_dot = state
    m_c, m_p, a, c = params.cart_mass, params.pole_mass, params.com_x, params.com_z
    # The centre of mass's height above the hinge and its offset along the rail.
    height = c * jnp.cos(theta) - a * jnp.sin(theta)
    offset = c * jnp.sin(theta) + a * jnp.cos(theta)
    mass = jnp.array([
        [m_c + m_p, m_p * height],
        [m_p * height, params.pole_inertia + m_p * (a * a + c * c)],
    ])  # fmt: skip
    forces = jnp.stack([
        force - params.damping * x_dot + m_p * offset * theta_dot**2,
        m_p * params.gravity * offset - params.damping * theta_dot,
    ])  # fmt: skip
    return mass, forces


def _solve(mass, forces):
    """``mass⁻¹ forces`` for a symmetric 2 × 2 ``mass``, in closed form: the
    ground truth evaluates it at every grid node of every time step."""
    (m11, m12), (_, m22) = mass
    det = m11 * m22 - m12 * m12
    return jnp.stack([m22 * forces[0] - m12 * forces[1], m11 * forces[1] - m12 * forces[0]]) / det


def rate(state, force, params: PendulumParams | None = None):
    """d(x, theta, x_dot, theta_dot)/dt in continuous time under ``force`` (N)
    on the cart, for one sample: affine in the force."""
    params = PendulumParams() if params is None else params
    mass, forces = _dynamics(state, force, params)
    return jnp.concatenate([state[2:], _solve(mass, forces)])


def transition(state, force, params: PendulumParams | None = None):
    """One MuJoCo Euler step of ``params.dt`` from ``state``: the velocities by
    (M + dt D) Δv = dt f, damping D taken implicitly, then the positions by
    the new velocities. Returns ``(next_state, failed)``."""
    params = PendulumParams() if params is None else params
    state = jnp.asarray(state, jnp.float32)
    mass, forces = _dynamics(state, force, params)
    implicit = mass + params.dt * params.damping * jnp.eye(2)
    velocity = state[2:] + params.dt * _solve(implicit, forces)
    next_state = jnp.concatenate([state[:2] + params.dt * velocity, velocity])
    return next_state, is_failed(next_state, params.rail, params.theta_limit)


def force_from_action(action, params: PendulumParams):
    """Action in [-1, 1] maps linearly onto the motor's force in
    [-force_scale, force_scale], as the model's gear and control range do."""
    return params.force_scale * jnp.clip(action, -1.0, 1.0)


def failure_margin(state, params: PendulumParams | None = None):
    """How far ``state`` is from failure, each limit's margin relative to the
    limit: positive inside the rail and angle limits, 0 on them."""
    params = PendulumParams() if params is None else params
    x_margin = (params.rail - jnp.abs(state[0])) / params.rail
    theta_margin = (params.theta_limit - jnp.abs(state[1])) / params.theta_limit
    return jnp.minimum(x_margin, theta_margin)


def is_failed(obs, rail: float = RAIL, theta_limit: float = THETA_LIMIT):
    return (jnp.abs(obs[0]) > rail) | (jnp.abs(obs[1]) > theta_limit)


def closest_failure_obs(obs, rail: float = RAIL, theta_limit: float = THETA_LIMIT):
    """The observation of the failure state closest to ``obs``, by the
    cart-pole's rule (``push_onto_nearer_limit``)."""
    return push_onto_nearer_limit(obs, 0, 1, rail, theta_limit)


def pendulum_task_reward(obs, goal: float):
    """Eq. 5.2 on Brax's observation order: upright pays up to 1, the cart's
    position up to 1 more, peaking at x = goal."""
    x, theta, x_dot, theta_dot = obs
    return task_reward(jnp.stack([x, x_dot, theta, theta_dot]), goal)


class SafePendulum(SafeEnv):
    """Brax's inverted pendulum with the cart-pole's failure rule.

    Args:
      backend: Brax's physics pipeline; "mjx" (MuJoCo's own) is the default.
      goal: the task's target x: eq. 5.2's reward, peaking there; None is the
        safety-learning task (r = 0 everywhere).
      random_start: start uniformly in ``START_BOX`` instead of Brax's rest
        start (every coordinate within ± 0.01 of 0).
    """

    def __init__(self, backend: str = "mjx", goal: float | None = None, random_start=False):
        if goal is not None and not 0.0 < goal <= RAIL - 0.5:
            raise ValueError(
                f"goal={goal!r}: must be in (0, {RAIL - 0.5:g}], so that the reward ends on "
                "the rail"
            )
        self.goal = goal
        self.random_start = bool(random_start)
        with quiet_model_load():
            env = InvertedPendulum(backend=backend)
            if not math.isclose(float(env.dt), CONTROL_DT):
                n_frames = round(CONTROL_DT / float(env.sys.opt.timestep))
                env = InvertedPendulum(backend=backend, n_frames=n_frames)
        super().__init__(
            env,
            failure_fn=lambda state: is_failed(state.obs),
            failure_obs_fn=lambda state: closest_failure_obs(state.obs),
            reward_fn=self._reward,
            env_done=False,
        )

    def failure_margin(self, obs):
        """``failure_margin`` of an observation ``(x, theta, x_dot, theta_dot)``."""
        return failure_margin(obs)

    def _reward(self, state: State):
        if self.goal is None:
            return jnp.zeros((), jnp.float32)
        return pendulum_task_reward(state.obs, self.goal)

    def reset(self, rng: jax.Array) -> State:
        if not self.random_start:
            return super().reset(rng)
        box = jnp.asarray(START_BOX, jnp.float32)
        start = jax.random.uniform(rng, (4,), minval=-box, maxval=box)
        return self.reset_to(start)

    def reset_to(self, obs) -> State:
        """The state whose observation is ``obs`` = ``(x, theta, x_dot, theta_dot)``."""
        obs = jnp.asarray(obs, jnp.float32)
        pipeline_state = self.env.pipeline_init(obs[:2], obs[2:])
        zero = jnp.zeros((), jnp.float32)
        info = {"time_out": zero, "failed": zero, "goal": zero}
        obs = jnp.concatenate([pipeline_state.q, pipeline_state.qd])
        return State(pipeline_state, obs, zero, zero, {}, info)


def safe_inverted_pendulum(**kwargs) -> SafePendulum:
    """Brax's ``inverted_pendulum`` with the cart-pole's failure rule (``kwargs``
    go to ``SafePendulum``)."""
    return SafePendulum(**kwargs)
