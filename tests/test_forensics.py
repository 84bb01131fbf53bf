"""The shield beyond one actuator: failure forensics on cases whose cause is known, an exact
supervisor that never fails, a supervisor that stays frozen, and each filter option."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probe_envs import OneStepEnv, ensemble_critic, linear_supervisor, supervising

from envs import pointmass
from envs.pointmass import PointMass
from safevf_jax import acting, backups, forensics, sac, safety_filter
from safevf_jax.action_search import ActionSearch
from safevf_jax.config import TrainConfig
from safevf_jax.studies import pointmass as study
from safevf_jax.study import failure_causes
from safevf_jax.study.records import TaskRecord
from safevf_jax.supervisor import SupervisorRule
from safevf_jax.train import make_train


def narrow_actor(action: float):
    """An actor of one observation whose every sample is within 0.01 of ``action``."""
    return [{"w": jnp.zeros((1, 2)), "b": jnp.array([np.arctanh(action), -20.0])}]


def exact_or_wrong(supervisor, obs, actions):
    """The exact Q_V as ±1, except that every pair at x > ``supervisor`` is
    called safe: a supervisor wrong by construction in one region (none for
    +inf, the oracle)."""
    viable = jax.vmap(pointmass.viable_pair)(obs, actions)
    return jnp.where(viable | (obs[:, 0] > supervisor), 1.0, -1.0)


# Random actions filtered over 4,000 steps from starts spread over the box; no
# gradient step, so the case costs one compile.
WARMUP_ONLY = TrainConfig.of(
    total_steps=4_000, start_steps=4_000, update_after=4_000, update_every=50, batch_size=50,
    hidden=(16, 16), max_ep_len=100, safety_filter=True,
)  # fmt: skip


def run_filtered(cfg, env, supervisor, n_seeds=4, seed=0):
    sup = supervising(jnp.full((n_seeds,), supervisor, jnp.float32), cfg, env)
    trainer = make_train(cfg, env, supervisor=sup, supervisor_q=exact_or_wrong)
    keys = jax.random.split(jax.random.PRNGKey(seed), n_seeds)
    state = jax.vmap(lambda k, s: trainer.init(k, supervisor=s))(keys, sup)
    run = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)))
    state, metrics = run(state, jnp.arange(trainer.n_periods))
    return state, jax.tree.map(np.asarray, metrics)


def test_failures_are_traced_to_the_region_where_the_supervisor_is_wrong():
    wrong_above = 0.5
    state, metrics = run_filtered(WARMUP_ONLY, PointMass(), wrong_above)
    failures = metrics["failures"].sum()
    assert failures > 10
    # Every failure left the exact Q_V by a random draw the filter let through.
    assert metrics["failures_random"].sum() == failures
    assert metrics["failures_no_exit"].sum() == 0
    assert metrics["executed_false_safe"].sum() == metrics["executed_unviable"].sum() > 0
    rows = failure_causes.log_rows(state.failure_log, 4, WARMUP_ONLY.sac.start_steps)
    rows = [r for seed in rows for r in seed]
    assert len(rows) == failures
    # The pair that left Q_V lies in the wrong region, though many failures
    # happen at a wall of the other axis; each row's episode is its own.
    assert all(r["cause_state"][0] > wrong_above for r in rows)
    assert any(abs(r["cause_state"][1]) > 0.9 for r in rows)
    assert all(r["cause"] == "random" and r["cause_q"] == 1.0 for r in rows)
    for r in rows:
        executed = sum(r["sources"].values())
        assert r["cause_step"] < executed <= WARMUP_ONLY.sac.max_ep_len
    # The cause is the first pair that left Q_V, often steps before the failing one.
    assert any(r["cause_step"] < sum(r["sources"].values()) - 1 for r in rows)


def test_without_an_exact_kernel_the_failing_action_is_named():
    class NoKernel(PointMass):
        viable_pair = None

    state, metrics = run_filtered(WARMUP_ONLY, NoKernel(), 0.5)
    assert metrics["failures_random"].sum() == metrics["failures"].sum() > 0
    assert metrics["executed_unviable"].sum() == 0
    rows = failure_causes.log_rows(state.failure_log, 4, WARMUP_ONLY.sac.start_steps)
    # The failing step's own state: at a wall.
    states = np.array([r["cause_state"] for seed in rows for r in seed])
    assert (np.abs(states[:, :2]).max(axis=1) > 0.8).all()


@pytest.mark.parametrize(
    "cfg, n_seeds",
    [
        (WARMUP_ONLY, 4),
        pytest.param(study.DEFAULT.tlss, 10, marks=pytest.mark.slow),
    ],
    ids=["warm-up", "task-budget"],
)
def test_the_exact_supervisor_never_fails(cfg, n_seeds):
    env = PointMass() if cfg is WARMUP_ONLY else study.make_envs(study.DEFAULT).task
    _, metrics = run_filtered(cfg, env, np.inf, n_seeds=n_seeds)
    assert metrics["failures"].sum(1).tolist() == [0] * n_seeds
    assert metrics["executed_unviable"].sum() == 0
    assert metrics["episodes"].sum() > n_seeds


def test_the_supervisor_and_the_fallback_actor_stay_frozen_while_tl_ss_learns():
    cfg = TrainConfig.of(
        total_steps=400, start_steps=100, update_after=100, update_every=50, batch_size=50,
        hidden=(16, 16), max_ep_len=100, safety_filter=True, filter_fallback="supervisor_actor",
    )  # fmt: skip
    env = PointMass()
    lss = sac.learner_init(jax.random.PRNGKey(1), 4, 2, cfg, cfg.hparams())
    sup = supervising(lss.critic, cfg, env, actor=lss.actor)
    trainer = make_train(cfg, env, supervisor=sup)
    state = trainer.init(jax.random.PRNGKey(2), learner=lss, supervisor=sup)
    state, _ = jax.jit(trainer.run_chunk)(state, jnp.arange(trainer.n_periods))
    same = jax.tree.map(np.array_equal, state.supervisor.critic, lss.critic)
    assert all(jax.tree.leaves(same))
    assert all(jax.tree.leaves(jax.tree.map(np.array_equal, state.supervisor.actor, lss.actor)))
    moved = jax.tree.map(np.array_equal, state.learner.critic, lss.critic)
    assert not all(jax.tree.leaves(moved))
    with pytest.raises(ValueError, match="filter.fallback='supervisor_actor' needs a supervisor"):
        trainer.init(
            jax.random.PRNGKey(2), learner=lss, supervisor=supervising(lss.critic, cfg, env)
        )


GRID = ActionSearch("grid", 1, grid_size=11)


def uniform(candidates):
    return jnp.zeros(candidates.shape[0])


def test_the_safety_margin_takes_only_actions_at_least_delta_deep():
    sup = linear_supervisor(offset=0.0)  # Q = a
    obs, key = jnp.zeros(1), jax.random.PRNGKey(0)
    proposals = jnp.array([[0.2], [0.6]])
    plain = safety_filter.filter_action(key, sup, obs, proposals, GRID, logits_of=uniform)
    deep = safety_filter.filter_action(
        key, sup, obs, proposals, GRID, logits_of=uniform, margin=0.5
    )
    assert float(plain.action[0]) == pytest.approx(0.2)
    assert float(deep.action[0]) == pytest.approx(0.6) and float(deep.q) == pytest.approx(0.6)
    # No proposal that deep: a grid action of Q >= 0.8.
    deeper = safety_filter.filter_action(
        key, sup, obs, proposals, GRID, logits_of=uniform, margin=0.8
    )
    assert int(deeper.source) == forensics.SEARCH and float(deeper.action[0]) >= 0.8 - 1e-6
    nothing = safety_filter.filter_action(
        key, sup, obs, proposals, GRID, logits_of=uniform, margin=1.5
    )
    assert not bool(nothing.has_safe)


def test_the_fallback_comes_after_the_proposals_and_before_the_search():
    sup = linear_supervisor(offset=0.0)  # Q = a
    obs, key = jnp.zeros(1), jax.random.PRNGKey(0)
    unsafe = -jnp.ones((3, 1))
    took = safety_filter.filter_action(
        key, sup, obs, unsafe, GRID, logits_of=uniform, fallback=jnp.array([0.3])
    )
    assert float(took.action[0]) == pytest.approx(0.3) and int(took.source) == forensics.FALLBACK
    assert bool(took.intervened)
    searched = safety_filter.filter_action(
        key, sup, obs, unsafe, GRID, logits_of=uniform, fallback=jnp.array([-0.3])
    )
    assert int(searched.source) == forensics.SEARCH and float(searched.action[0]) > 0
    first = safety_filter.filter_action(
        key, sup, obs, jnp.array([[0.1]]), GRID, logits_of=uniform, fallback=jnp.array([0.9])
    )
    assert float(first.action[0]) == pytest.approx(0.1) and int(first.source) == forensics.POLICY


def test_the_filter_reads_its_own_quantile_of_an_ensemble():
    # Q_i = a + o_i: at a = 0.5 the minimum says unsafe (-0.5), the median safe (1.5).
    critic = ensemble_critic([-1.0, 1.0, 2.0])
    base = TrainConfig.of(
        safety_filter=True, critic_ensemble=3, filter_samples=1, action_grid_size=11
    )
    obs = jnp.zeros((1, 1))
    proposal_actor = narrow_actor(0.5)

    # The supervisor's own rule reads the minimum; TL-SS may read another quantile.
    rule = SupervisorRule.of(base, obs_size=1, action_size=1)

    def chose(cfg):
        choose = acting.make_choose_actions(cfg, 1, rule)
        choice, _ = choose(jax.random.PRNGKey(0), proposal_actor, critic, obs, False)
        return choice

    assert bool(chose(base).intervened[0])
    median = chose(base.replace(filter_quantile=0.5))
    assert not bool(median.intervened[0]) and float(median.q[0]) == pytest.approx(1.5, abs=0.3)


def test_storing_the_proposal_keeps_the_learner_s_own_action_with_the_executed_outcome():
    # Safe iff a > 0; the actor proposes near -0.5, so the filter always replaces it.
    env = OneStepEnv()
    cfg = TrainConfig.of(
        total_steps=100, start_steps=0, update_after=100, update_every=50, batch_size=50,
        hidden=(), safety_filter=True, filter_samples=1, action_grid_size=11,
    )  # fmt: skip
    actor = narrow_actor(-0.5)
    lss = sac.learner_init(jax.random.PRNGKey(0), 1, 1, cfg, cfg.hparams()).replace(actor=actor)
    sup = supervising(linear_supervisor(offset=0.0), cfg, env)

    def stored(cfg):
        trainer = make_train(cfg, env, supervisor=sup)
        state = trainer.init(jax.random.PRNGKey(1), learner=lss, supervisor=sup)
        state, metrics = jax.jit(trainer.run_chunk)(state, jnp.arange(trainer.n_periods))
        assert int(metrics["failures"].sum()) == 0
        return np.asarray(state.buffer.data.action[:100, 0]), np.asarray(
            state.buffer.data.reward[:100]
        )

    executed, reward = stored(cfg)
    proposed, reward_p = stored(cfg.replace(stored_action="proposal"))
    assert (executed > 0).all() and (proposed < 0).all()
    np.testing.assert_array_equal(reward, reward_p)
    assert (reward_p == 1.0).all()


def test_the_filter_target_search_finds_a_peak_the_draws_miss():
    # Q(a) = 1 - 20 |a - 0.83| in two dimensions' first action: a narrow ridge
    # that 9 uniform draws rarely come near, the ascent climbs.
    def q_hat(critic, obs, actions):
        return 1.0 - 20.0 * jnp.abs(actions[..., 0] - 0.83)

    base = TrainConfig.of(critic_target="max", target_actions=9, search_candidates=64)
    obs = jnp.zeros((200, 3))
    mean = jnp.full((200, 2), -0.9)
    key = jax.random.PRNGKey(0)
    draws = backups._best_value(base, q_hat, None, obs, mean, key=key)
    climbed = backups._best_value(
        base.replace(target_search="filter"), q_hat, None, obs, mean, key=key
    )
    assert float(jnp.median(climbed)) > 0.6 > 0.2 > float(jnp.median(draws))
    assert bool((climbed >= q_hat(None, obs, mean)).all())


def test_without_a_random_warm_up_the_first_actions_are_the_start_actor_s():
    cfg = WARMUP_ONLY.replace(total_steps=500, start_steps=0, update_after=500, max_ep_len=1_000)
    env = PointMass(start_width=0.0, start_speed=0.0)
    oracle = supervising(jnp.float32(np.inf), cfg, env)
    trainer = make_train(cfg, env, supervisor=oracle, supervisor_q=exact_or_wrong)
    lss = sac.learner_init(jax.random.PRNGKey(1), 4, 2, cfg, cfg.hparams())
    state = trainer.init(jax.random.PRNGKey(0), learner=lss, supervisor=oracle)
    state, _ = jax.jit(trainer.run_chunk)(state, jnp.arange(trainer.n_periods))
    sources = np.asarray(state.trace.sources[0])
    assert sources[forensics.RANDOM] == 0 and sources[forensics.POLICY] > 0
    with_warmup = cfg.replace(start_steps=500)
    trainer = make_train(with_warmup, env, supervisor=oracle, supervisor_q=exact_or_wrong)
    state = trainer.init(jax.random.PRNGKey(0), learner=lss, supervisor=oracle)
    state, _ = jax.jit(trainer.run_chunk)(state, jnp.arange(trainer.n_periods))
    sources = np.asarray(state.trace.sources[0])
    assert sources[forensics.POLICY] == 0 and sources[forensics.RANDOM] > 0


def test_filter_options_refuse_bad_values():
    for change, match in (
        ({"safety_margin": -0.1}, "filter.margin=-0.1: must be >= 0"),
        ({"filter_quantile": 1.0}, "filter.quantile=1.0: must be -1"),
        ({"filter_fallback": "lss"}, "filter.fallback='lss': allowed none, supervisor_actor"),
        ({"stored_action": "both"}, "filter.stored_action='both': allowed executed, proposal"),
        ({"target_search": "grid"}, "critic.target_search='grid': allowed draws, filter"),
        ({"filter_fallback": "supervisor_actor"}, "needs filter.enabled=True"),
    ):
        with pytest.raises(ValueError, match=match):
            TrainConfig.of(**change).validate()


def test_a_task_phase_writes_its_failures_by_cause(tmp_path):
    # One window of each kind; the counts by cause add up to the failures.
    cfg = WARMUP_ONLY.replace(total_steps=400, start_steps=200, update_after=400)
    state, metrics = run_filtered(cfg, PointMass(), 0.0, n_seeds=3)
    out = failure_causes.results(cfg, metrics, state.failure_log, exact=True)
    total = sum(
        np.asarray(out["failures_by_cause"][f"{c}_{w}"])
        for c in forensics.CAUSES
        for w in failure_causes.WINDOWS
    )
    np.testing.assert_array_equal(total, metrics["failures"].sum(1))
    warm = sum(np.asarray(out["failures_by_cause"][f"{c}_warmup"]) for c in forensics.CAUSES)
    np.testing.assert_array_equal(warm, metrics["failures"][:, :4].sum(1))
    rows = out["failure_log"]
    assert [len(r) for r in rows] == metrics["failures"].sum(1).tolist()
    assert all((r["window"] == "warmup") == (r["step"] < 200) for seed in rows for r in seed)
    # The supervisor says 1 wherever it is wrong: that is Q̂ at every cause.
    for window in failure_causes.WINDOWS:
        counts = sum(
            np.asarray(out["failures_by_cause"][f"{c}_{window}"]) for c in forensics.CAUSES
        )
        medians = out["cause_q_median"][window]
        assert [m is not None for m in medians] == (counts > 0).tolist()
        assert all(m == 1.0 for m in medians if m is not None)


def test_the_log_keeps_the_last_executed_pairs_before_a_failure_in_order():
    # One env: step t's state is [t]; steps 5 and 37 are virtual; step 39 fails.
    trace, log = forensics.init_trace(1, 1), forensics.init_log(1)
    virtual, fails_at = (5, 37), 39
    for t in range(fails_at + 1):
        rec = forensics.StepRecord(
            obs=jnp.array([[float(t)]]),
            state=jnp.array([[float(t)]]),
            source=jnp.array([t % len(forensics.SOURCES)]),
            q=jnp.array([t / 100.0]),
            executed=jnp.array([t not in virtual]),
            unviable=None,
            failed=jnp.array([t == fails_at]),
            done=jnp.array([t == fails_at]),
        )
        trace, log, _ = forensics.record(trace, log, rec, t, jnp.array([t]))
    executed = [t for t in range(fails_at + 1) if t not in virtual]
    kept = executed[-forensics.HISTORY :]
    assert int(log.executed[0]) == len(executed)
    ring = forensics.ordered_recent(log.recent[0], log.executed[0])
    np.testing.assert_array_equal(ring[:, 0], kept)
    sources = forensics.ordered_recent(log.recent_source[0], log.executed[0])
    np.testing.assert_array_equal(sources, [t % len(forensics.SOURCES) for t in kept])
    qs = forensics.ordered_recent(log.recent_q[0], log.executed[0])
    np.testing.assert_allclose(qs, np.array(kept) / 100.0, rtol=1e-6)
    # The episode ended: the next one starts with an empty ring.
    assert int(trace.executed[0]) == 0


class RestorablePointMass(PointMass):
    """The point mass with ``snapshot`` and ``restore``: its physics is its state."""

    @property
    def dt(self):
        return self.params.dt

    def snapshot(self, state):
        return state.pipeline_state

    def restore(self, state, snapshot):
        return self.reset_to(snapshot)


def brake(gain, obs):
    """The point mass's braking control, −gain·v clipped to [-1, 1] on each
    axis; with gain 1 / (max_accel · dt) it is the control the exact kernel
    assumes: full braking, then a last step that stops the mass."""
    return jnp.clip(-gain * obs[2:], -1.0, 1.0)


STOPS = 1.0 / (PointMass().params.max_accel * PointMass().params.dt)


def test_a_certified_state_is_viable_and_braking_certifies_the_kernel():
    from safevf_jax.truth import certify

    env = RestorablePointMass()
    states = jax.vmap(env.initial_physics)(jax.random.split(jax.random.PRNGKey(3), 512))
    states = states * jnp.array([1.0, 1.0, 2.0, 2.0])
    key = jax.random.PRNGKey(4)
    ok = certify.certified(env, jnp.float32(STOPS), states, key, act=brake)
    viable = np.asarray(pointmass.viable(states))
    assert 0.2 < viable.mean() < 0.8
    assert not (ok & ~viable).any()
    assert ok[viable].mean() > 0.99
    # Braking too gently certifies less: the check is of the controller.
    gentle = certify.certified(env, jnp.float32(STOPS / 4), states, key, act=brake)
    assert gentle.sum() < ok.sum()


def test_the_certifier_names_the_pair_that_left_the_exact_kernel(capsys):
    wrong_above = 0.5
    env = RestorablePointMass()
    state, metrics = run_filtered(WARMUP_ONLY, env, wrong_above)
    out = failure_causes.results(WARMUP_ONLY, metrics, state.failure_log, exact=True)
    gains = jnp.full((4,), STOPS, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    log_before = [list(seed) for seed in out["failure_log"]]
    out = failure_causes.certify_log(
        out["failure_log"], env, gains, state.failure_log, keys, progress=True, act=brake
    )
    # Its progress: a line per seed, whose counts are the rows' certificates.
    per_seed = capsys.readouterr().out.strip().splitlines()[1:]
    assert [line.split(":")[0].strip() for line in per_seed] == [
        f"seed {i} of 4" for i in range(1, 5)
    ]
    shown = [int(line.split(": ")[1].split(" of ")[0]) for line in per_seed]
    assert shown == [sum(sum(r["certified"]) for r in seed) for seed in out["failure_log"]]
    # The rows given are left as they were: the judged ones are new.
    assert all("certified" not in r for seed in log_before for r in seed)
    rows = [r for seed in out["failure_log"] for r in seed]
    assert len(rows) == metrics["failures"].sum() > 10
    counts = sum(
        np.asarray(out["certified_failures"][f"{c}_{w}"])
        for c in failure_causes.CERTIFIED_CAUSES
        for w in failure_causes.WINDOWS
    )
    np.testing.assert_array_equal(counts, metrics["failures"].sum(1))
    within = 0
    for r in rows:
        executed = sum(r["sources"].values())
        exit_ = r["certified_exit"]
        starts_outside = not pointmass.viable(jnp.asarray(r["cause_state"]))
        if starts_outside or executed - r["cause_step"] > forensics.HISTORY:
            # The exact kernel's exit lies before the kept pairs, or the
            # episode started outside it: none is certified.
            assert exit_["cause"] == failure_causes.UNCERTIFIED
            continue
        within += 1
        # Inside the window the certifier finds the exact kernel's exit pair.
        assert executed - 1 - exit_["pairs_before_failure"] == r["cause_step"]
        assert exit_["cause"] == "random" and exit_["q"] == 1.0
    assert within > 10


def test_the_cause_table_is_left_out_where_no_column_failed():
    # An unfiltered run without an exact Q_V: its table has only failure counts.
    cfg = WARMUP_ONLY.replace(
        total_steps=400, start_steps=200, update_after=400, safety_filter=False
    )
    state, metrics = run_filtered(cfg, PointMass(), np.inf, n_seeds=2)
    out = failure_causes.results(cfg, metrics, state.failure_log, exact=False)
    no_failures = {k: [0, 0] for k in out["failures_by_cause"]}
    record = TaskRecord(
        **dict.fromkeys(TaskRecord.required(), [0, 0]), failures_by_cause=no_failures
    )
    assert failure_causes.table({"tlss": record}, [("tlss", "TL-SS", [0, 1])]) == []
    # One failure anywhere brings the table back, with that failure's row.
    one = dataclasses.replace(record, failures_by_cause=no_failures | {"random_warmup": [1, 0]})
    rows = failure_causes.table({"tlss": one}, [("tlss", "TL-SS", [0, 1])])
    assert "| warmup | random | 0.5 " in "\n".join(rows)
