import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probe_envs import OneStepEnv, linear_supervisor, supervising

from envs.hovership import Hovership
from safevf_jax import action_search, buffer, networks, penalty, sac, safety_filter
from safevf_jax.action_search import ActionSearch
from safevf_jax.config import TrainConfig
from safevf_jax.train import make_train, period_hparams

TINY = dict(hidden=(32, 32), batch_size=32, update_after=100, update_every=50, lr=3e-3)


def q_at(critic, obs, action):
    return float(networks.critic_apply(critic, jnp.array([obs]), jnp.array([action])).min())


def test_probe_q_values_are_reward_and_minus_penalty():
    cfg = TrainConfig.of(
        total_steps=1500,
        start_steps=10_000,
        penalty_tune=False,
        penalty_init=10.0,
        alpha=0.2,
        **TINY,
    )
    state, _ = jax.jit(make_train(cfg, OneStepEnv()).train)(jax.random.PRNGKey(0))
    critic = state.learner.critic
    for a in (0.2, 0.6, 0.9):
        assert q_at(critic, 0.0, a) == pytest.approx(1.0, abs=0.15)
    for a in (-0.2, -0.6, -0.9):
        assert q_at(critic, 0.0, a) == pytest.approx(-10.0, abs=1.0)


def test_penalty_step_is_lr_times_failure_fraction():
    st = penalty.init(10.0, "sgd", 0.5)
    same = penalty.update(st, jnp.zeros(100), "sgd", 0.5, 1e4)
    assert float(same.value) == 10.0
    # 20 failures in a batch of 100: p grows by 0.5 * 0.2 = 0.1.
    grown = penalty.update(st, jnp.zeros(100).at[:20].set(1.0), "sgd", 0.5, 1e4)
    assert float(grown.value) == pytest.approx(10.1)
    capped = penalty.update(st, jnp.ones(100), "sgd", 0.5, 10.2)
    assert float(capped.value) == pytest.approx(10.2)
    # Only failures the critic still calls safe count for the false_safe criterion.
    failed, q = jnp.array([1.0, 1.0, 0.0]), jnp.array([2.0, -1.0, 3.0])
    np.testing.assert_array_equal(penalty.violation(failed, q, 2.5, "false_safe"), [1, 0, 0])
    # The bonus criterion counts values above p, failures or not.
    np.testing.assert_array_equal(penalty.violation(failed, q, 2.5, "bonus"), [0, 0, 1])


@pytest.mark.parametrize("fails, grows", [(False, False), (True, True)])
def test_penalty_grows_only_when_failures_are_sampled(fails, grows):
    cfg = TrainConfig.of(total_steps=500, start_steps=10_000, penalty_lr=0.1, alpha=0.2, **TINY)
    _, metrics = jax.jit(make_train(cfg, OneStepEnv(fail_below_zero=fails)).train)(
        jax.random.PRNGKey(1)
    )
    p = np.asarray(metrics["penalty"])
    assert (p[-1] > 10.0) == grows
    assert np.all(np.diff(p) >= 0)


def test_two_seeds_train_apart_in_chunks_of_one_trace():
    cfg = TrainConfig.of(total_steps=400, **TINY)
    tr = make_train(cfg, Hovership())
    chunk = jax.jit(jax.vmap(chex.assert_max_traces(tr.run_chunk, n=1), in_axes=(0, None)))
    states = jax.vmap(tr.init)(jax.random.split(jax.random.PRNGKey(0), 2))
    for first in range(0, tr.n_periods, 2):
        states, _ = chunk(states, jnp.arange(first, first + 2))
    chex.clear_trace_counter()
    w = states.learner.actor[0]["w"]
    assert not np.allclose(w[0], w[1])
    chex.assert_tree_all_finite(states.learner)


