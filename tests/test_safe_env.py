import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.hovership import Hovership
from envs.safe_env import SafeEnv

STEPS = 40

# Brax warns on every MJCF load that its own pipelines are unmaintained.
pytestmark = pytest.mark.filterwarnings("ignore:Brax System:UserWarning")


def _fell(state):
    """Brax's own termination test of ``inverted_pendulum``: the hinge past 0.2 rad."""
    return jnp.abs(state.obs[1]) > 0.2


@pytest.fixture(scope="module")
def pendulum():
    return SafeEnv(brax.envs.get_environment("inverted_pendulum"), _fell)


def test_pendulum_fails_exactly_when_it_terminates(pendulum):
    inner = pendulum.env
    # The same env with its own termination off and a reward of its own.
    own = SafeEnv(
        inner,
        lambda state: jnp.abs(state.obs[0]) > 0.5,
        reward_fn=lambda state: state.obs[0],
        env_done=False,
    )

    # The reset inside the program: MJX's forward pass run op by op costs
    # more than compiling it.
    @jax.jit
    def rollout(key):
        state = pendulum.reset(key)

        def body(states, _):
            state, own_state = states
            action = jnp.ones((1,))
            inner_done = inner.step(state, action).done
            state = pendulum.step(state, action)
            own_state = own.step(own_state, action)
            out = (state.info["failed"], state.done, inner_done, own_state)
            return (state, own_state), out

        return state, jax.lax.scan(body, (state, state), None, length=STEPS)[1]

    state, (failed, done, inner_done, own) = rollout(jax.random.PRNGKey(0))
    assert state.info["failed"] == 0.0 and state.info["goal"] == 0.0
    assert failed.dtype == jnp.float32
    np.testing.assert_array_equal(failed, inner_done)
    assert failed[0] == 0.0 and failed.max() == 1.0
    # Failure is the inner env's termination here, so it alone ends an episode.
    np.testing.assert_array_equal(done, failed)
    # With env_done off, only its own failure rule ends an episode, though
    # the inner env terminates first; its reward is the reward_fn's.
    own_failed = (np.abs(own.obs[:, 0]) > 0.5).astype(np.float32)
    np.testing.assert_array_equal(own.info["failed"], own_failed)
    np.testing.assert_array_equal(own.done, own_failed)
    assert np.argmax(np.asarray(inner_done)) < np.argmax(own_failed)
    np.testing.assert_array_equal(own.reward, own.obs[:, 0])


def test_failure_obs_defaults_to_the_state(pendulum):
    state = jax.jit(pendulum.reset)(jax.random.PRNGKey(1))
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
