"""The cart-pole study end to end, at a tiny size (the full study is a benchmark)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tiny
from probe_envs import linear_supervisor, supervising

from envs.cartpole import CartPole
from envs.hovership import Hovership
from safevf_jax import TrainConfig, evaluation, load_learner, run_study
from safevf_jax.studies import cartpole
from safevf_jax.study import phases
from safevf_jax.study import run_dir as run_dirs
from safevf_jax.study.config import StudyConfig
from safevf_jax.truth import bracket


@pytest.mark.slow
def test_tiny_cartpole_study(cartpole_run):
    run_dir = cartpole_run
    results = json.loads((run_dir / "results.json").read_text())
    assert results["config"]["preset"] == "smoke"
    assert results["config"]["lss"]["total_steps"] == 300
    lss = results["lss"]
    # Q̂_V scored against the smoke preset's coarse HJ ground truth, per seed.
    for key in ("misclassified", "false_safe", "false_unsafe"):
        assert len(lss[key]) == 2 and all(0 <= v <= 1 for v in lss[key])
    np.testing.assert_allclose(
        lss["misclassified"], np.add(lss["false_safe"], lss["false_unsafe"]), atol=1e-6
    )
    for key in ("empty_set_rate", "misjudgment_rate", "final_penalty"):
        assert len(lss[key]) == 2 and np.all(np.isfinite(lss[key]))
    for phase in ("tlss", "sacpa"):
        assert len(results[phase]["failures"]) == 2
        assert np.all(np.isfinite(results[phase]["final_return"]))
    # The cart-pole has no goal, and its time limit of 1000 steps is past the
    # 300 each phase runs: an episode ends at a real failure or, in TL-SS, at a
    # virtual step, and at nothing else.
    assert results["sacpa"]["episodes"] == results["sacpa"]["failures"]
    assert results["lss"]["episodes"] == results["lss"]["failures"]
    tlss = results["tlss"]
    assert tlss["episodes"] == np.add(tlss["failures"], tlss["virtual_steps"]).tolist()
    # SAC-PA starts at rest (CartPole(init_std=0.0)) and pushes at random for
    # its first 100 steps: the pole falls.
    assert sum(results["sacpa"]["failures"]) > 0
    figures = ("reward.png", "failures.png", "penalty.png", "viable_set_slices.png",
               "viable_set_error.png", "supervisor_error_vs_failures.png")  # fmt: skip
    for name in (*figures, "table.md"):
        assert (run_dir / name).is_file(), name
    # The Q̂_V map of a grid is the hovership's: the cart-pole's pairs are a sample.
    assert (
        not (run_dir / "viable_set.png").exists() and not (run_dir / "goal_fraction.png").exists()
    )
    assert "Q̂_V against the ground truth" in (run_dir / "table.md").read_text()
    # The certified bracket of the preset's 8 states a stratum, per seed
    # (tests/test_bracket.py scores the saved supervisors again on its sample).
    assert results["bracket"]["per_stratum"] == 8 and results["bracket"]["points"] == 11
    for stratum in bracket.STRATA:
        lo, hi = (np.asarray(lss[f"bracket_{stratum}_false_unsafe_{b}"]) for b in ("lo", "hi"))
        assert lo.shape == (2,) and np.all(lo <= hi)
    assert "LSS, uniform over the box" in (run_dir / "table.md").read_text()
    with np.load(run_dir / "metrics.npz") as m:
        # The fraction of seeds viable on each (θ, dθ/dt) slice, and S_V there.
        assert m["lss/slices"].shape == (2, 61, 61)
        assert 0 <= m["lss/slices"].min() and m["lss/slices"].max() <= 1
        assert m["lss/slice_truth"].shape == (2, 61, 61) and m["lss/slice_truth"].any()
        # The error is a curve over the LSS's evaluations.
        assert m["lss/misclassified"].shape == (2, len(m["lss/eval_steps"]))


@pytest.mark.slow
def test_tl_ss_for_a_new_goal_from_the_default_studys_supervisor(cartpole_run, tmp_path):
    argv = tiny.CARTPOLE + ["--phase", "transfer", "--goal", "1.0", "--out", str(tmp_path)]
    assert run_study(cartpole.SPEC, argv + ["--safety-checkpoint", str(cartpole_run)]) == 0
    (run_dir,) = tmp_path.iterdir()
    results = json.loads((run_dir / "results.json").read_text())
    assert "lss" not in results and results["safety_checkpoint"] == str(cartpole_run)
    assert results["config"]["task"]["goal"] == 1.0
    assert "x = 1" in results["task_title"]
    # The run's own task env pays for goal 1.0: at rest at x = 0.5 with the
    # pole up nothing moves in a step, and the reward is 1 (upright) + 0.5 /
    # 1.0 = 1.5 (goal 1.5 would pay 1 + 0.5 / 1.5 = 1.333).
    saved = json.loads((run_dir / run_dirs.STUDY_FILE).read_text())
    task_env = cartpole.make_envs(StudyConfig.from_dict(saved, cartpole.CartPoleTask)).task
    rest = task_env.step(task_env.reset_to(jnp.array([0.5, 0.0, 0.0, 0.0])), jnp.zeros(1))
    assert float(rest.reward) == pytest.approx(1.5)
    # Its test returns are the new task's: the reward peaks at x = 1.0.
    env = CartPole(init_std=0.0, task_reward=True, goal=1.0)
    actors = load_learner(run_dir, phase="tlss").learner.actor
    for seed in range(2):
        actor = jax.tree.map(lambda x, s=seed: x[s], actors)
        episode = evaluation.deterministic_episode(actor, env, jax.random.PRNGKey(0), 50, 0.99)
        assert results["tlss"]["final_return"][seed] == pytest.approx(float(episode.ret))


@pytest.mark.parametrize("nothing_safe", [False, True])
def test_a_task_phase_counts_failures_episodes_and_tests_where_every_step_fails(nothing_safe):
    # From h = 0.05 even full thrust, 0.8, is below the pull 0.1 + tanh(0.75 x
    # 1.95) = 0.998, which grows as the ship sinks: at 0.198 per second or
    # faster it hits the ground within every step, whatever it does. SAC-PA:
    # 300 steps, 300 failures, 300 episodes; each of the 3 tests (every 100
    # steps) fails on its first step, reward 0.
    # TL-SS with a supervisor that calls no action safe: every step is a
    # virtual step instead, 300 episodes and not one real failure.
    cfg = TrainConfig.of(
        total_steps=300, update_after=10_000, hidden=(8,), batch_size=8, safety_filter=nothing_safe
    )
    supervisor = None
    if nothing_safe:
        critic = linear_supervisor(-5.0)  # min Q = a - 5 < 0 for every a in [-1, 1]
        supervisor = supervising(
            jax.tree.map(lambda x: jnp.stack([x, x]), critic), cfg, Hovership()
        )
    run = phases.train_task(
        cfg,
        Hovership(init_height=0.05),
        phases.phase_keys(0, 1, 2),
        hp=cfg.seed_hparams(2),
        eval_env=Hovership(init_height=0.05),
        eval_every=100,
        test_len=20,
        supervisor=supervisor,
        progress=False,
    )
    r = run.results
    real, virtual = ([0, 0], [300, 300]) if nothing_safe else ([300, 300], [0, 0])
    assert r.failures == real and r.virtual_steps == virtual
    assert r.empty_set_events == r.interventions == virtual
    assert r.episodes == [300, 300]
    rate = [0.0, 0.0] if nothing_safe else [1.0, 1.0]
    assert r.failure_rate == r.failure_rate_per_episode == rate
    assert r.test_failures == [3, 3] and r.final_return == [0.0, 0.0]
    # No seed learned: none has a step to 90 %, and censored each counts the budget.
    assert r.steps_to_90pct == [None, None]
    assert r.steps_to_90pct_censored == [300.0, 300.0]
    assert r.final_reached_goal == [False, False]


def test_unknown_preset_is_refused(tmp_path, capsys):
    assert run_study(cartpole.SPEC, ["--preset", "huge", "--out", str(tmp_path)]) == 2
    assert "--preset 'huge'" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flag, value, message",
    [("--truth-points", "3", "--truth-points 3: must be 0 (none) or an integer >= 5"),
     ("--truth-horizon", "0.5", "--truth-horizon 0.5: must be >= 1 second"),
     ("--bracket-states", "-1", "--bracket-states -1: must be 0 (none) or a positive integer")],
)  # fmt: skip
def test_a_ground_truth_too_coarse_to_mean_anything_is_refused(
    tmp_path, capsys, flag, value, message
):
    assert run_study(cartpole.SPEC, [flag, value, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err and not any(tmp_path.iterdir())
