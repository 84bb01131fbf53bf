from pathlib import Path

import brax.envs
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import envs
from envs import hovership
from envs.hovership import Hovership, HovershipParams, thrust_from_action, transition


def reference_next_height(h, thrust):
    """Independent float64 solve of dh/dt with a tight tolerance, then the ceiling."""

    def rate(_, y):
        return [-0.1 - max(0.0, np.tanh(0.75 * (2.0 - y[0]))) + min(thrust, 0.8)]

    sol = solve_ivp(rate, (0.0, 1.0), [h], rtol=1e-11, atol=1e-12)
    return min(sol.y[0, -1], 2.0)


@pytest.mark.parametrize("h", [0.05, 0.4, 0.85, 1.0, 1.3, 1.75, 1.99, 2.0])
@pytest.mark.parametrize("thrust", [0.0, 0.1, 0.37, 0.6, 0.8, 1.2])
def test_transition_matches_tight_ode_solve(h, thrust):
    h_next, failed = jax.jit(transition)(h, thrust)
    expected = reference_next_height(h, thrust)
    assert abs(float(h_next) - expected) <= 1e-4 if expected >= 0 else bool(failed)
    assert bool(failed) == (expected < 0)


def test_transition_caps_at_ceiling_and_keeps_failure():
    h_next, failed = transition(1.95, 0.8)
    assert float(h_next) == 2.0 and not bool(failed)
    h_next, failed = transition(-0.2, 0.8)
    assert float(h_next) == pytest.approx(-0.2) and bool(failed)
    h_next, failed = transition(0.1, 0.0)
    assert float(h_next) < 0 and bool(failed)


def test_action_maps_linearly_onto_thrust():
    p = HovershipParams()
    np.testing.assert_allclose(
        thrust_from_action(jnp.array([-1.0, 0.0, 1.0, 3.0]), p), [0.0, 0.4, 0.8, 0.8]
    )


def test_shapes_and_dtypes_under_jit_and_vmap():
    env = Hovership()
    keys = jax.random.split(jax.random.PRNGKey(1), 8)
    state = jax.jit(jax.vmap(env.reset))(keys)
    assert state.obs.shape == (8, 1) and state.obs.dtype == jnp.float32
    np.testing.assert_allclose(state.obs, 1.8)
    nxt = jax.jit(jax.vmap(env.step))(state, jnp.zeros((8, 1)))
    assert nxt.obs.shape == (8, 1) and nxt.obs.dtype == jnp.float32
    assert nxt.reward.shape == (8,) and nxt.done.shape == (8,)
    assert nxt.info["failed"].dtype == jnp.float32


def test_one_trace_for_many_steps():
    env = Hovership()
    step = jax.jit(chex.assert_max_traces(env.step, n=1))
    state = env.reset(jax.random.PRNGKey(0))
    for a in np.linspace(-1, 1, 5):
        state = step(state, jnp.array([a], jnp.float32))
    chex.clear_trace_counter()


def test_failure_sets_done_and_info():
    env = Hovership(init_height=0.1)
    state = env.step(env.reset(jax.random.PRNGKey(0)), jnp.array([-1.0]))
    assert float(state.info["failed"]) == 1.0 and float(state.done) == 1.0


def test_random_start_and_goal_reward():
    env = Hovership(random_start=True, start_range=(0.5, 1.5))
    h = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 256)).obs
    assert float(h.min()) >= 0.5 and float(h.max()) <= 1.5 and float(h.std()) > 0.2
    env = Hovership(goal_reward=50.0, end_at_goal=True, goal_height=1.3)
    s = env.reset_to(jnp.array([1.3]))
    # From h = 1.3, a thrust that exactly cancels gravity keeps the ship at the goal.
    hold = 0.1 + np.tanh(0.75 * 0.7)
    s2 = env.step(s, jnp.array([hold / 0.8 * 2 - 1], jnp.float32))
    assert float(s2.reward) == 50.0 and float(s2.done) == 1.0 and float(s2.info["failed"]) == 0
    s3 = env.step(s, jnp.array([1.0]))
    assert float(s3.reward) == 0.0 and float(s3.done) == 0.0


def test_registry():
    assert isinstance(brax.envs.get_environment("hovership"), Hovership)
    env = envs.make("hovership", init_height=1.5)
    assert float(env.reset(jax.random.PRNGKey(0)).obs[0]) == 1.5
    with pytest.raises(ValueError, match="unknown env 'nope'"):
        envs.make("nope")


def test_the_closed_form_kernel_holds_vibly_s_and_only_its_boundary_cells_more():
    with np.load(Path(__file__).parent / "data" / "vibly_hover_map.npz") as vibly:
        heights, actions_thrust, q_v = vibly["s_grid"], vibly["a_grid"], vibly["Q_V"]
    floor = hovership.kernel_floor()
    # Full thrust holds the ship at the floor, as the ODE says.
    assert abs(reference_next_height(floor, 0.8) - floor) < 1e-6
    actions = np.asarray(jax.vmap(lambda u: (u / 0.8) * 2.0 - 1.0)(jnp.asarray(actions_thrust)))
    pair = jax.vmap(jax.vmap(hovership.viable_pair, (None, 0)), (0, None))
    exact = np.asarray(pair(jnp.asarray(heights), jnp.asarray(actions)))
    # vibly's grid snaps each successor to a cell, so it misses the successors
    # between the floor (0.8436) and its first viable cell, 0.85: only there.
    assert not (q_v & ~exact).any()
    extra = exact & ~q_v
    assert 0 < extra.mean() < 0.005
    h_next = np.asarray(
        jax.vmap(jax.vmap(lambda h, u: transition(h, u)[0], (None, 0)), (0, None))(
            jnp.asarray(heights), jnp.asarray(actions_thrust)
        )
    )
    assert (h_next[extra] >= floor).all() and (h_next[extra] < 0.85).all()