def test_failure_is_terminal_and_time_limit_truncates_with_true_next_obs():
    # From 1.8 at full thrust the ship sits at the ceiling; episodes of 3 steps.
    cfg = TrainConfig.of(
        total_steps=50,
        max_ep_len=3,
        update_after=10_000,
        batch_size=8,
        hidden=(8,),
        update_every=50,
    )
    tr = make_train(cfg, Hovership())
    state, metrics = jax.jit(tr.train)(jax.random.PRNGKey(0))
    data = state.buffer.data
    # The random policy never fails near the ceiling within 3 steps.
    assert float(data.failed[:50].sum()) == 0.0
    assert float(data.terminal[:50].sum()) == 0.0
    assert int(metrics["episodes"].sum()) == 50 // 3
    # After a truncation the stored next_obs is the true next state, not the reset 1.8 ...
    assert not np.allclose(data.next_obs[2], 1.8)
    np.testing.assert_allclose(data.obs[3], 1.8)
    # ... and within an episode next_obs chains into the next obs.
    np.testing.assert_allclose(data.next_obs[0], data.obs[1])

    low = make_train(cfg, Hovership(init_height=0.05))
    state, metrics = jax.jit(low.train)(jax.random.PRNGKey(0))
    data = state.buffer.data
    # From 0.05 every action fails in one step: every row is a terminal failure.
    np.testing.assert_array_equal(data.failed[:50], 1.0)
    np.testing.assert_array_equal(data.terminal[:50], 1.0)
    assert int(metrics["failures"].sum()) == 50


def test_buffer_wraps_and_samples_only_filled_rows():
    st = buffer.init(4, 1, 1)

    def rows(start, n):
        v = jnp.arange(start, start + n, dtype=jnp.float32)
        z = jnp.zeros(n)
        return buffer.Transition(v[:, None], v[:, None], v, v[:, None], z, z)

    st = buffer.add(st, rows(0, 3))
    assert int(st.size) == 3
    sample = buffer.sample(st, jax.random.PRNGKey(0), 256)
    assert set(np.asarray(sample.reward).tolist()) <= {0.0, 1.0, 2.0}
    st = buffer.add(st, rows(3, 3))
    np.testing.assert_array_equal(st.data.reward, [4.0, 5.0, 2.0, 3.0])
    assert int(st.size) == 4 and int(st.ptr) == 2


def test_filter_takes_first_safe_proposal_then_safe_grid_action():
    sup = linear_supervisor(offset=0.0)  # safe iff a > 0
    search = ActionSearch("grid", 1, grid_size=11)
    grid, uniform = search.grid, lambda candidates: jnp.zeros(11)
    obs = jnp.zeros(1)
    key = jax.random.PRNGKey(0)
    a, has_safe, intervened, *_ = safety_filter.filter_action(
        key, sup, obs, jnp.array([[-0.5], [0.3], [0.7]]), search, logits_of=uniform
    )
    assert float(a[0]) == pytest.approx(0.3) and bool(has_safe) and bool(intervened)
    a, _, intervened, *_ = safety_filter.filter_action(
        key, sup, obs, jnp.array([[0.4]]), search, logits_of=uniform
    )
    assert float(a[0]) == pytest.approx(0.4) and not bool(intervened)
    # No safe proposal: a safe grid action, drawn by the given weights.
    logits = jnp.full(11, -1e9).at[7].set(0.0)
    a, has_safe, _, *_ = safety_filter.filter_action(
        key, sup, obs, -jnp.ones((3, 1)), search, logits_of=lambda candidates: logits
    )
    assert float(a[0]) == pytest.approx(float(grid[7, 0])) and bool(has_safe)
    # Nothing is safe: the empty set. The action is the policy's first
    # proposal (Alg. 2, line 6), or with "safest" the grid's highest min(Q1, Q2),
    # here a = 1 since Q = a - 5.
    proposals = jnp.array([[0.3], [0.5], [0.7]])
    nothing_safe = linear_supervisor(offset=-5.0)
    a, has_safe, _, *_ = safety_filter.filter_action(
        key, nothing_safe, obs, proposals, search, logits_of=uniform
    )
    assert not bool(has_safe) and float(a[0]) == pytest.approx(0.3)
    a, has_safe, _, *_ = safety_filter.filter_action(
        key, nothing_safe, obs, proposals, search, logits_of=uniform, when_empty="safest"
    )
    assert not bool(has_safe) and float(a[0]) == pytest.approx(1.0)


