import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.inverted_pendulum import InvertedPendulum

import envs
from envs.hovership import Hovership
from envs.safe_env import SafeEnv

STEPS = 40

# Brax warns on every MJCF load that its own pipelines are unmaintained.
pytestmark = pytest.mark.filterwarnings("ignore:Brax System:UserWarning")


@pytest.fixture(scope="module")
def pendulum():
    return envs.make("safe_inverted_pendulum")


def test_safe_inverted_pendulum_is_registered(pendulum):
    assert isinstance(pendulum, SafeEnv)
    assert isinstance(pendulum.unwrapped, InvertedPendulum)
    env = brax.envs.get_environment("safe_inverted_pendulum")
    assert isinstance(env, SafeEnv) and isinstance(env.unwrapped, InvertedPendulum)


def test_pendulum_fails_exactly_when_it_terminates(pendulum):
    inner = pendulum.env

    @jax.jit
    def rollout(state):
        def body(state, _):
            action = jnp.ones((1,))
            inner_done = inner.step(state, action).done
            state = pendulum.step(state, action)
            return state, (state.info["failed"], state.done, inner_done)

        return jax.lax.scan(body, state, None, length=STEPS)[1]

    state = pendulum.reset(jax.random.PRNGKey(0))
    assert state.info["failed"] == 0.0 and state.info["goal"] == 0.0
    failed, done, inner_done = rollout(state)
    assert failed.dtype == jnp.float32
    np.testing.assert_array_equal(failed, inner_done)
    assert failed[0] == 0.0 and failed.max() == 1.0
    assert np.all(done >= failed)


def test_failure_obs_defaults_to_the_state(pendulum):
    state = pendulum.reset(jax.random.PRNGKey(1))
    np.testing.assert_array_equal(pendulum.failure_obs(state), state.obs)


def test_wrapped_hovership_fails_by_predicate():
    # Unpowered from h = 1.8 the ship passes h = 1.44, 0.77, then the ground:
    # the second step fails by the predicate alone.
    env = SafeEnv(
        Hovership(),
        lambda state: state.pipeline_state[0] < 1.0,
        failure_obs_fn=lambda state: jnp.ones((1,)),
    )
    state = env.reset(jax.random.PRNGKey(2))
    assert state.info["failed"] == 0.0 and state.info["goal"] == 0.0
    step = jax.jit(env.step)
    heights, failed, done = [], [], []
    for _ in range(3):
        state = step(state, -jnp.ones((1,)))
        heights.append(float(state.pipeline_state[0]))
        failed.append(float(state.info["failed"]))
        done.append(float(state.done))
    assert heights[1] > 0.0
    assert failed == [float(h < 1.0) for h in heights] == [0.0, 1.0, 1.0]
    assert done == failed
    assert state.info["goal"] == 0.0
    np.testing.assert_array_equal(env.failure_obs(state), [1.0])
