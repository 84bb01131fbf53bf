"""The cart-pole study end to end, at a tiny size (the full study is a benchmark)."""

import json

import numpy as np

from experiments import cartpole

# The smoke preset, smaller still.
TINY = [
    "--preset", "smoke", "--seeds", "2", "--set", "all.total_steps=300", "--set",
    "all.hidden=(16,16)", "--set", "all.update_after=100", "--set", "lss.start_steps=300",
    "--set", "tlss.start_steps=0", "--set", "sacpa.start_steps=100", "--eval-every", "100",
    "--eval-steps", "50", "--test-len", "50", "--no-progress",
]  # fmt: skip


def test_tiny_cartpole_study(tmp_path):
    assert cartpole.main(TINY + ["--out", str(tmp_path)]) == 0
    (run_dir,) = tmp_path.iterdir()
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
    # Random cart-pole actions from N(0, 0.2²) starts fail within 300 steps.
    assert sum(results["sacpa"]["failures"]) > 0
    assert (run_dir / "reward.png").is_file() and (run_dir / "table.md").is_file()
    assert not (run_dir / "viable_set.png").exists()
    assert "Q̂_V" not in (run_dir / "table.md").read_text()


def test_unknown_preset_is_refused(tmp_path, capsys):
    assert cartpole.main(["--preset", "huge", "--out", str(tmp_path)]) == 2
    assert "--preset 'huge'" in capsys.readouterr().err