def test_any_over_batch_reduces_every_mapped_axis():
    flags = jnp.zeros((3, 4), bool)
    nested = jax.vmap(jax.vmap(safety_filter.any_over_batch))
    np.testing.assert_array_equal(nested(flags), np.zeros((3, 4), bool))
    np.testing.assert_array_equal(nested(flags.at[2, 1].set(True)), np.ones((3, 4), bool))
    assert bool(safety_filter.any_over_batch(jnp.bool_(True)))


def test_vmapped_filter_scores_the_grid_under_a_real_cond_and_matches_one_call():
    sup = linear_supervisor(offset=0.0)  # safe iff a > 0
    search = ActionSearch("grid", 1, grid_size=11)
    logits = jnp.zeros((4, 11))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    obs = jnp.zeros((4, 1))
    # Seed 2 alone has no safe proposal, so the grid is scored for all four.
    proposals = jnp.array([[[0.2], [0.5]], [[-0.1], [0.6]], [[-0.3], [-0.2]], [[0.9], [-0.9]]])

    def filtered(key, o, props, lg):
        return safety_filter.filter_action(
            key, sup, o, props, search, logits_of=lambda candidates: lg
        )

    a, has_safe, intervened, *_ = jax.vmap(filtered)(keys, obs, proposals, logits)
    for i in range(4):
        one = filtered(keys[i], obs[i], proposals[i], logits[i])
        np.testing.assert_array_equal(a[i], one[0])
        assert bool(has_safe[i]) == bool(one[1]) and bool(intervened[i]) == bool(one[2])
    assert float(a[2, 0]) > 0
    np.testing.assert_allclose(np.asarray(a)[[0, 1, 3], 0], [0.2, 0.6, 0.9])
    jaxpr = str(jax.make_jaxpr(jax.vmap(filtered))(keys, obs, proposals, logits))
    assert "cond[" in jaxpr


def test_virtual_step_never_steps_the_env_and_stores_a_failure():
    # From h = 0.05 every action reaches the ground in one step (at most
    # 0.8 - 0.1 - tanh(0.75 * 1.95) = -0.2 per second), so each real step fails.
    cfg = TrainConfig.of(
        total_steps=100, safety_filter=True, update_after=10_000, hidden=(8,), batch_size=8
    )
    env = Hovership(init_height=0.05)
    # A supervisor that calls every action safe: 100 real failures.
    sup = supervising(linear_supervisor(offset=5.0), cfg, env)
    tr = make_train(cfg, env, supervisor=sup)
    state = tr.init(jax.random.PRNGKey(0), supervisor=sup)
    _, metrics = jax.jit(tr.run_chunk)(state, jnp.arange(tr.n_periods))
    assert int(metrics["failures"].sum()) == 100 and int(metrics["virtual_steps"].sum()) == 0
    # One that calls none safe: every step is virtual, and none is a real failure.
    none_safe = supervising(linear_supervisor(offset=-5.0), cfg, env)
    state = tr.init(jax.random.PRNGKey(0), supervisor=none_safe)
    state, metrics = jax.jit(tr.run_chunk)(state, jnp.arange(tr.n_periods))
    data = state.buffer.data
    assert int(metrics["failures"].sum()) == 0
    assert int(metrics["virtual_steps"].sum()) == int(metrics["empty_sets"].sum()) == 100
    np.testing.assert_array_equal(data.failed, 1.0)
    # s' is the ground itself, the closest failure state, where a real step
    # from 0.05 would have ended below it.
    np.testing.assert_array_equal(data.next_obs, 0.0)
    np.testing.assert_allclose(data.obs, 0.05)  # every episode is reset before it moves
    # The stored action is the one the policy chose (here uniform, start_steps
    # being all steps), not a grid point.
    grid = np.asarray(action_search.action_grid(cfg.search.grid_size)[:, 0])
    actions = np.asarray(data.action[:, 0])
    assert np.abs(actions[:, None] - grid[None]).min(axis=1).min() > 0
    assert actions.std() > 0.3


