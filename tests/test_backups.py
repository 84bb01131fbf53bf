"""The critic's targets: the safety Bellman backup by hand and on a rail whose
viable pairs are known, the target's action choices, and γ's annealing."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probe_envs import (
    DoubleIntegratorEnv,
    RailEnv,
    constant_actor,
    ensemble_critic,
    linear_supervisor,
)

from envs import pointmass
from envs.cartpole import CartPole
from envs.cartpole import is_failed as cartpole_failed
from envs.hovership import Hovership
from envs.pendulum import SafePendulum
from envs.pendulum import is_failed as pendulum_failed
from safevf_jax import backups, evaluation, networks, run_study
from safevf_jax.config import TrainConfig
from safevf_jax.studies import hovership
from safevf_jax.train import make_train, period_hparams

BELLMAN = TrainConfig.of(supervisor_objective="safety_bellman")


def test_the_safety_bellman_target_by_hand():
    gamma = 0.9
    # A safe successor with margin 0.5: its own margin caps V(s') = 0.8, and
    # V(s') = 0.2 lowers it: 0.1 * 0.5 + 0.9 * 0.5 = 0.5, 0.1 * 0.5 + 0.9 * 0.2 = 0.23.
    # A terminal one counts its margin alone; a failure counts at most 0,
    # even on the boundary (margin 0.3 of a virtual step's stand-in).
    margin = jnp.array([0.5, 0.5, 0.5, -0.4, 0.3])
    failed = jnp.array([0.0, 0.0, 0.0, 1.0, 1.0])
    terminal = jnp.array([0.0, 0.0, 1.0, 1.0, 1.0])
    v_next = jnp.array([0.8, 0.2, -5.0, 9.0, 9.0])
    target = backups.safety_bellman_target(margin, failed, terminal, v_next, gamma)
    np.testing.assert_allclose(target, [0.5, 0.23, 0.5, -0.4, 0.0], atol=1e-6)
    # With a failure depth of 1, both failures count -1 and the rest as before.
    deep = backups.safety_bellman_target(margin, failed, terminal, v_next, gamma, failure_depth=1.0)
    np.testing.assert_allclose(deep, [0.5, 0.23, 0.5, -1.0, -1.0], atol=1e-6)


def test_the_deterministic_target_ignores_the_key_and_soft_pays_the_entropy():
    critic = linear_supervisor(0.5)  # Q(s, a) = a + 0.5
    actor = constant_actor(0.3)  # mean action 0.3, log std 0
    obs = jnp.zeros((4, 1))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)

    def value(target, key, objective="penalty"):
        cfg = TrainConfig.of(critic_target=target, supervisor_objective=objective)
        return backups.make_next_value(cfg, networks.q_hat(cfg))(critic, actor, obs, 2.0, key)

    np.testing.assert_allclose(value("deterministic", keys[0]), 0.8, atol=1e-6)
    np.testing.assert_array_equal(value("deterministic", keys[0]), value("deterministic", keys[1]))
    sampled = value("no_entropy", keys[0])
    assert not np.allclose(sampled, value("no_entropy", keys[1]))
    action, logp = networks.actor_sample(actor, obs, keys[0])
    np.testing.assert_allclose(sampled, action[:, 0] + 0.5, atol=1e-6)
    np.testing.assert_allclose(value("soft", keys[0]), sampled - 2.0 * logp, atol=1e-5)
    # A margin earns no entropy bonus.
    np.testing.assert_array_equal(value("soft", keys[0], "safety_bellman"), sampled)


def test_the_max_target_takes_the_best_searched_action_or_the_mean():
    obs = jnp.zeros((3, 1))
    actor = constant_actor(0.3)
    cfg = TrainConfig.of(critic_target="max", target_actions=5)  # the grid -1, -0.5, 0, 0.5, 1
    next_value = backups.make_next_value(cfg, networks.q_hat(cfg))
    key = jax.random.PRNGKey(0)
    # Q = a + 0.5 peaks at the grid's end; Q = 0.1 - |a - 0.3| (min of two
    # members) at the mean, between grid points.
    np.testing.assert_allclose(next_value(linear_supervisor(0.5), actor, obs, 2.0, key), 1.5)
    tent = ensemble_critic([-0.2, 0.4], slopes=[1.0, -1.0])
    np.testing.assert_allclose(next_value(tent, actor, obs, 2.0, key), 0.1, atol=1e-6)


def test_safety_bellman_learns_the_rail_s_viable_pairs():
    cfg = BELLMAN.replace(
        total_steps=3000, start_steps=3000, update_after=200, hidden=(32, 32),
        lr=3e-3, batch_size=64, gamma=0.8, alpha=0.1, max_ep_len=50,
    )  # fmt: skip
    state, _ = jax.jit(make_train(cfg, RailEnv()).train)(jax.random.PRNGKey(0))
    s, a = np.linspace(-1, 1, 41), np.linspace(-1, 1, 21)
    called_safe = np.asarray(
        evaluation.viable_set_estimate(state.learner.critic, s[:, None], a[:, None])
    )
    viable = np.abs(s[:, None] + RailEnv.speed * a[None, :]) <= 1.0
    assert 0.1 < 1 - viable.mean() and np.mean(called_safe == viable) > 0.95
    # The penalty is not the supervisor's objective: it never moves.
    assert float(state.learner.penalty.value) == cfg.penalty.init


def test_safety_bellman_s_zero_level_set_is_near_the_double_integrator_s_kernel():
    """With the max target and γ annealed from 0.9 to 0.99, {max_a Q > 0}
    agrees with the closed-form kernel on 98 % of a state grid, and every
    state it gets wrong lies within 0.1 in position of the kernel's boundary
    (the kernel at |v| = 1 ends 0.45 short of the wall)."""
    cfg = BELLMAN.replace(
        total_steps=4000, start_steps=4000, update_after=200, hidden=(32, 32),
        lr=3e-3, batch_size=64, gamma=0.9, gamma_anneal_to=0.99, alpha=0.1, max_ep_len=100,
        critic_target="max",
    )  # fmt: skip
    state, _ = jax.jit(make_train(cfg, DoubleIntegratorEnv()).train)(jax.random.PRNGKey(0))
    p, v = np.meshgrid(np.linspace(-1, 1, 81), np.linspace(-1, 1, 41), indexing="ij")
    states = np.stack([p.ravel(), v.ravel()], -1)
    called = np.asarray(
        evaluation.viable_set_estimate(
            state.learner.critic, states, np.linspace(-1, 1, 21)[:, None]
        )
    ).any(-1)
    kernel = np.asarray(pointmass.axis_viable(states[:, 0], states[:, 1]))
    params = pointmass.PointMassParams()
    reach_up = np.asarray(pointmass.braking_reach(np.maximum(states[:, 1], 0.0), params))
    reach_down = np.asarray(pointmass.braking_reach(np.maximum(-states[:, 1], 0.0), params))
    to_boundary = np.minimum(
        np.abs(states[:, 0] - (1.0 - reach_up)), np.abs(states[:, 0] + 1.0 - reach_down)
    )
    wrong = called != kernel
    assert wrong.mean() < 0.02
    assert to_boundary[wrong].max() <= 0.1


def test_gamma_anneals_geometrically_from_the_first_update_to_the_end():
    cfg = TrainConfig.of(total_steps=2200, update_after=200, gamma=0.9, gamma_anneal_to=0.999)
    hp = cfg.hparams()

    def gamma_at(step):
        return float(period_hparams(cfg, hp, step).gamma)

    # 1 - γ goes from 0.1 to 0.001, through their geometric mean 0.01 halfway.
    assert gamma_at(200) == pytest.approx(0.9)
    assert gamma_at(1200) == pytest.approx(0.99, abs=1e-5)
    assert gamma_at(2200) == pytest.approx(0.999, abs=1e-6)
    assert float(period_hparams(cfg.replace(gamma_anneal_to=0.0), hp, 1200).gamma) == (
        pytest.approx(0.9)
    )


@pytest.mark.parametrize(
    "changes, message",
    [
        (
            dict(supervisor_objective="hj"),
            "critic.objective='hj': allowed penalty, safety_bellman",
        ),
        (
            dict(critic_target="mean"),
            "critic.target='mean': allowed soft, no_entropy, deterministic, max",
        ),
        (dict(target_actions=1), "critic.target_actions=1: must be an integer >= 2"),
        (dict(failure_depth=-1.0), "critic.failure_depth=-1.0: must be >= 0"),
        (dict(gamma=0.9, gamma_anneal_to=0.8), "sac.gamma_anneal_to=0.8: must be 0 (off) or in"),
        (dict(gamma=1.0, gamma_anneal_to=0.99), "sac.gamma_anneal_to=0.99"),
    ],
)
def test_bad_objective_settings_are_refused_by_name(changes, message):
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        TrainConfig().replace(**changes).validate()


def test_safety_bellman_on_an_env_without_a_margin_is_one_line(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"^Hovership has no failure_margin\(obs\)"):
        make_train(BELLMAN, Hovership())
    argv = ["--preset", "smoke", "--set", "lss.supervisor_objective=safety_bellman"]
    assert run_study(hovership.SPEC, [*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "error: lss: Hovership has no failure_margin(obs): "
        "supervisor_objective='safety_bellman' backs it up"
    )
    assert not any(tmp_path.iterdir())


def test_the_env_check_comes_after_the_devices_are_set(tmp_path):
    # Checking the cart-pole's margin starts jax: before --cpu-devices took
    # effect, that flag would be refused instead of the missing checkpoint.
    argv = ["--preset", "smoke", "--phase", "transfer", "--cpu-devices", "2",
            "--safety-checkpoint", str(tmp_path / "none"), "--out", str(tmp_path),
            "--set", "task.supervisor_objective=safety_bellman"]  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.cartpole", *argv],
        cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 2
    assert (
        proc.stderr.strip()
        == f"error: --safety-checkpoint: checkpoint '{tmp_path / 'none'}' does not exist"
    )
    assert not any(tmp_path.iterdir())


def test_the_margin_is_positive_exactly_where_the_state_has_not_failed():
    states = jax.random.uniform(jax.random.PRNGKey(2), (500, 4), minval=-3.0, maxval=3.0)
    cartpole, pendulum = CartPole(), SafePendulum()
    for margin, is_failed in (
        (jax.vmap(cartpole.failure_margin)(jax.vmap(cartpole.observe)(states)),
         jax.vmap(lambda s: cartpole_failed(s, cartpole.params))(states)),
        (jax.vmap(pendulum.failure_margin)(states), jax.vmap(pendulum_failed)(states)),
    ):  # fmt: skip
        assert 0.1 < float(jnp.mean(is_failed)) < 0.95
        np.testing.assert_array_equal(np.asarray(margin > 0), ~np.asarray(is_failed))
