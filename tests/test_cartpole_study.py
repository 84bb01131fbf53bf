"""The cart-pole study end to end, at a tiny size (the full study is a benchmark)."""

import json

import jax
import numpy as np
import pytest
import tiny

from envs.cartpole import CartPole
from experiments import cartpole
from safevf_jax import evaluation, load_learner


def test_tiny_cartpole_study(cartpole_run):
    run_dir = cartpole_run
    results = json.loads((run_dir / "results.json").read_text())
    assert results["config"]["preset"] == "smoke"
    assert results["config"]["lss"]["total_steps"] == 300
    lss = results["lss"]
    # No ground truth for the cart-pole: the Q̂_V error fields are absent.
    assert "misclassified" not in lss and "rmse" not in lss
    for key in ("empty_set_rate", "misjudgment_rate", "final_penalty"):
        assert len(lss[key]) == 2 and np.all(np.isfinite(lss[key]))
    for phase in ("tlss", "sacpa"):
        r = results[phase]
        assert len(r["failures"]) == 2
        assert np.all(np.isfinite(r["final_return"]))
        # Failure counts are whole, and rates are those counts over the steps.
        np.testing.assert_allclose(np.asarray(r["failure_rate"]) * 300, r["failures"])
        assert all(f == int(f) for f in r["failures"])
        # Test failures are counted per evaluation.
        assert r["test_failures"] == np.sum(results["curves"][phase]["test_failed"], 1).tolist()
    # Random cart-pole actions from N(0, 0.2²) starts fail within 300 steps.
    assert sum(results["sacpa"]["failures"]) > 0
    for name in ("reward.png", "failures.png", "penalty.png", "viable_set_slices.png", "table.md"):
        assert (run_dir / name).is_file(), name
    assert (
        not (run_dir / "viable_set.png").exists() and not (run_dir / "goal_fraction.png").exists()
    )
    assert "Q̂_V" not in (run_dir / "table.md").read_text()
    with np.load(run_dir / "metrics.npz") as m:
        # The fraction of seeds viable on each (θ, dθ/dt) slice.
        assert m["lss/slices"].shape == (2, 61, 61)
        assert 0 <= m["lss/slices"].min() and m["lss/slices"].max() <= 1


def test_tl_ss_for_a_new_goal_from_the_default_studys_supervisor(cartpole_run, tmp_path):
    argv = tiny.CARTPOLE + ["--phase", "transfer", "--goal", "1.0", "--out", str(tmp_path)]
    assert cartpole.main(argv + ["--safety-checkpoint", str(cartpole_run)]) == 0
    (run_dir,) = tmp_path.iterdir()
    results = json.loads((run_dir / "results.json").read_text())
    assert "lss" not in results and results["safety_checkpoint"] == str(cartpole_run)
    assert results["config"]["task"]["goal"] == 1.0
    assert "x = 1" in results["task_title"]
    # Its test returns are the new task's: the reward peaks at x = 1.0.
    env = CartPole(init_std=0.0, task_reward=True, goal=1.0)
    actors = load_learner(run_dir, phase="tlss").learner.actor
    for seed in range(2):
        actor = jax.tree.map(lambda x, s=seed: x[s], actors)
        episode = evaluation.test_return(actor, env, jax.random.PRNGKey(0), 50, 0.99)
        assert results["tlss"]["final_return"][seed] == pytest.approx(float(episode.ret))


def test_unknown_preset_is_refused(tmp_path, capsys):
    assert cartpole.main(["--preset", "huge", "--out", str(tmp_path)]) == 2
    assert "--preset 'huge'" in capsys.readouterr().err
