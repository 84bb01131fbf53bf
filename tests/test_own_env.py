"""docs/own-env.md's example runs as written, and the contract it states is enforced."""

import contextlib
import io
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from envs import SafeEnv
from safevf_jax import TrainConfig, make_train

PAGE = Path(__file__).resolve().parents[1] / "docs" / "own-env.md"


def example() -> str:
    return re.search(r"```python\n(.*?)```", PAGE.read_text(), re.S).group(1)


@pytest.mark.slow
def test_the_own_env_example_runs_and_learns_where_the_puck_is_doomed(tmp_path, monkeypatch):
    code = example()
    assert len(code.strip().splitlines()) <= 40
    monkeypatch.chdir(tmp_path)
    namespace = {}
    with contextlib.redirect_stdout(io.StringIO()) as out:
        exec(compile(code, str(PAGE), "exec"), namespace)
    assert out.getvalue()
    assert (tmp_path / "runs" / "puck" / "lss" / "config.json").is_file()
    supervisor, obs, shielded = namespace["supervisor"], namespace["obs"], namespace["shielded"]
    assert supervisor.action_size == 2 and supervisor.search.kind == "sample"
    viable = np.asarray(supervisor.viable(obs, jax.random.PRNGKey(3)))
    assert viable[:, 0].all() and not viable[:, 1].any()
    has_safe = np.asarray(shielded.has_safe)
    np.testing.assert_array_equal(has_safe, viable)
    safe = np.asarray(supervisor.safe_mask(obs, shielded.action))
    assert safe[has_safe].all()


class Flat(Env):
    observation_size, action_size, backend = 2, 1, "jax"

    def __init__(self, obs_shape=(2,), failed=True):
        self.obs_shape, self.failed = obs_shape, failed

    def reset(self, rng):
        obs = jnp.zeros(self.obs_shape)
        info = {"failed": jnp.zeros(())} if self.failed else {}
        return State(obs, obs, jnp.zeros(()), jnp.zeros(()), {}, info)

    def step(self, state, action):
        return state

    def failure_obs(self, state):
        return state.obs


@pytest.mark.parametrize(
    "env, message",
    [
        (Flat(obs_shape=(1, 2)), r"obs has shape \(1, 2\): observations must be flat"),
        (Flat(failed=False), r"env.reset\(key\).info has no 'failed': wrap the env in"),
        (SafeEnv(Flat(), lambda s: False, lambda s: s.obs[:1]), r"failure_obs\(state\) has shape"),
    ],
)
def test_an_env_outside_the_contract_is_refused_in_one_line(env, message):
    with pytest.raises(ValueError, match=message) as err:
        make_train(TrainConfig(), env)
    assert "\n" not in str(err.value)