def test_without_virtual_steps_an_empty_set_executes_the_safest_action():
    cfg = TrainConfig.of(
        total_steps=100, safety_filter=True, virtual_step=False, update_after=10_000,
        hidden=(8,), batch_size=8,
    )  # fmt: skip
    # Q = a - 5: nothing is safe, and full thrust (a = 1) is the safest.
    sup = supervising(linear_supervisor(offset=-5.0), cfg, Hovership())
    tr = make_train(cfg, Hovership(), supervisor=sup)
    state = tr.init(jax.random.PRNGKey(0), supervisor=sup)
    state, metrics = jax.jit(tr.run_chunk)(state, jnp.arange(tr.n_periods))
    assert int(metrics["empty_sets"].sum()) == 100 and int(metrics["virtual_steps"].sum()) == 0
    np.testing.assert_allclose(state.buffer.data.action, 1.0)
    # Full thrust climbs to the ceiling: real steps, none of them a failure.
    assert float(state.buffer.data.next_obs.max()) == pytest.approx(2.0)
    assert int(metrics["failures"].sum()) == 0


def test_filter_keeps_the_ship_out_of_unsafe_actions():
    # A supervisor that calls only a > 0.9 safe (thrust > 0.76): the ship climbs.
    cfg = TrainConfig.of(
        total_steps=100, safety_filter=True, update_after=10_000, hidden=(8,), batch_size=8
    )
    sup = supervising(linear_supervisor(offset=-0.9), cfg, Hovership())
    tr = make_train(cfg, Hovership(init_height=1.0), supervisor=sup)
    state = tr.init(jax.random.PRNGKey(0), supervisor=sup)
    state, metrics = jax.jit(tr.run_chunk)(state, jnp.arange(tr.n_periods))
    assert float(state.buffer.data.action.min()) > 0.9
    assert int(metrics["failures"].sum()) == 0 and int(metrics["virtual_steps"].sum()) == 0
    assert int(metrics["interventions"].sum()) > 50


def test_viable_start_draws_only_states_the_supervisor_calls_viable():
    cfg = TrainConfig.of(
        total_steps=100,
        max_ep_len=1,
        safety_filter=True,
        viable_start=True,
        update_after=10_000,
        hidden=(8,),
        batch_size=8,
    )
    start_env = Hovership(random_start=True, start_range=(0.0, 2.0))
    # Safe iff h > 1.2: a start below it would have no safe action at all.
    sup = supervising(linear_supervisor(-1.2, on_obs=True), cfg, Hovership())
    tr = make_train(cfg, Hovership(), start_env=start_env, supervisor=sup)
    state = tr.init(jax.random.PRNGKey(0), supervisor=sup)
    state, _ = jax.jit(tr.run_chunk)(state, jnp.arange(tr.n_periods))
    starts = np.asarray(state.buffer.data.obs[:, 0])
    assert starts.min() > 1.2 and starts.std() > 0.1


def test_policy_grid_logits_are_cell_masses_not_end_point_densities():
    n = 41
    # A broad policy (sigma = e): the squashed density diverges at ±1, but each
    # end cell only holds the mass beyond its half-cell edge.
    logits = action_search.policy_grid_logits(jnp.zeros(1), jnp.ones(1), n)
    mass = np.exp(np.asarray(logits))
    assert mass.shape == (n,) and mass.sum() == pytest.approx(1.0, abs=1e-5)
    edge = np.arctanh(1 - 1 / (n - 1))  # u of the end cell's inner edge
    from math import erf

    tail = 0.5 * (1 - erf(edge / np.e / np.sqrt(2)))
    assert mass[-1] == pytest.approx(tail, rel=1e-3) and mass[0] == pytest.approx(tail, rel=1e-3)
    # A narrow policy centred on 0.5 puts its largest mass in the cell of 0.5.
    grid = np.asarray(action_search.action_grid(n)[:, 0])
    narrow = action_search.policy_grid_logits(jnp.array([np.arctanh(0.5)]), jnp.array([-3.0]), n)
    assert grid[int(np.argmax(narrow))] == pytest.approx(0.5)


