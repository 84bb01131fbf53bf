"""The hovership's ground truth: vibly's brute-force viable set on its grid.

Q_V is computed exactly on the grid by ``truth.grid.compute_viable_set``,
from the env's per-sample step; the study scores Q̂_V at every grid pair.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import hovership
from envs.hovership import HovershipParams
from safevf_jax.truth.grid import compute_viable_set
from safevf_jax.truth.sampling import GroundTruth

# vibly's hovership grid: (low, high, points) of heights and of thrusts.
GRID_HEIGHTS = (0.0, 2.0, 201)
GRID_THRUSTS = (0.0, 0.8, 161)


def grids():
    """vibly's hovership grid: 201 heights in [0, 2], 161 thrusts in [0, 0.8]."""
    return (
        np.linspace(*GRID_HEIGHTS[:2], GRID_HEIGHTS[2], dtype=np.float32),
        np.linspace(*GRID_THRUSTS[:2], GRID_THRUSTS[2], dtype=np.float32),
    )


def grid_step(params: HovershipParams | None = None):
    """The per-sample step on the grid, ``(s[1], thrust[1]) -> (s_next[1], failed)``."""

    def step(s, a):
        h_next, failed = hovership.transition(s[0], a[0], params)
        return h_next[None], failed

    return step


@jax.jit
def _viable_set(params: HovershipParams):
    s_grid, a_grid = grids()
    return compute_viable_set(grid_step(params), [s_grid], [a_grid])


@dataclasses.dataclass(frozen=True)
class ViableSet:
    """A brute-force viable set on a grid, as numpy arrays: ``q_v[201, 161]``
    over ``s_grid[201]`` heights and ``a_grid[161]`` thrusts (not env actions),
    and the viability kernel ``s_v[201]``."""

    s_grid: np.ndarray
    a_grid: np.ndarray
    q_v: np.ndarray
    s_v: np.ndarray


def brute_force(params: HovershipParams | None = None) -> ViableSet:
    """The brute-force hovership viable set on vibly's grid, one jitted program."""
    s_grid, a_grid = grids()
    q_v, s_v = _viable_set(params or HovershipParams())
    return ViableSet(s_grid, a_grid, np.asarray(q_v), np.asarray(s_v))


def kernel_range() -> tuple[float, float]:
    """The lowest and highest heights of the brute-force viability kernel."""
    truth = brute_force()
    heights = truth.s_grid[truth.s_v]
    return float(heights.min()), float(heights.max())


def ground_truth() -> GroundTruth:
    """The brute-force Q_V, with its grid as env observations and actions."""
    truth = brute_force()
    obs = jnp.asarray(truth.s_grid)[:, None]
    actions = hovership.action_from_thrust(jnp.asarray(truth.a_grid), HovershipParams())[:, None]
    return GroundTruth(truth.q_v, obs, actions, s_grid=truth.s_grid, a_grid=truth.a_grid)
