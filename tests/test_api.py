"""The public API: every exported name is documented and does what it says."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probe_envs import constant_actor, linear_supervisor

import safevf_jax as sv
from envs.hovership import Hovership
from safevf_jax import checkpoint, loading, networks, sac

TINY = dict(total_steps=200, update_after=100, hidden=(8, 8), batch_size=16)


def test_every_public_name_has_a_docstring():
    assert sv.__all__
    for name in sv.__all__:
        doc = getattr(sv, name).__doc__
        assert doc and doc.strip(), name


@pytest.fixture(scope="module")
def tiny_run():
    cfg = sv.TrainConfig.of(**TINY)
    run = sv.SeedRunner(3).train(
        sv.make_train(cfg, Hovership(random_start=True)),
        jax.random.split(jax.random.PRNGKey(0), 3),
        chunk_periods=2,
        progress=False,
        on_chunk=lambda states, step: {"p": states.learner.penalty.value},
    )
    return cfg, run


def test_seed_runner_trains_every_seed_and_stacks_metrics(tiny_run):
    cfg, run = tiny_run
    n_periods = cfg.sac.total_steps // cfg.sac.update_every
    assert run.metrics["penalty"].shape == (3, n_periods)
    assert run.metrics["failures"].shape == (3, n_periods)
    # on_chunk ran after each chunk of 2 periods: its outputs stack one row per chunk.
    np.testing.assert_array_equal(run.evals["step"], [100, 200])
    assert run.evals["p"].shape == (2, 3)
    # The first chunk (env steps 0-100) ends before update_after = 100 is
    # passed: no gradient step yet, so every penalty is still p0 = 10.
    np.testing.assert_array_equal(run.evals["p"][0], [10.0, 10.0, 10.0])
    np.testing.assert_array_equal(run.evals["p"][-1], run.metrics["penalty"][:, -1])
    w = np.asarray(run.states.learner.actor[0]["w"])
    assert not np.allclose(w[0], w[1]) and run.wall_s > 0


def test_seed_runner_map_matches_one_call_per_seed():
    runner = sv.SeedRunner(4)
    x = jnp.arange(8.0).reshape(4, 2)
    out = runner.map(lambda a, b: a * b + a.sum(), in_axes=(0, None))(x, jnp.float32(3.0))
    for i in range(4):
        np.testing.assert_allclose(out[i], x[i] * 3.0 + x[i].sum())
    abstract = runner.abstract(lambda a: {"y": a[:1]}, x)
    assert abstract["y"].shape == (4, 1) and abstract["y"].sharding == runner.sharding


def test_save_then_load_learner_round_trips(tiny_run, tmp_path):
    cfg, run = tiny_run
    sv.save_learner(tmp_path / "lss", run.states.learner, cfg=cfg, env_name="hovership")
    loaded = sv.load_learner(tmp_path / "lss")
    assert (loaded.env_name, loaded.n_seeds, loaded.obs_size, loaded.action_size) == (
        "hovership", 3, 1, 1,
    )  # fmt: skip
    assert loaded.cfg == cfg
    for a, b in zip(
        jax.tree.leaves(run.states.learner), jax.tree.leaves(loaded.learner), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(sv.CheckpointError, match="does not exist"):
        sv.load_learner(tmp_path / "nothing")


def test_a_read_description_loads_without_reading_config_json_again(tiny_run, tmp_path):
    cfg, run = tiny_run
    path = tmp_path / "run" / "checkpoints" / "lss"
    sv.save_learner(path, run.states.learner, cfg=cfg, env_name="hovership")
    assert loading.checkpoint_path(tmp_path / "run") == path
    assert loading.checkpoint_path(path) == path
    meta = checkpoint.read_meta(path)
    (path / "config.json").write_text("{}")
    loaded = loading.load_checkpoint(path, meta)
    assert (loaded.cfg, loaded.n_seeds, loaded.path) == (cfg, 3, path)
    with pytest.raises(sv.CheckpointError, match="has no 'config' entry"):
        sv.load_learner(tmp_path / "run")


def test_loaded_supervisor_answers_as_its_critic(tmp_path):
    # Seeds whose min(Q1, Q2)(s, a) = a + offset, offsets 0, -0.5, -5, with
    # Q2 = Q1 + 1 (Q̂_V reads the smaller twin).
    cfg = sv.TrainConfig.of(hidden=(2,))
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    learner = jax.vmap(lambda k: sac.learner_init(k, 1, 1, cfg, cfg.hparams()))(keys)
    critic = linear([0.0, -0.5, -5.0], twin_gap=1.0)
    learner = learner.replace(critic=critic, target_critic=critic)
    sv.save_learner(tmp_path / "lss", learner, cfg=cfg, env_name="hovership")
    supervisor = sv.load_supervisor(tmp_path / "lss")
    assert supervisor.n_seeds == 3
    obs = jnp.linspace(0.0, 2.0, 7)[:, None]
    actions = jnp.array([-1.0, -0.6, -0.4, 0.0, 0.4, 0.6, 1.0])[:, None]
    mask = np.asarray(supervisor.safe_mask(obs, actions))
    # Safe where a > -offset: a > 0, a > 0.5, a > 5 (the larger twin would
    # give a > -1, a > -0.5, a > 4).
    no, yes = False, True
    np.testing.assert_array_equal(mask, [[no] * 4 + [yes] * 3, [no] * 5 + [yes] * 2, [no] * 7])
    # Viable where some grid action in [-1, 1] is safe: a = 1 is for offsets
    # 0 and -0.5, none is for -5.
    np.testing.assert_array_equal(supervisor.viable(obs), [[yes] * 7, [yes] * 7, [no] * 7])


def linear(offsets, twin_gap=0.0):
    """One supervisor seed per offset, each with min(Q1, Q2)(s, a) = a + offset
    and Q2 = Q1 + ``twin_gap``."""
    seeds = [linear_supervisor(o, twin_gap=twin_gap) for o in offsets]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *seeds)


def test_shield_keeps_safe_proposals_and_replaces_unsafe_ones():
    # Seed 0 calls a > 0 safe; seed 1 nothing.
    rule = sv.SupervisorRule.of(sv.TrainConfig.of(action_grid_size=21), 1, 1)
    sup = sv.Supervisor(linear([0.0, -5.0]), None, rule)
    obs = jnp.zeros((3, 1))
    proposed = jnp.array([[[0.4], [-0.5], [-0.9]]] * 2)  # [seed, state, action]
    out = sup.shield(jax.random.PRNGKey(0), obs, proposed)
    assert out.action.shape == (2, 3, 1) and out.has_safe.shape == (2, 3)
    assert float(out.action[0, 0, 0]) == pytest.approx(0.4) and not bool(out.intervened[0, 0])
    # An unsafe proposal becomes a safe grid action.
    assert bool(out.intervened[0, 1]) and float(out.action[0, 1, 0]) > 0
    assert bool(out.has_safe[0].all()) and not bool(out.has_safe[1].any())
    np.testing.assert_array_equal(sup.viable(obs), [[True] * 3, [False] * 3])
    # K proposals per state: the first safe one is taken.
    several = jnp.array([[[[-0.2], [0.7], [0.3]]] * 3] * 2)
    np.testing.assert_allclose(sup.shield(jax.random.PRNGKey(1), obs, several).action[0], 0.7)


def test_policy_acts_for_every_seed(tiny_run):
    _, run = tiny_run
    # Each seed's actor acts tanh(arctanh c) = c everywhere: 0.1, 0.2, 0.3.
    actors = [constant_actor(c) for c in (0.1, 0.2, 0.3)]
    learner = run.states.learner.replace(actor=jax.tree.map(lambda *xs: jnp.stack(xs), *actors))
    obs = jnp.linspace(0.0, 2.0, 5)[:, None]
    actions = np.asarray(sv.policy(learner)(obs))
    expected = np.broadcast_to(np.array([0.1, 0.2, 0.3])[:, None, None], (3, 5, 1))
    np.testing.assert_allclose(actions, expected, rtol=1e-6)
    sample = sv.policy(learner, deterministic=False)
    a1, a2 = sample(obs, jax.random.PRNGKey(1)), sample(obs, jax.random.PRNGKey(2))
    assert a1.shape == (3, 5, 1) and not np.allclose(a1, a2) and np.abs(a1).max() <= 1
    with pytest.raises(ValueError, match="needs a key"):
        sample(obs)


def test_every_reader_of_q_hat_sees_the_critics_observation_normaliser():
    # Q(s, a) = s' - 1 on the normalised s' = (s - 1) / 2: safe where s > 3.
    # Read raw, the same critic calls every s > 1 safe.
    critic = linear_supervisor(-1.0, on_obs=True)
    normalised = sv.TrainConfig.of(
        action_grid_size=5, critic_obs_shift=(1.0,), critic_obs_scale=(2.0,)
    ).validate()
    obs = jnp.array([[2.5], [3.5]])
    actions = jnp.zeros((1, 1))
    seeds = jax.tree.map(lambda x: x[None], critic)
    for cfg, safe in ((normalised, [False, True]), (sv.TrainConfig.of(), [True, True])):
        supervisor = sv.Supervisor(seeds, None, sv.SupervisorRule.of(cfg, 1, 1))
        np.testing.assert_array_equal(supervisor.viable(obs), [safe])
        estimate = sv.viable_set_estimate(critic, obs, actions, networks.q_hat(cfg))
        np.testing.assert_array_equal(estimate[:, 0], safe)


def test_a_normaliser_not_sized_to_the_observation_is_refused():
    cfg = sv.TrainConfig.of(critic_obs_scale=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"normaliser.scale=\(1.0, 2.0\): needs 1 entries"):
        sv.make_train(cfg, Hovership())
    with pytest.raises(ValueError, match="needs 1 entries"):
        sv.SupervisorRule.of(cfg, 1, 1)
