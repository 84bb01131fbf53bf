import math

import brax.envs
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.cartpole import CartPole, CartPoleParams, force_from_action, transition

LIMIT_X = 2.4
LIMIT_THETA = math.pi / 4


def test_shapes_and_dtypes_under_jit():
    env = CartPole()
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jnp.zeros((1,)))
    assert state.pipeline_state.shape == (4,)
    assert state.obs.shape == (env.observation_size,) == (5,)
    assert env.action_size == 1
    for leaf in (state.pipeline_state, state.obs, state.reward, state.done):
        assert leaf.dtype == jnp.float32
    assert state.info["failed"].dtype == state.info["goal"].dtype == jnp.float32


def test_shapes_and_dtypes_under_vmap():
    env = CartPole()
    keys = jax.random.split(jax.random.PRNGKey(1), 8)
    state = jax.jit(jax.vmap(env.reset))(keys)
    state = jax.jit(jax.vmap(env.step))(state, jnp.ones((8, 1)))
    assert state.pipeline_state.shape == (8, 4)
    assert state.obs.shape == (8, 5)
    assert state.reward.shape == state.done.shape == state.info["failed"].shape == (8,)
    assert state.obs.dtype == state.info["failed"].dtype == jnp.float32


def test_step_traces_once():
    env = CartPole()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, action):
        return env.step(state, action)

    state = env.reset(jax.random.PRNGKey(2))
    for a in (-1.0, 0.0, 0.5, 1.0):
        state = step(state, jnp.full((1,), a))


def test_transition_matches_hand_worked_step():
    # State (x, x_dot, theta, theta_dot) = (0.1, 0.2, 0.3, -0.4), f = 5 N.
    # m_p = 0.5, l = 0.6, b = 0.1, g = 9.82, M = 0.5 + 0.5 = 1.0.
    # sin 0.3 = 0.2955202, cos 0.3 = 0.9553365, cos^2 = 0.9126678, theta_dot^2 = 0.16.
    # x_acc numerator:
    #   -2 * 0.5 * 0.6 * 0.16 * 0.2955202         = -0.0283699
    #   +3 * 0.5 * 9.82 * 0.2955202 * 0.9553365   = +4.1585918
    #   +4 * 5                                    = +20
    #   -4 * 0.1 * 0.2                            = -0.08
    #                                             = 24.0502219
    # x_acc denominator: 4 * 1.0 - 3 * 0.5 * 0.9126678 = 2.6309983
    # x_acc = 24.0502219 / 2.6309983 = 9.1411013
    # th_acc numerator:
    #   -3 * 0.5 * 0.6 * 0.16 * 0.2955202 * 0.9553365 = -0.0406543
    #   +6 * 1.0 * 9.82 * 0.2955202                   = +17.4120506
    #   +6 * (5 - 0.1 * 0.2) * 0.9553365              = +28.5454543
    #                                                 = 45.9168506
    # th_acc denominator: 4 * 0.6 * 1.0 - 3 * 0.5 * 0.6 * 0.9126678 = 1.5785990
    # th_acc = 45.9168506 / 1.5785990 = 29.0870901
    # Euler step, dt = 0.01, positions with the old velocities:
    #   x         = 0.1 + 0.2 * 0.01          = 0.102
    #   x_dot     = 0.2 + 9.1411013 * 0.01    = 0.2914110
    #   theta     = 0.3 - 0.4 * 0.01          = 0.296
    #   theta_dot = -0.4 + 29.0870901 * 0.01  = -0.1091291
    hand = [0.102, 0.2914110, 0.296, -0.1091291]

    x, xd, th, thd, f = 0.1, 0.2, 0.3, -0.4, 5.0
    mp, length, b, g, m = 0.5, 0.6, 0.1, 9.82, 1.0
    s, c = math.sin(th), math.cos(th)
    x_acc = (-2 * mp * length * thd**2 * s + 3 * mp * g * s * c + 4 * f - 4 * b * xd) / (
        4 * m - 3 * mp * c**2
    )
    th_acc = (-3 * mp * length * thd**2 * s * c + 6 * m * g * s + 6 * (f - b * xd) * c) / (
        4 * length * m - 3 * mp * length * c**2
    )
    python = [x + xd * 0.01, xd + x_acc * 0.01, th + thd * 0.01, thd + th_acc * 0.01]
    np.testing.assert_allclose(python, hand, atol=1e-6)

    next_state, failed = jax.jit(transition)(jnp.array([x, xd, th, thd]), f)
    assert next_state.dtype == jnp.float32
    np.testing.assert_allclose(next_state, python, atol=1e-5)
    assert not failed


def test_step_applies_scaled_force():
    env = CartPole(init_std=0.0)
    state = env.reset_to(jnp.array([0.1, 0.2, 0.3, -0.4]))
    stepped = env.step(state, jnp.array([0.5]))
    expected, _ = transition(state.pipeline_state, 5.0)
    np.testing.assert_allclose(stepped.pipeline_state, expected, atol=1e-6)
    assert force_from_action(2.0, CartPoleParams()) == pytest.approx(10.0)


