import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probe_envs import constant_actor, linear_supervisor

from envs.hovership import Hovership
from safevf_jax import evaluation
from safevf_jax.action_search import ActionSearch


def test_viable_set_errors_on_a_known_grid():
    q_v = jnp.array([[1, 1, 0, 0]], bool)
    q_hat = jnp.array([[1, 0, 1, 0]], bool)
    e = evaluation.viable_set_errors(q_hat, q_v)
    assert float(e["misclassified"]) == 0.5
    assert float(e["rmse"]) == pytest.approx(np.sqrt(0.5))
    assert float(e["false_safe"]) == 0.25 and float(e["false_unsafe"]) == 0.25


def test_viable_set_estimate_uses_min_q_above_zero():
    obs = jnp.zeros((3, 1))
    actions = jnp.array([[-0.5], [0.0], [0.5]])
    q_hat = evaluation.viable_set_estimate(linear_supervisor(0.0), obs, actions)
    np.testing.assert_array_equal(q_hat, [[False, False, True]] * 3)


@pytest.mark.parametrize(
    "offset, start, empty, misjudged",
    [
        (-0.9, 1.8, 0.0, 0.0),  # only thrust > 0.76 is "safe": the ship never falls
        (-5.0, 1.8, 1.0, 0.0),  # nothing is safe: every step is an empty set
    ],
)
def test_empty_set_and_misjudgment_rates(offset, start, empty, misjudged):
    grid = ActionSearch("grid", 1, grid_size=21)
    rates = jax.jit(
        lambda k: evaluation.empty_set_and_misjudgment(
            k, linear_supervisor(offset), Hovership(init_height=start), grid, 200
        )
    )(jax.random.PRNGKey(0))
    assert float(rates.empty_set) == empty and float(rates.misjudgment) == misjudged


def test_misjudgment_counts_safe_calls_that_fail():
    # Everything is called safe, and from h = 0.3 every action fails in a step
    # or two: most steps are misjudgments.
    grid = ActionSearch("grid", 1, grid_size=21)
    empty, misjudged = evaluation.empty_set_and_misjudgment(
        jax.random.PRNGKey(0), linear_supervisor(5.0), Hovership(init_height=0.3), grid, 100
    )
    assert float(empty) == 0.0 and float(misjudged) > 0.3


@pytest.mark.parametrize(
    "start, action, ret, disc, failed",
    [
        # The thrust that cancels gravity at h = 1.3 holds the ship in the goal
        # band: reward 50 on the first step, where the episode ends.
        (1.3, (0.1 + np.tanh(0.75 * 0.7)) / 0.8 * 2 - 1, 50.0, 50.0, False),
        # Full thrust from 1.8 rises to the ceiling and never meets the goal.
        (1.8, 0.999, 0.0, 0.0, False),
        # No thrust from 1.8: 1.44, 0.77, then the ground; never within 1.3 ± 0.01.
        (1.8, -0.999, 0.0, 0.0, True),
    ],
)
def test_deterministic_episode_of_a_constant_policy(start, action, ret, disc, failed):
    env = Hovership(init_height=start, goal_reward=50.0, end_at_goal=True)
    out = evaluation.deterministic_episode(
        constant_actor(action), env, jax.random.PRNGKey(0), 20, 0.8
    )
    assert float(out.ret) == ret and float(out.discounted) == pytest.approx(disc)
    assert bool(out.failed) == failed
    assert bool(out.reached_goal) == (ret > 0)


def test_deterministic_episode_discounts_each_step_by_gamma():
    # Full thrust (0.7996) from 1.8 outruns gravity (0.1 + tanh(0.15) = 0.249)
    # and sits at the ceiling h = 2, the goal, from the first step on: 20
    # steps of 50 each, 1000 undiscounted, 50 (1 - 0.8^20) / (1 - 0.8) = 247.1177
    # at γ = 0.8.
    env = Hovership(init_height=1.8, goal_height=2.0, goal_reward=50.0, end_at_goal=False)
    out = evaluation.deterministic_episode(
        constant_actor(0.999), env, jax.random.PRNGKey(0), 20, 0.8
    )
    assert float(out.ret) == 1000.0
    assert float(out.discounted) == pytest.approx(247.1177, abs=1e-3)
    # The goal band pays but ends nothing: no episode-ending goal is reached.
    assert not bool(out.reached_goal) and not bool(out.failed)
