"""Probe problems with known answers, and a supervisor with a known Q."""

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from envs import pointmass
from safevf_jax.supervisor import Supervisor, SupervisorRule


class ProbeEnv(Env):
    """A probe env of one action whose physics is its observation; ``moved``
    is a step to a new state that earns 0 and ends on a failure."""

    observation_size = 1
    action_size = 1
    backend = "probe"

    def reset_to(self, physics):
        zero = jnp.zeros((), jnp.float32)
        return State(physics, physics, zero, zero, {}, {"failed": zero, "goal": zero})

    def moved(self, state, s, failed):
        """``state`` stepped to ``s``, ending the episode where ``failed``."""
        failed = failed.astype(jnp.float32)
        info = {**state.info, "failed": failed}
        zero = jnp.zeros((), jnp.float32)
        return state.replace(pipeline_state=s, obs=s, reward=zero, done=failed, info=info)


class OneStepEnv(ProbeEnv):
    """Every episode lasts one step. Action >= 0 earns reward 1; action < 0
    fails with reward 0. With γ anything, Q(a >= 0) = 1 and Q(a < 0) = -p."""

    def __init__(self, fail_below_zero: bool = True):
        self.fail_below_zero = fail_below_zero

    def reset(self, rng):
        return self.reset_to(jnp.zeros((1,), jnp.float32))

    def step(self, state, action):
        a = action[0]
        failed = ((a < 0) & self.fail_below_zero).astype(jnp.float32)
        reward = jnp.where(a >= 0, 1.0, 0.0).astype(jnp.float32)
        info = {**state.info, "failed": failed, "goal": 1.0 - failed}
        return state.replace(reward=reward, done=jnp.float32(1.0), info=info)

    def failure_obs(self, state):
        return jnp.full((1,), -1.0, jnp.float32)


def linear_supervisor(
    offset: float = 0.0, obs_size: int = 1, on_obs: bool = False, twin_gap: float = 0.0
):
    """Twin critics with min(Q1, Q2)(s, a) = a + offset exactly (or s[0] +
    offset with ``on_obs``), one hidden layer of 2 ReLUs: relu(x) - relu(-x) = x.
    Q1 is that minimum and Q2 = Q1 + ``twin_gap`` (a gap >= 0)."""
    row = 0 if on_obs else obs_size
    w1 = jnp.zeros((obs_size + 1, 2)).at[row].set(jnp.array([1.0, -1.0]))
    layers = [
        {"w": w1, "b": jnp.zeros(2)},
        {"w": jnp.array([[1.0], [-1.0]]), "b": jnp.array([offset])},
    ]
    twins = [{k: jnp.stack([v, v]) for k, v in layer.items()} for layer in layers]
    twins[-1]["b"] = jnp.array([[offset], [offset + twin_gap]])
    return twins


def supervising(critic, cfg, env, actor=None) -> Supervisor:
    """``critic`` (and ``actor``) as a supervisor read by the rule of ``cfg``
    for ``env``'s observations and actions."""
    return Supervisor(critic, actor, SupervisorRule.of(cfg, env.observation_size, env.action_size))


def constant_actor(action: float):
    """An actor of one observation and no hidden layer whose deterministic
    action is ``action`` everywhere, tanh(arctanh(action)), with log std 0."""
    return [{"w": jnp.zeros((1, 2)), "b": jnp.array([np.arctanh(action), 0.0])}]


def ensemble_critic(offsets, slopes=None, obs_size: int = 1, on_obs: bool = False):
    """One critic member per offset, member i with Q_i(s, a) = slopes[i] · a +
    offsets[i] exactly (or of s[0] with ``on_obs``; slopes 1 by default), one
    hidden layer of 2 ReLUs as in ``linear_supervisor``."""
    slopes = [1.0] * len(offsets) if slopes is None else slopes
    row = 0 if on_obs else obs_size
    w1 = jnp.zeros((obs_size + 1, 2)).at[row].set(jnp.array([1.0, -1.0]))
    members = [
        [
            {"w": w1, "b": jnp.zeros(2)},
            {"w": jnp.array([[s], [-s]]), "b": jnp.array([o])},
        ]
        for o, s in zip(offsets, slopes, strict=True)
    ]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *members)


class RailEnv(ProbeEnv):
    """A point on a rail: s' = s + ``speed`` · a, a failure beyond |s| = 1,
    starts uniform on the rail. Any state on it is viable (a = 0 stays), so
    the viable pairs are exactly |s + speed · a| <= 1; its failure margin is
    1 - |s|."""

    speed = 0.5

    def reset(self, rng):
        return self.reset_to(jax.random.uniform(rng, (1,), minval=-1.0, maxval=1.0))

    def step(self, state, action):
        s = state.obs + self.speed * action
        return self.moved(state, s, jnp.abs(s[0]) > 1.0)

    def failure_obs(self, state):
        return jnp.sign(state.obs) * (1.0 + self.speed)

    def failure_margin(self, obs):
        return 1.0 - jnp.abs(obs[0])


class DoubleIntegratorEnv(ProbeEnv):
    """One axis of ``envs.pointmass``: position and velocity (p, v), stepped by
    its ``transition`` with the other axis at rest, a failure beyond |p| = 1,
    starts uniform over [-1, 1]². Its viability kernel is
    ``envs.pointmass.axis_viable`` in closed form; its failure margin is
    1 - |p|."""

    observation_size = 2

    def reset(self, rng):
        return self.reset_to(jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0))

    def step(self, state, action):
        zero = jnp.zeros((), jnp.float32)
        p, v = state.obs
        nxt, failed = pointmass.transition(
            jnp.stack([p, zero, v, zero]), jnp.stack([action[0], zero])
        )
        return self.moved(state, nxt[jnp.array([0, 2])], failed)

    def failure_obs(self, state):
        return jnp.stack([jnp.sign(state.obs[0]) * 1.01, state.obs[1]])

    def failure_margin(self, obs):
        return 1.0 - jnp.abs(obs[0])