@pytest.mark.parametrize(
    "physics, failed",
    [
        ([LIMIT_X + 1e-3, 0.0, 0.0, 0.0], True),
        ([-LIMIT_X - 1e-3, 0.0, 0.0, 0.0], True),
        ([0.0, 0.0, LIMIT_THETA + 1e-3, 0.0], True),
        ([0.0, 0.0, -LIMIT_THETA - 1e-3, 0.0], True),
        ([LIMIT_X - 1e-2, 0.0, LIMIT_THETA - 1e-2, 0.0], False),
        ([0.0, 0.0, 0.0, 0.0], False),
    ],
)
def test_failure_flags(physics, failed):
    # Zero velocities keep the positions put for one step, so the flag judges
    # the given positions.
    next_state, flag = transition(jnp.array(physics), 0.0)
    np.testing.assert_allclose(next_state[0], physics[0], atol=1e-6)
    assert bool(flag) is failed


def test_failed_state_stays_failed():
    env = CartPole()
    physics = jnp.array([LIMIT_X + 0.1, 1.0, 0.2, -1.0])
    state = env.step(env.reset_to(physics), jnp.array([1.0]))
    np.testing.assert_array_equal(state.pipeline_state, physics)
    assert state.info["failed"] == 1.0 and state.done == 1.0
    assert state.info["goal"] == 0.0


def test_crossing_the_limit_fails():
    env = CartPole()
    state = env.reset_to(jnp.array([LIMIT_X - 1e-3, 1.0, 0.0, 0.0]))
    assert state.info["failed"] == 0.0
    state = env.step(state, jnp.array([1.0]))
    assert state.info["failed"] == 1.0 and state.done == 1.0


def test_exact_start():
    env = CartPole(init_std=0.0)
    state = env.reset(jax.random.PRNGKey(3))
    np.testing.assert_array_equal(state.pipeline_state, np.zeros(4))
    np.testing.assert_array_equal(state.obs, [0.0, 0.0, 1.0, 0.0, 0.0])
    assert state.info["failed"] == 0.0 and state.done == 0.0


def test_random_start_statistics():
    env = CartPole(init_std=0.2, init_state=(0.5, 0.0, 0.0, 0.0))
    keys = jax.random.split(jax.random.PRNGKey(4), 4096)
    physics = jax.jit(jax.vmap(env.reset))(keys).pipeline_state
    np.testing.assert_allclose(physics.mean(axis=0), [0.5, 0.0, 0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(physics.std(axis=0), 0.2, rtol=0.05)


@pytest.mark.parametrize(
    "x, reward",
    [
        (0.75, 1.0 + 2.0 / 3.0 * 0.75),
        (1.75, 1.0 - 2.0 * 1.75 + 4.0),
        (2.2, 1.0),
        (-0.5, 1.0),
    ],
)
def test_task_reward(x, reward):
    env = CartPole(task_reward=True)
    state = env.step(env.reset_to(jnp.array([x, 0.0, 0.0, 0.0])), jnp.zeros((1,)))
    assert state.reward == pytest.approx(reward, abs=1e-5)


@pytest.mark.parametrize("x, reward", [(0.5, 1.5), (1.0, 2.0), (1.25, 1.5), (1.6, 1.0)])
def test_task_reward_for_another_goal(x, reward):
    # Goal 1.0: x / 1.0 up to it, then down to 0 at 1.5.
    env = CartPole(task_reward=True, goal=1.0)
    state = env.step(env.reset_to(jnp.array([x, 0.0, 0.0, 0.0])), jnp.zeros((1,)))
    assert state.reward == pytest.approx(reward, abs=1e-4)


def test_a_goal_off_the_rail_is_refused():
    with pytest.raises(ValueError, match="goal=2.2"):
        CartPole(task_reward=True, goal=2.2)


def test_no_task_reward_by_default():
    env = CartPole()
    state = env.step(env.reset_to(jnp.array([0.75, 0.0, 0.0, 0.0])), jnp.zeros((1,)))
    assert state.reward == 0.0


def test_failure_obs_pushes_nearer_limit():
    env = CartPole()
    # x margin 0.4 / 2.4 = 0.167 < theta margin (pi/4 - 0.1) / (pi/4) = 0.873.
    near_rail = env.reset_to(jnp.array([-2.0, 0.3, 0.1, 0.5]))
    np.testing.assert_allclose(
        env.failure_obs(near_rail), [-LIMIT_X, 0.3, math.cos(0.1), math.sin(0.1), 0.5], atol=1e-6
    )
    # x margin 0.5 / 2.4 = 0.208 > theta margin (pi/4 - 0.7) / (pi/4) = 0.109.
    leaning = env.reset_to(jnp.array([1.9, -0.3, -0.7, 0.5]))
    np.testing.assert_allclose(
        env.failure_obs(leaning),
        [1.9, -0.3, math.cos(-LIMIT_THETA), math.sin(-LIMIT_THETA), 0.5],
        atol=1e-6,
    )
    # Equal margins go to x, and a zero x to the positive side.
    upright = env.reset_to(jnp.array([0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(env.failure_obs(upright), [LIMIT_X, 0.0, 1.0, 0.0, 0.0], atol=1e-6)


def test_registered_with_brax():
    assert "cartpole" in envs.names()
    env = brax.envs.get_environment("cartpole", init_std=0.0)
    assert isinstance(env, CartPole) and env.init_std == 0.0
    assert isinstance(envs.make("cartpole"), CartPole)
