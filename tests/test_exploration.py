"""Critic ensembles and active exploration: each form on a probe whose answer is known,
and the default path unchanged."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probe_envs import ensemble_critic

from envs.hovership import Hovership
from safevf_jax import action_search, exploration, networks, sac, safety_filter
from safevf_jax.config import TrainConfig
from safevf_jax.study.config import with_setting
from safevf_jax.supervisor import Supervisor
from safevf_jax.train import make_train

REFERENCE = Path(__file__).parent / "data" / "default_path_reference.json"


def test_an_ensemble_has_its_members_and_its_quantile_rule_reads_q_hat_v():
    critic = networks.critic_init(jax.random.PRNGKey(0), 1, 1, (8,), members=5)
    assert critic[0]["w"].shape == (5, 2, 8) and networks.critic_members(critic) == 5
    # Q_i(s, a) = a + o_i: at a = 0 the minimum (-1) says unsafe, the median (2)
    # and the 0.2-quantile (-1 + 0.8 * 2 = 0.6) say safe.
    members = ensemble_critic([-1.0, 1.0, 2.0, 3.0, 4.0])
    obs, actions = jnp.zeros(1), jnp.array([[-0.7], [-0.5], [0.0], [0.5]])
    np.testing.assert_array_equal(
        safety_filter.safe_mask(members, obs, actions), [False, False, False, False]
    )
    np.testing.assert_array_equal(
        safety_filter.safe_mask(members, obs, actions, networks.QHat(quantile=0.2)),
        [False, True, True, True],
    )
    np.testing.assert_array_equal(
        safety_filter.safe_mask(members, obs, actions, networks.QHat(quantile=0.5)),
        [True, True, True, True],
    )


def train_actor(critic, cfg: TrainConfig, penalty_value=10.0, steps=400):
    """The deterministic action at s = 0 after ``steps`` Adam steps of the
    actor alone on the fixed ``critic``, with α = 0.01."""
    _, actor_loss, _ = sac.make_losses(cfg)
    actor = networks.actor_init(jax.random.PRNGKey(1), 1, 1, (16,))
    opt = sac._with_lr(sac._ADAM.init(actor), 1e-2)
    obs = jnp.zeros((64, 1))

    def step(carry, key):
        actor, opt = carry
        actor, opt, _, _ = sac.gradient_update(
            actor_loss,
            actor,
            opt,
            1e-2,
            critic=critic,
            obs=obs,
            alpha=0.01,
            penalty_value=penalty_value,
            key=key,
        )
        return (actor, opt), None

    keys = jax.random.split(jax.random.PRNGKey(2), steps)
    (actor, _), _ = jax.jit(lambda c: jax.lax.scan(step, c, keys))((actor, opt))
    return float(networks.actor_deterministic(actor, jnp.zeros(1))[0])


def test_the_disagreement_bonus_draws_the_actor_to_where_the_members_disagree():
    # Q_i = ±a: the minimum, -|a|, is best at a = 0, where the members agree;
    # their standard deviation is |a|, so with β = 2 the objective is |a|.
    critic = ensemble_critic([0.0, 0.0], slopes=[-1.0, 1.0])
    plain = train_actor(critic, TrainConfig.of())
    active = train_actor(critic, TrainConfig.of(exploration="disagreement", exploration_bonus=2.0))
    assert abs(plain) < 0.2 and abs(active) > 0.8


def test_the_boundary_bonus_draws_the_actor_to_where_the_members_split_on_safety():
    # Q_i = a ∓ 0.5: the minimum, a - 0.5, is best at a = 1, where both say
    # safe; they split evenly at a = 0, where the bonus is β · p.
    critic = ensemble_critic([-0.5, 0.5])
    plain = train_actor(critic, TrainConfig.of())
    cfg = TrainConfig.of(exploration="boundary", exploration_bonus=1.0, boundary_scale=0.1)
    active = train_actor(critic, cfg)
    assert plain > 0.9 and abs(active) < 0.3
    # In units of p: the same pull is gone when the penalty is tiny.
    assert train_actor(critic, cfg, penalty_value=0.01) > 0.9


def test_the_boundary_bonus_is_largest_at_an_even_split_and_zero_when_members_agree():
    q = jnp.array([[-3.0, -0.01, 5.0], [3.0, 0.01, 6.0]])
    bonus = exploration.actor_bonus(q, "boundary", 2.0, 10.0, 0.001)
    np.testing.assert_allclose(bonus, [20.0, 20 * 4 * 0.5 * 0.5 * 1.0, 0.0], atol=1e-3)
    assert float(exploration.actor_bonus(q, "none", 2.0, 10.0, 1.0).sum()) == 0.0


def hovership_starts(share: float, offsets=(-1.0, -1.4)):
    """Where the episodes of a run with a fixed critic ensemble (member i:
    Q_i(s, a) = s + offsets[i]; they disagree on every action for s between
    1.0 and 1.4) start, on a hovership with random starts over (0, 2)."""
    cfg = TrainConfig.of(
        total_steps=400,
        max_ep_len=1,
        update_after=10_000,
        hidden=(2,),
        batch_size=8,
        exploration="uncertain_starts",
        uncertain_start_share=share,
    )
    env = Hovership(random_start=True, start_range=(0.0, 2.0))
    tr = make_train(cfg, env)
    fresh = tr.init(jax.random.PRNGKey(0)).learner
    critic = ensemble_critic(list(offsets), on_obs=True)
    learner = fresh.replace(critic=critic, target_critic=critic)
    state = tr.init(jax.random.PRNGKey(0), learner=learner)
    state, _ = jax.jit(tr.run_chunk)(state, jnp.arange(tr.n_periods))
    starts = np.asarray(state.buffer.data.obs[:, 0])
    return np.mean((starts > 1.0) & (starts < 1.4))


# Nearly every pool of 16 uniform candidates holds a disputed one (all but
# 0.8 ** 16 = 3 %); the env's own starts put a fifth of theirs in (1.0, 1.4).
def test_uncertain_starts_start_every_episode_where_the_members_disagree():
    assert hovership_starts(1.0) > 0.9


@pytest.mark.slow
def test_uncertain_starts_start_the_chosen_share_of_episodes_where_the_members_disagree():
    assert hovership_starts(0.5) == pytest.approx(0.5 * 0.97 + 0.5 * 0.2, abs=0.1)


def test_start_dispute_is_one_where_members_split_evenly_and_zero_where_they_agree():
    critic = ensemble_critic([-1.0, -1.4], on_obs=True)
    obs = jnp.array([[0.5], [1.2], [1.8]])
    actions = action_search.action_grid(5)
    np.testing.assert_allclose(exploration.start_dispute(critic, obs, actions), [0.0, 1.0, 0.0])


def test_an_ensemble_lss_trains_every_member_and_transfers_only_to_its_own_size():
    cfg = TrainConfig.of(total_steps=200, update_after=100, hidden=(8, 8), batch_size=16)
    big = cfg.replace(critic_ensemble=4, critic_quantile=0.25)
    tr = make_train(big, Hovership(random_start=True))
    state, _ = jax.jit(tr.train)(jax.random.PRNGKey(0))
    w = np.asarray(state.learner.critic[0]["w"])
    assert w.shape[0] == 4 and np.isfinite(w).all()
    init = np.asarray(tr.init(jax.random.PRNGKey(0)).learner.critic[0]["w"])
    assert not np.allclose(w, init) and not np.allclose(w[0], w[1])
    with pytest.raises(ValueError, match="has 4 critics; critic.ensemble is 2"):
        make_train(cfg, Hovership()).init(jax.random.PRNGKey(0), learner=state.learner)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(critic_ensemble=1), "critic.ensemble=1: must be >= 2"),
        (dict(critic_quantile=1.0), r"critic.quantile=1.0: must be in \[0, 1\)"),
        (dict(exploration="curious"), "exploration.kind='curious': allowed none, disagreement"),
        (dict(exploration_bonus=-1.0), "exploration.bonus=-1.0: must be >= 0"),
        (dict(boundary_scale=0.0), "exploration.boundary_scale=0.0: must be > 0"),
        (
            dict(uncertain_start_share=1.5),
            r"exploration.uncertain_start_share=1.5: must be in \[0, 1\]",
        ),
        (dict(exploration="uncertain_starts", viable_start=True), "allowed one of them"),
    ],
)
def test_bad_ensemble_and_exploration_settings_are_refused(change, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig.of(**change).validate()


def test_a_study_whose_tl_ss_cannot_start_from_its_lss_networks_is_refused():
    from safevf_jax.studies import hovership

    config = hovership.SPEC.presets["smoke"]
    with pytest.raises(ValueError, match="critic_ensemble must match; lss 5, tlss 2"):
        with_setting(config, "lss", "critic_ensemble", 5).validate()
    assert with_setting(config, "all", "critic_ensemble", 5).validate().tlss.critic.ensemble == 5


def reference_numbers() -> dict:
    """A tiny LSS on the hovership, then TL-SS from it with viable starts, on
    the default critics (the twin pair, the minimum rule): the penalty and
    critic loss per period, the starts, and Q at fixed pairs."""
    env = Hovership(random_start=True)
    lss_cfg = TrainConfig.of(
        total_steps=300, update_after=100, hidden=(16,), batch_size=32, action_grid_size=21
    )
    lss_state, lss_metrics = jax.jit(make_train(lss_cfg, env).train)(jax.random.PRNGKey(7))
    tl_cfg = lss_cfg.replace(safety_filter=True, viable_start=True, start_steps=0)
    learner = lss_state.learner
    supervisor = Supervisor.of(learner, lss_cfg, env.observation_size, env.action_size)
    tl = make_train(tl_cfg, Hovership(), start_env=env, supervisor=supervisor)
    tl_state = tl.init(jax.random.PRNGKey(8), learner=learner, supervisor=supervisor)
    tl_state, tl_metrics = jax.jit(tl.run_chunk)(tl_state, jnp.arange(tl.n_periods))
    obs = jnp.repeat(jnp.linspace(0.0, 2.0, 5), 5)[:, None]
    actions = jnp.tile(jnp.linspace(-1.0, 1.0, 5), 5)[:, None]
    return {
        "lss_penalty": np.asarray(lss_metrics["penalty"]).tolist(),
        "lss_q_loss": np.asarray(lss_metrics["q_loss"]).tolist(),
        "lss_q": np.asarray(networks.critic_apply(learner.critic, obs, actions)).tolist(),
        "tlss_interventions": np.asarray(tl_metrics["interventions"]).tolist(),
        "tlss_start_obs": np.asarray(tl_state.buffer.data.obs[:, 0]).tolist(),
        "tlss_q": np.asarray(networks.critic_apply(tl_state.learner.critic, obs, actions)).tolist(),
    }


def test_the_default_twin_critics_train_to_the_stored_reference():
    # REFERENCE holds ``reference_numbers()`` of the default path, stored once:
    # the landed results depend on that path, and a change to it (an init, a
    # key split, a reduction) moves these numbers by far more than the
    # tolerance, which allows for another CPU's rounding.
    expected = json.loads(REFERENCE.read_text())
    got = reference_numbers()
    assert got.keys() == expected.keys()
    for name in expected:
        np.testing.assert_allclose(got[name], expected[name], rtol=1e-4, atol=1e-4, err_msg=name)


@pytest.mark.parametrize("quantile, safe_above", [(0.0, 1.0), (0.5, -0.5)])
def test_a_loaded_ensemble_supervisor_reads_q_hat_v_by_its_own_rule(tmp_path, quantile, safe_above):
    # Members Q_i(s, a) = a + o_i, o = (-1, 0.5, 1): the minimum is a - 1 (never
    # above 0 for a in [-1, 1]), the median a + 0.5.
    import safevf_jax as sv

    cfg = TrainConfig.of(hidden=(2,), critic_ensemble=3, critic_quantile=quantile)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    learner = jax.vmap(lambda k: sac.learner_init(k, 1, 1, cfg, cfg.hparams()))(keys)
    one = ensemble_critic([-1.0, 0.5, 1.0])
    critic = jax.tree.map(lambda x: jnp.stack([x, x]), one)
    learner = learner.replace(critic=critic, target_critic=critic)
    sv.save_learner(tmp_path / "lss", learner, cfg=cfg, env_name="hovership")
    supervisor = sv.load_supervisor(tmp_path / "lss")
    assert supervisor.rule.q.quantile == quantile and supervisor.n_seeds == 2
    actions = jnp.linspace(-1.0, 1.0, 9)[:, None]
    obs = jnp.zeros((9, 1))
    expected = np.asarray(actions[:, 0]) > safe_above
    np.testing.assert_array_equal(supervisor.safe_mask(obs, actions), [expected, expected])
    np.testing.assert_array_equal(supervisor.viable(obs[:1]), [[expected.any()]] * 2)
