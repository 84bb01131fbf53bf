from pathlib import Path

import jax.numpy as jnp
import numpy as np

from envs.hovership import HovershipParams
from safevf_jax.truth import grid, hovership

REFERENCE = Path(__file__).parent / "data" / "vibly_hover_map.npz"

# Cells of our Q_V that differ from vibly's reference Q_V (README, "Ground truth").
DIFFERING_CELLS = 0


def test_hovership_ground_truth_reproduces_vibly_cell_for_cell():
    ref = np.load(REFERENCE)
    truth = hovership.brute_force()
    s_grid, a_grid, q_v, s_v = truth.s_grid, truth.a_grid, truth.q_v, truth.s_v
    np.testing.assert_allclose(s_grid, ref["s_grid"], atol=1e-6)
    np.testing.assert_allclose(a_grid, ref["a_grid"], atol=1e-6)
    assert q_v.shape == ref["Q_V"].shape == (201, 161)
    assert int((q_v != ref["Q_V"]).sum()) == DIFFERING_CELLS
    np.testing.assert_array_equal(s_v, ref["Q_V"].any(axis=1))
    assert float(s_grid[s_v].min()) == np.float32(0.85)


def test_hovership_transition_map_failures_match_vibly():
    ref = np.load(REFERENCE)
    s_grid, a_grid = hovership.grids()
    step = hovership.grid_step(HovershipParams())
    _, failed = grid.transition_map(step, [s_grid], [a_grid])
    np.testing.assert_array_equal(np.asarray(failed), ref["Q_F"])


def test_hand_made_1d_chain():
    """States 0..4 on a line; action 0 stays, action 1 moves one step down.

    State 0 fails whatever it does. From state s the pair (s, stay) is viable
    for s >= 1; (s, down) is viable iff s - 1 >= 1, i.e. s >= 2.
    """
    heights = jnp.arange(5.0)

    def step(s, a):
        nxt = s - a
        return nxt, (s[0] < 0.5) | (nxt[0] < 0.5)

    q_v, s_v = grid.compute_viable_set(step, [heights], [jnp.array([0.0, 1.0])])
    expected = np.array([[0, 0], [1, 0], [1, 1], [1, 1], [1, 1]], bool)
    np.testing.assert_array_equal(np.asarray(q_v), expected)
    np.testing.assert_array_equal(np.asarray(s_v), [0, 1, 1, 1, 1])


def test_two_dimensional_grid_with_conservative_bins():
    """2-D state (x, y) on a 4 x 4 grid of unit spacing, one action.

    Every state drifts by +0.5 in x; pairs with x >= 3 leave the grid and fail.
    A next state between grid columns needs both bracketing columns viable, so
    failure at x = 3 propagates back: nothing is viable.
    """
    g = jnp.arange(4.0)

    def step(s, a):
        nxt = s + jnp.array([0.5, 0.0]) * a[0]
        return nxt, nxt[0] > 3.0

    q_v, s_v = grid.compute_viable_set(step, [g, g], [jnp.array([1.0])])
    assert q_v.shape == (4, 4, 1) and s_v.shape == (4, 4)
    assert not bool(q_v.any())

    # With a zero-drift action too, every state can stay put: all viable.
    q_v, s_v = grid.compute_viable_set(step, [g, g], [jnp.array([0.0, 1.0])])
    assert bool(s_v.all())
    np.testing.assert_array_equal(np.asarray(q_v[..., 0]), True)
    # Drift from x = 2 lands at 2.5: bracketed by columns 2 and 3, both viable.
    assert bool(q_v[2, 0, 1]) and not bool(q_v[3, 0, 1])
