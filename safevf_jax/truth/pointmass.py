"""The point mass's ground truth: its exact Q_V on a fixed sample.

Its kernel is closed-form (``envs.pointmass.viable_pair``, the product of two
braking kernels), so Q̂_V is scored without a solver's error.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import pointmass
from envs.pointmass import PointMassParams
from safevf_jax.truth.sampling import GroundTruth, exact_q_v

# The fixed sample: states uniform over the box's positions and these speeds,
# every one scored at each action of a grid per axis.
TRUTH_SPEED = 1.5
TRUTH_STATES = 2_000
TRUTH_ACTIONS = 11


def truth_sample(params: PointMassParams | None = None):
    """The fixed states [TRUTH_STATES, 4] and env actions [TRUTH_ACTIONS², 2]
    that Q̂_V is scored on, the same for every run."""
    params = PointMassParams() if params is None else params
    rng = np.random.default_rng(0)
    w = params.half_width
    p = rng.uniform(-w, w, (TRUTH_STATES, 2))
    v = rng.uniform(-TRUTH_SPEED, TRUTH_SPEED, (TRUTH_STATES, 2))
    states = np.concatenate([p, v], axis=1).astype(np.float32)
    axis = np.linspace(-1.0, 1.0, TRUTH_ACTIONS, dtype=np.float32)
    actions = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    return states, actions


def ground_truth() -> GroundTruth:
    """The exact Q_V on the fixed sample."""
    states, actions = truth_sample()
    q_v = exact_q_v(pointmass.viable_pair, states, actions)
    return GroundTruth(q_v, jnp.asarray(states), jnp.asarray(actions))


def return_bounds(goal: float, width: float, steps: int, params: PointMassParams | None = None):
    """A test episode's best return from rest at the centre, with the task's
    goal at (``goal``, ``goal``) and reward exp(-|p - goal|² / ``width``) over
    ``steps`` steps, bracketed: ``(controller, bound)``. ``controller``: the
    return of a braking PD controller to the goal, which some policy earns;
    ``bound``: no policy earns more, since after t steps from rest each axis
    has moved at most dt² · t(t+1)/2 · max_accel, and the reward falls with
    the distance."""
    params = PointMassParams() if params is None else params
    t = np.arange(1, steps + 1)
    reach = params.dt**2 * params.max_accel * t * (t + 1) / 2
    bound = np.exp(-2.0 * np.maximum(goal - reach, 0.0) ** 2 / width).sum()
    target = jnp.full((2,), goal, jnp.float32)

    def step(state, _):
        # Critically damped towards the goal: brakes in time from any speed it reaches.
        action = jnp.clip(4.0 * (target - state[:2]) - 3.0 * state[2:], -1.0, 1.0)
        nxt, _ = pointmass.transition(state, action, params)
        return nxt, jnp.exp(-jnp.sum((nxt[:2] - target) ** 2) / width)

    _, rewards = jax.lax.scan(step, jnp.zeros(4, jnp.float32), None, length=steps)
    return float(rewards.sum()), float(bound)
