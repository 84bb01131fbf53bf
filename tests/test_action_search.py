"""The safe-action search: the grid for one actuator, sampling and ascent beyond."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from probe_envs import linear_supervisor, supervising

from safevf_jax import safety_filter
from safevf_jax.action_search import MAX_GRID_ACTIONS, ActionSearch
from safevf_jax.config import TrainConfig
from safevf_jax.supervisor import Supervisor, SupervisorRule, search_misses
from safevf_jax.train import make_train


def sum_supervisor(offset: float, action_size: int = 2, obs_size: int = 1):
    """Twin critics with Q(s, a) = a_1 + ... + a_A + offset exactly, one hidden
    layer of 2 ReLUs: relu(x) - relu(-x) = x."""
    w1 = jnp.zeros((obs_size + action_size, 2)).at[obs_size:].set(jnp.array([1.0, -1.0]))
    layers = [
        {"w": w1, "b": jnp.zeros(2)},
        {"w": jnp.array([[1.0], [-1.0]]), "b": jnp.array([offset])},
    ]
    return [{k: jnp.stack([v, v]) for k, v in layer.items()} for layer in layers]


def test_auto_is_the_grid_for_one_actuator_and_samples_beyond():
    cfg = TrainConfig.of()
    assert ActionSearch.of(cfg.search, 1).is_grid and ActionSearch.of(cfg.search, 1).size == 161
    assert (
        ActionSearch.of(cfg.search, 3).kind == "sample"
        and ActionSearch.of(cfg.search, 3).size == 64
    )
    sampled = ActionSearch.of(TrainConfig.of(action_search="sample").search, 1)
    assert not sampled.is_grid


def test_a_grid_over_the_limit_is_refused_naming_the_sampled_search():
    with pytest.raises(ValueError, match="25,921 actions.*search.kind='sample'") as err:
        ActionSearch.of(TrainConfig.of(action_search="grid").search, 2)
    assert "\n" not in str(err.value)
    assert ActionSearch.of(
        TrainConfig.of(action_search="grid", action_grid_size=64).search, 2
    ).size == (MAX_GRID_ACTIONS)


def test_a_budget_too_small_for_its_ascent_is_refused():
    with pytest.raises(ValueError, match="search.candidates=12: must be > the 12"):
        TrainConfig.of(search_candidates=12, search_steps=3).validate()
    with pytest.raises(ValueError, match="search.kind='lattice': allowed auto, grid, sample"):
        TrainConfig.of(action_search="lattice").validate()


@pytest.mark.parametrize("action_size", [3, 6])
def test_the_ascent_finds_thin_safe_balls_that_the_draws_miss(action_size):
    # Safe only within 0.3 of a point c: 58 uniform draws in [-1, 1]^6 almost
    # never land there, but the best of them climbs into it.
    centres = jax.random.uniform(jax.random.PRNGKey(1), (300, action_size), minval=-0.7, maxval=0.7)
    keys = jax.random.split(jax.random.PRNGKey(2), 300)

    def found(search, key, c):
        actions, q = search.scored(key, lambda a: 0.3**2 - jnp.sum((a - c) ** 2, -1))
        assert actions.shape == (64, action_size)
        inside = (jnp.abs(actions) <= 1.0).all()
        return (q > 0).any() & inside

    def share(steps):
        search = ActionSearch("sample", action_size, candidates=64, steps=steps)
        return float(jax.jit(jax.vmap(lambda k, c: found(search, k, c)))(keys, centres).mean())

    assert share(steps=3) >= 0.99
    assert share(steps=0) <= 0.7


def test_the_sampled_filter_finds_a_safe_corner_that_no_proposal_reaches():
    # Q = a_1 + a_2 - 1.5: safe in 3 % of the box, a corner; every proposal is
    # unsafe, so the search must find the corner.
    search = ActionSearch("sample", 2, candidates=64, steps=3)
    sup = sum_supervisor(-1.5)
    proposals = -jnp.ones((4, 2))

    def one(key):
        return safety_filter.filter_action(
            key, sup, jnp.zeros(1), proposals, search, logits_of=lambda c: jnp.zeros(c.shape[0])
        )

    action, has_safe, intervened, *_ = jax.vmap(one)(jax.random.split(jax.random.PRNGKey(0), 50))
    assert bool(has_safe.all()) and bool(intervened.all())
    assert float(jnp.min(action.sum(-1))) > 1.5
    # Q <= 2 - 2.5 < 0 everywhere: nothing to find, the empty set.
    _, has_safe, _, *_ = safety_filter.filter_action(
        jax.random.PRNGKey(1), sum_supervisor(-2.5), jnp.zeros(1), proposals, search,
        logits_of=lambda c: jnp.zeros(c.shape[0]),
    )  # fmt: skip
    assert not bool(has_safe)


class TwoThrusters(Env):
    """One-step episodes with two actions: failure when a_1 + a_2 < 0."""

    observation_size = 1
    action_size = 2
    backend = "probe"

    def reset(self, rng):
        zero = jnp.zeros((), jnp.float32)
        obs = jnp.zeros((1,), jnp.float32)
        return State(obs, obs, zero, zero, {}, {"failed": zero, "goal": zero})

    def step(self, state, action):
        failed = (action.sum() < 0).astype(jnp.float32)
        info = {**state.info, "failed": failed}
        return state.replace(reward=1.0 - failed, done=jnp.float32(1.0), info=info)

    def failure_obs(self, state):
        return jnp.full((1,), -1.0, jnp.float32)


def test_tlss_with_two_actuators_never_fails_under_an_exact_supervisor():
    cfg = TrainConfig.of(
        total_steps=400, start_steps=200, update_after=100, update_every=50, batch_size=32,
        hidden=(16, 16), safety_filter=True,
    )  # fmt: skip
    critic = jax.tree.map(lambda x: jnp.stack([x, x]), sum_supervisor(0.0))
    sup = supervising(critic, cfg, TwoThrusters())
    trainer = make_train(cfg, TwoThrusters(), supervisor=sup)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    state = jax.vmap(lambda k, s: trainer.init(k, supervisor=s))(keys, sup)
    _, metrics = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)))(
        state, jnp.arange(trainer.n_periods)
    )
    assert int(metrics["failures"].sum()) == 0
    unfiltered = make_train(cfg.replace(safety_filter=False), TwoThrusters())
    state = jax.vmap(unfiltered.init)(keys)
    _, metrics = jax.jit(jax.vmap(unfiltered.run_chunk, in_axes=(0, None)))(
        state, jnp.arange(unfiltered.n_periods)
    )
    assert int(metrics["failures"].sum()) > 50


def test_a_sampled_supervisor_needs_a_key_and_finds_the_viable_states():
    critic = jax.tree.map(lambda x: jnp.stack([x, x]), sum_supervisor(-1.5))
    sup = Supervisor(critic, None, SupervisorRule.of(TrainConfig.of(), obs_size=1, action_size=2))
    with pytest.raises(ValueError, match="search.kind='sample' samples its candidates"):
        sup.viable(jnp.zeros((3, 1)))
    np.testing.assert_array_equal(sup.viable(jnp.zeros((3, 1)), jax.random.PRNGKey(0)), True)
    hopeless = sup.replace(critic=jax.tree.map(lambda x: jnp.stack([x, x]), sum_supervisor(-2.5)))
    np.testing.assert_array_equal(hopeless.viable(jnp.zeros((3, 1)), jax.random.PRNGKey(0)), False)


def test_search_miss_counts_states_where_only_the_grid_finds_a_safe_action():
    # Safe only for a > 0.99: the grid's end point a = 1 is safe, uniform
    # draws rarely land there, and the ascent climbs to it.
    critic = jax.tree.map(lambda x: jnp.stack([x, x]), linear_supervisor(offset=-0.99))
    sup = Supervisor(critic, None, SupervisorRule.of(TrainConfig.of(), obs_size=1, action_size=1))
    obs = np.zeros((200, 1), np.float32)
    drawn = search_misses(sup, obs, budget=64, steps=0, key=jax.random.PRNGKey(0))
    climbed = search_misses(sup, obs, budget=64, steps=3, key=jax.random.PRNGKey(0))
    assert min(drawn["of_states"]) > 0.5 and drawn["of_states"] == drawn["of_viable"]
    assert climbed["of_states"] == [0.0, 0.0]
    assert climbed["found_beyond_grid"] == [0.0, 0.0]
