"""Brax's ``hopper`` as a safe env: three actuators, Brax's own fall rule as failure.

The hopper is a planar one-legged robot: torso, thigh, leg and foot, with a
motor at each of the three hinges between them (actions in [-1, 1]^3).
Failure is Brax's unhealthy condition: the torso's height below 0.7 m, its
pitch past ±0.2 rad, or any joint position or velocity past ±100. The
observation is Brax's 11 numbers: the torso's height and pitch, the three
joint angles, then the six velocities, clipped to ±10. Brax's own reward is
replaced: 0 for learning the supervisor, its forward reward (the torso's
speed in +x) for the task.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State
from brax.envs.hopper import Hopper

from envs.safe_env import BACKENDS, SafeEnv, quiet_model_load

MIN_HEIGHT = 0.7
MAX_PITCH = 0.2
STATE_LIMIT = 100.0
# Brax's standing start: the torso at 1.25 m, every joint at 0.
START_HEIGHT = 1.25
# Wide starts (LSS): uniform noise on (pitch, thigh, leg, foot) in radians and
# on all six velocities, around the standing start. A pitch of ±0.15 puts
# some starts a few steps from failure; the joints' ±0.3 and the velocities'
# ±1 give the critic states off the narrow set that Brax's ±0.005 reaches.
START_ANGLES = (0.15, 0.3, 0.3, 0.3)
START_SPEED = 1.0


def unhealthy(pipeline_state) -> jax.Array:
    """Brax's fall rule on a pipeline state: too low, pitched too far, or a
    joint position or velocity out of range."""
    z = pipeline_state.x.pos[0, 2]
    pitch = pipeline_state.q[2]
    joints = jnp.concatenate([pipeline_state.q[2:], pipeline_state.qd])
    out_of_range = jnp.any(jnp.abs(joints) >= STATE_LIMIT)
    return (z <= MIN_HEIGHT) | (jnp.abs(pitch) >= MAX_PITCH) | out_of_range


def failure_margin(obs):
    """How far an observation is from Brax's fall rule, each limit's margin
    relative to the standing start's: the torso height's (z − 0.7 m) / 0.55 m
    and the pitch's (0.2 − |pitch|) / 0.2 rad, the smaller of the two. 1 at
    the standing start, 0 on the rule, negative past it. The joint limits of
    ±100 are left out: the observation clips the velocities to ±10."""
    return jnp.minimum(*_margins(obs))


def _margins(obs):
    """The height's and the pitch's margins of ``failure_margin``."""
    height_margin = (obs[0] - MIN_HEIGHT) / (START_HEIGHT - MIN_HEIGHT)
    pitch_margin = (MAX_PITCH - jnp.abs(obs[1])) / MAX_PITCH
    return height_margin, pitch_margin


def closest_failure_obs(obs):
    """The observation of the failure state nearest to ``obs``: the height
    lowered to 0.7 m or the pitch pushed to ±0.2 rad, whichever is nearer
    relative to its distance from the standing start."""
    height_margin, pitch_margin = _margins(obs)
    pitch_edge = jnp.where(obs[1] < 0, -MAX_PITCH, MAX_PITCH)
    return jnp.where(
        height_margin <= pitch_margin, obs.at[0].set(MIN_HEIGHT), obs.at[1].set(pitch_edge)
    )


class SafeHopper(SafeEnv):
    """Brax's hopper with failure flagged, on any of Brax's pipelines.

    Args:
      backend: Brax's physics pipeline, one of ``BACKENDS``.
      task_reward: Brax's forward reward (True) or 0 everywhere (False).
      random_start: start from ``START_ANGLES`` and ``START_SPEED`` noise
        around standing, instead of Brax's ±0.005.
    """

    def __init__(self, backend: str = "generalized", task_reward: bool = False, random_start=False):
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r}: allowed {', '.join(BACKENDS)}")
        self.task_reward = bool(task_reward)
        self.random_start = bool(random_start)
        with quiet_model_load():
            env = Hopper(backend=backend)
        super().__init__(
            env,
            failure_fn=lambda state: unhealthy(state.pipeline_state),
            failure_obs_fn=lambda state: closest_failure_obs(state.obs),
            reward_fn=self._reward,
            env_done=False,
        )

    def failure_margin(self, obs):
        """``failure_margin`` of an observation: the safety Bellman objective's l."""
        return failure_margin(obs)

    def _reward(self, state: State):
        if not self.task_reward:
            return jnp.zeros((), jnp.float32)
        return state.metrics["reward_forward"]

    def reset(self, rng: jax.Array) -> State:
        if not self.random_start:
            return super().reset(rng)
        k_q, k_qd = jax.random.split(rng)
        sys = self.env.sys
        angles = jnp.asarray(START_ANGLES, jnp.float32)
        q = sys.init_q.at[2:].add(jax.random.uniform(k_q, (4,), minval=-angles, maxval=angles))
        qd = jax.random.uniform(k_qd, (sys.qd_size(),), minval=-START_SPEED, maxval=START_SPEED)
        return self._at(super().reset(rng), q, qd)

    def _at(self, state: State, q, qd) -> State:
        pipeline_state = self.env.pipeline_init(q, qd)
        return state.replace(pipeline_state=pipeline_state, obs=self.env._get_obs(pipeline_state))

    def snapshot(self, state: State) -> jax.Array:
        """The simulator's state, joint positions then velocities (12
        numbers): unlike the observation, it has the torso's x and unclipped
        velocities, so ``restore`` rebuilds the state exactly."""
        return jnp.concatenate([state.pipeline_state.q, state.pipeline_state.qd])

    def restore(self, state: State, snapshot) -> State:
        """``state`` (a fresh reset) moved to ``snapshot``, as the env steps it."""
        nq = self.env.sys.q_size()
        return self._at(state, snapshot[:nq], snapshot[nq:])


def safe_hopper(**kwargs) -> SafeHopper:
    """Brax's ``hopper`` with its fall rule as failure (``kwargs`` go to ``SafeHopper``)."""
    return SafeHopper(**kwargs)