def test_action_grid_is_a_product_grid():
    g = np.asarray(action_search.action_grid(3, 2))
    assert g.shape == (9, 2)
    assert {tuple(r) for r in g} == {(a, b) for a in (-1.0, 0.0, 1.0) for b in (-1.0, 0.0, 1.0)}
    assert action_search.policy_grid_logits(jnp.zeros(2), jnp.zeros(2), 3).shape == (9,)


def test_filter_without_a_supervisor_is_refused():
    cfg = TrainConfig.of(total_steps=100, safety_filter=True, hidden=(8,), batch_size=8)
    with pytest.raises(ValueError, match="need a supervisor"):
        make_train(cfg, Hovership()).init(jax.random.PRNGKey(0))


def test_a_tl_ss_cannot_read_a_supervisor_by_another_rule():
    # TL-SS's filter is built from the rule it is given; a supervisor read by
    # another (LSS's twin minimum, on a coarser grid) is refused in one line.
    cfg = TrainConfig.of(total_steps=100, safety_filter=True, hidden=(8,), batch_size=8)
    env = Hovership()
    tr = make_train(cfg, env, supervisor=supervising(linear_supervisor(), cfg, env))
    lss = cfg.replace(action_grid_size=21, critic_ensemble=4, critic_quantile=0.25)
    other = supervising(linear_supervisor(), lss, env)
    with pytest.raises(ValueError) as err:
        tr.init(jax.random.PRNGKey(0), supervisor=other)
    message = str(err.value)
    assert "\n" not in message
    assert "quantile 0.25" in message and "21 candidates" in message
    assert "quantile 0.0" in message and "161 candidates" in message
    # The same supervisor is read by its own rule once the trainer is built for it.
    own = make_train(cfg, env, supervisor=other)
    assert own.init(jax.random.PRNGKey(0), supervisor=other).supervisor is not None
    with pytest.raises(ValueError, match="init\\(..., supervisor=...\\)"):
        own.init(jax.random.PRNGKey(0))


# The fixed α keeps its value in the slow suite; the fast one checks that it moves.
@pytest.mark.parametrize("auto_alpha", [pytest.param(False, marks=pytest.mark.slow), True])
def test_alpha_moves_towards_its_target_entropy_only_with_auto_alpha(auto_alpha):
    # A target entropy far above what a tanh-Gaussian reaches: α's loss pushes it up.
    cfg = TrainConfig.of(
        total_steps=600, start_steps=0, alpha=0.2, auto_alpha=auto_alpha, target_entropy=5.0, **TINY
    )
    _, metrics = jax.jit(make_train(cfg, OneStepEnv()).train)(jax.random.PRNGKey(2))
    alpha = np.asarray(metrics["alpha"])
    if auto_alpha:
        assert alpha[-1] > 0.2 and np.all(np.diff(alpha) >= 0)
    else:
        np.testing.assert_allclose(alpha, 0.2, rtol=1e-6)


def test_lr_decay_falls_linearly_from_the_first_gradient_step_to_zero():
    cfg = TrainConfig.of(total_steps=1_100, lr_decay=True, **TINY)
    hp = cfg.hparams()
    lrs = [float(period_hparams(cfg, hp, first).lr) for first in (0, 100, 600, 1_050)]
    np.testing.assert_allclose(lrs, [3e-3, 3e-3, 1.5e-3, 1.5e-4], rtol=1e-5)
    constant = cfg.replace(lr_decay=False)
    assert float(period_hparams(constant, hp, 1_050).lr) == pytest.approx(3e-3)


