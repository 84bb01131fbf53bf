"""A tiny LSS on the hovership learns which heights are safe, and shields a task."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.hovership import Hovership, HovershipParams, action_from_thrust
from safevf_jax import evaluation
from safevf_jax.config import TrainConfig
from safevf_jax.supervisor import Supervisor
from safevf_jax.train import make_train
from safevf_jax.truth.hovership import brute_force

LSS = TrainConfig.of(
    total_steps=2000, hidden=(64, 64), update_after=200, lr=3e-3, batch_size=64, max_ep_len=50
)


@pytest.fixture(scope="module")
def lss_learner():
    trainer = make_train(LSS, Hovership(random_start=True))
    state, _ = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    return state.learner


def test_tiny_lss_separates_safe_from_doomed_heights(lss_learner):
    truth = brute_force()
    s_grid, a_grid, q_v = truth.s_grid, truth.a_grid, truth.q_v
    obs = jnp.asarray(s_grid)[:, None]
    actions = action_from_thrust(jnp.asarray(a_grid), HovershipParams())[:, None]
    q_hat = np.asarray(evaluation.viable_set_estimate(lss_learner.critic, obs, actions))
    safe_rows, doomed_rows = s_grid >= 1.6, s_grid <= 0.5
    # Every clearly safe height keeps some safe action; most of its pairs are called safe.
    assert q_hat[safe_rows].any(axis=1).all()
    assert q_hat[safe_rows].mean() > 0.9
    # No doomed height has any action called safe.
    assert not q_hat[doomed_rows].any()
    assert q_v[safe_rows].all() and not q_v[doomed_rows].any()


def test_tl_ss_from_the_tiny_supervisor_fails_less_than_sac_pa(lss_learner):
    # Both arms act uniformly at random for all 1,000 steps from h = 1.3, so
    # only the supervisor's filter tells them apart. A random thrust averages
    # 0.4, under the 0.1 + tanh(0.75 x 0.7) = 0.58 that holds the ship at 1.3:
    # unshielded, it sinks into the stronger field below and hits the ground.
    task = TrainConfig.of(
        total_steps=1000, hidden=(64, 64), update_after=200, start_steps=1000, lr=1e-3,
        batch_size=64, gamma=0.8, alpha=0.05, penalty_init=50.0, penalty_lr=1.0,
    )  # fmt: skip
    env = Hovership(init_height=1.3)
    failures = {}
    supervisor = Supervisor.of(lss_learner, LSS, env.observation_size, env.action_size)
    for name, cfg, starts in (
        ("tlss", task.replace(safety_filter=True),
         dict(learner=lss_learner, supervisor=supervisor)),
        ("sacpa", task, {}),
    ):  # fmt: skip
        trainer = make_train(cfg, env, supervisor=starts.get("supervisor"))
        state = trainer.init(jax.random.PRNGKey(1), **starts)
        _, metrics = jax.jit(trainer.run_chunk)(state, jnp.arange(trainer.n_periods))
        failures[name] = int(metrics["failures"].sum())
        failures[name + "_virtual"] = int(metrics["virtual_steps"].sum())
    assert failures["sacpa"] >= 20
    # The filter keeps TL-SS out of failures, and out of the empty sets that
    # would end its episodes in virtual failures instead.
    assert failures["tlss"] <= failures["sacpa"] // 10
    assert failures["tlss_virtual"] <= failures["sacpa"] // 10


def test_bonus_penalty_rises_exactly_while_a_sampled_value_exceeds_it():
    # With one critic step per round, the period's "violation" is the mean over
    # its 50 gradient steps of the fraction of the batch with Q̂ > p. Two
    # starting penalties, one per seed of one program.
    p0s = (0.0, 1e3)
    cfg = LSS.replace(
        total_steps=1000, hidden=(32, 32), batch_size=32, pi_update_every=1,
        penalty_criterion="bonus", penalty_lr=1.0, alpha=1.5,
    )  # fmt: skip
    train = make_train(cfg, Hovership(random_start=True)).train
    keys = jnp.stack([jax.random.PRNGKey(0)] * len(p0s))
    hp = cfg.seed_hparams(len(p0s), penalty_init=p0s)
    _, metrics = jax.jit(jax.vmap(train))(keys, hp)
    for seed, p0 in enumerate(p0s):
        p = np.concatenate([[p0], np.asarray(metrics["penalty"][seed])])
        violation = np.asarray(metrics["violation"][seed])
        # Each step raises p by penalty_lr (1) times that fraction: 50 x the period's mean.
        np.testing.assert_allclose(np.diff(p), 50 * violation, atol=1e-4)
        if p0 == 0.0:
            # The entropy bonus makes viable values positive: p climbs after them.
            assert violation[4:].max() > 0 and p[-1] > 1.0
            assert np.all(np.diff(p)[violation == 0] == 0)
        else:
            # No value the critic holds comes near 1,000: p never moves.
            assert np.all(p == p0) and np.all(violation == 0)