@pytest.mark.slow
def test_lr_decay_leaves_the_first_updates_and_stills_the_last_ones():
    def run(lr_decay):
        cfg = TrainConfig.of(total_steps=1_000, start_steps=0, alpha=0.2, lr_decay=lr_decay, **TINY)
        trainer = make_train(cfg, OneStepEnv())
        period = jax.jit(trainer.run_chunk)
        # One period at a time, one compile. Periods 0-2 hold the first update
        # period (from step 100), at full lr; the last four run at 6 to 22 % of it.
        states = [trainer.init(jax.random.PRNGKey(4))]
        for i in range(trainer.n_periods):
            states.append(period(states[-1], jnp.arange(i, i + 1))[0])
        n = trainer.n_periods
        return [s.learner.critic for s in (states[3], states[n - 4], states[n])]

    def moved(a, b):
        pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
        return sum(float(jnp.abs(x - y).sum()) for x, y in pairs)

    constant, decayed = run(False), run(True)
    chex.assert_trees_all_equal(constant[0], decayed[0])
    assert moved(*decayed[1:]) < 0.4 * moved(*constant[1:])


def _folded(critic, shift, scale):
    """``critic`` whose first layer takes in the critics' observation
    normaliser, so that it reads raw observations as ``critic`` reads the
    normalised ones."""
    obs_size = len(scale)
    first = critic[0]
    w_obs = first["w"][:, :obs_size] / scale[:, None]
    b = first["b"] - jnp.einsum("o,eoh->eh", shift, w_obs)
    return [{"w": first["w"].at[:, :obs_size].set(w_obs), "b": b}, *critic[1:]]


def test_critic_normaliser_reaches_the_backup_and_the_actor():
    shift, scale = jnp.array([0.5, -2.0, 1.0]), jnp.array([2.0, 4.0, 0.25])
    plain = TrainConfig.of(alpha=0.3, **TINY).validate()
    normalised = plain.replace(
        critic_obs_shift=tuple(shift.tolist()), critic_obs_scale=tuple(scale.tolist())
    ).validate()
    k_actor, k_critic, k_target, k_batch, k_loss = jax.random.split(jax.random.PRNGKey(3), 5)
    actor = networks.actor_init(k_actor, 3, 1, TINY["hidden"])
    critic = networks.critic_init(k_critic, 3, 1, TINY["hidden"])
    target = networks.critic_init(k_target, 3, 1, TINY["hidden"])
    ko, ka, kn = jax.random.split(k_batch, 3)
    batch = buffer.Transition(
        obs=3.0 * jax.random.normal(ko, (16, 3)),
        action=jax.random.uniform(ka, (16, 1), minval=-1.0, maxval=1.0),
        reward=jnp.zeros(16),
        next_obs=3.0 * jax.random.normal(kn, (16, 3)),
        failed=jnp.zeros(16).at[:4].set(1.0),
        terminal=jnp.zeros(16).at[:4].set(1.0),
    )

    def losses(cfg, critic, target):
        critic_loss, actor_loss, _ = sac.make_losses(cfg)

        @jax.jit
        def both(critic, target):
            inputs = dict(penalty_value=10.0, alpha=0.3, key=k_loss)
            q_loss, _ = critic_loss(
                critic, target_critic=target, actor=actor, batch=batch, gamma=0.99, **inputs
            )
            pi_loss, _ = actor_loss(actor, critic=critic, obs=batch.obs, **inputs)
            return q_loss, pi_loss

        return np.asarray(both(critic, target))

    read_normalised = losses(normalised, critic, target)
    folded = losses(plain, _folded(critic, shift, scale), _folded(target, shift, scale))
    np.testing.assert_allclose(read_normalised, folded, rtol=1e-4)
    assert not np.allclose(read_normalised, losses(plain, critic, target), rtol=1e-2)
