"""What a run lets you see: metrics.npz, the live log, the figures, the table's
statistics, and the plots command that redraws and compares runs."""

import csv
import dataclasses
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from fake_results import phase_entry
from tensorboardX.proto import event_pb2

from safevf_jax import load_learner
from safevf_jax.studies import hovership
from safevf_jax.study import intervals, live_log, plots, report
from safevf_jax.study.config import StudyConfig
from safevf_jax.study.metric_names import PERIOD as PERIOD_METRICS

ROOT = Path(__file__).resolve().parents[1]

HOVERSHIP_FIGURES = {
    "reward.png", "goal_fraction.png", "failures.png", "penalty.png",
    "viable_set_error.png", "viable_set.png", "supervisor_error_vs_failures.png",
}  # fmt: skip


@pytest.fixture(scope="module")
def runs(hovership_runs):
    return hovership_runs


def read_csv(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def events(folder):
    """(tag, step, value) of every scalar in a folder's TensorBoard event files,
    read as the TFRecord framing and Event protos they are."""
    out = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data, pos = path.read_bytes(), 0
        while pos < len(data):
            (length,) = struct.unpack("<Q", data[pos : pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + length])
            pos += 12 + length + 4
            out += [(v.tag, event.step, v.simple_value) for v in event.summary.value]
    return out


@pytest.mark.slow
def test_metrics_npz_holds_every_phase_per_seed_and_period(runs):
    run_dir, _ = runs
    with np.load(run_dir / "metrics.npz") as m:
        for phase in ("lss", "tlss", "sacpa"):
            # 300 env steps in update periods of 50.
            np.testing.assert_array_equal(m[f"{phase}/env_steps"], [50, 100, 150, 200, 250, 300])
            for name in PERIOD_METRICS:
                assert m[f"{phase}/{name}"].shape == (2, 6), (phase, name)
            # The last period's penalty is the one the phase's checkpoint holds.
            saved = load_learner(run_dir, phase=phase).learner.penalty.value
            np.testing.assert_array_equal(m[f"{phase}/penalty"][:, -1], saved)
        for phase in ("tlss", "sacpa"):
            assert m[f"{phase}/test_return"].shape == (2, len(m[f"{phase}/eval_steps"])) == (2, 3)
        # LSS's ship has no goal and no time limit within 300 steps: each of
        # its episodes ends in a failure. A task episode ends in a failure, a
        # virtual step (TL-SS) or at the goal, so episodes bound the other two.
        np.testing.assert_array_equal(m["lss/episodes"], m["lss/failures"])
        assert np.all(m["tlss/episodes"] >= m["tlss/failures"] + m["tlss/virtual_steps"])
        assert np.all(m["sacpa/episodes"] >= m["sacpa/failures"])
        assert m["lss/misclassified"].shape == (2, 3)
        assert m["lss/q_hat_mean"].shape == m["lss/q_v"].shape == (201, 161)


@pytest.mark.slow
def test_tensorboard_events_and_progress_csv_are_written_every_chunk(runs):
    run_dir, no_tb = runs
    for phase in ("lss", "tlss", "sacpa"):
        scalars = events(run_dir / "tb" / phase)
        penalty = [(step, value) for tag, step, value in scalars if tag == "penalty/mean"]
        assert [step for step, _ in penalty] == [100, 200, 300]
        assert {"penalty/q05", "penalty/q50", "penalty/q95", "failures/mean"} <= {
            tag for tag, _, _ in scalars
        }
    with np.load(run_dir / "metrics.npz") as m:
        final = m["lss/penalty"][:, -1].mean()
    assert penalty and [v for t, s, v in events(run_dir / "tb" / "lss") if t == "penalty/mean"][
        -1
    ] == pytest.approx(final)
    rows = read_csv(run_dir / "progress.csv")
    assert [(r["phase"], int(r["env_steps"])) for r in rows] == [
        (p, s) for p in ("lss", "tlss", "sacpa") for s in (100, 200, 300)
    ]
    assert float(rows[2]["penalty_mean"]) == pytest.approx(final, rel=1e-5)
    assert rows[-1]["test_return_q50"] != "" and rows[0]["test_return_q50"] == ""
    assert not (no_tb / "tb").exists() and (no_tb / "progress.csv").is_file()


def test_a_resumed_phase_drops_what_it_logged_past_its_checkpoint(tmp_path):
    metrics = {name: np.ones((2, 2)) for name in PERIOD_METRICS}
    with live_log.LiveLog(tmp_path, "lss", tensorboard=False) as log:
        for step in (100, 200, 300):
            log(step, metrics, {})
    with live_log.LiveLog(tmp_path, "lss", tensorboard=False, first_step=100) as log:
        log(200, metrics, {})
    rows = read_csv(tmp_path / "progress.csv")
    assert [int(r["env_steps"]) for r in rows] == [100, 200]


@pytest.mark.slow
def test_the_study_draws_every_figure_and_the_plots_command_redraws_them(runs, capsys):
    run_dir, _ = runs
    assert {p.name for p in run_dir.glob("*.png")} == HOVERSHIP_FIGURES
    for png in run_dir.glob("*.png"):
        png.unlink()
    assert plots.main([str(run_dir)]) == 0
    assert {p.name for p in run_dir.glob("*.png")} == HOVERSHIP_FIGURES
    assert str(run_dir) in capsys.readouterr().out


@pytest.mark.slow
def test_the_plots_command_overlays_several_runs(runs, tmp_path):
    out = tmp_path / "compare"
    assert plots.main([*map(str, runs), "--out", str(out)]) == 0
    # The transfer run has no LSS of its own, so only the task figures compare.
    assert {p.name for p in out.glob("*.png")} == {
        "reward.png", "goal_fraction.png", "failures.png", "penalty.png",
    }  # fmt: skip


def test_the_plots_command_refuses_a_folder_that_is_no_run(tmp_path, capsys):
    assert plots.main([str(tmp_path)]) == 2
    assert "is not a run folder" in capsys.readouterr().err


def test_the_table_gives_bootstrap_intervals_and_whole_counts():
    # SAC-PA alone, 3 seeds of 50 env steps: 0, 0 and 3 failures, the last in 6 episodes.
    sacpa = {
        "failures": [0, 0, 3],
        "failure_rate": [0.0, 0.0, 0.06],
        "failure_rate_per_episode": [0.0, 0.0, 0.5],
        "virtual_steps": [0, 0, 0],
        "interventions": [0, 0, 0],
        "final_return": [1.0, 2.0, 3.0],
        "final_discounted_return": [1.0, 2.0, 3.0],
        "steps_to_90pct": [None, 100.0, 200.0],
        "test_failures": [0, 0, 1],
        "diverged": [False, False, False],
        "episodes": [1, 1, 6],
        "empty_set_events": [0, 0, 0],
        "final_reached_goal": [False, False, False],
        "steps_to_90pct_censored": [50.0, 100.0, 200.0],
        "final_penalty": [1.0, 1.0, 1.0],
    }
    results = {"config": {"sweep": {}, "run": {"seeds": 3, "base_seed": 0}}, "sacpa": sacpa}
    table = report.table(results).splitlines()
    assert report.main_table(results)[0].startswith("| Algorithm | Real failures per seed |")
    # A resample of 0, 0, x holds k ~ Binomial(3, 1/3) copies of x: its mean
    # is 0, x/3, 2x/3 or x with probability 8/27, 12/27, 6/27, 1/27. Both ends
    # hold more than BCa's shifted tail levels, so the interval is [0, x]
    # around the mean x/3: 1.0 [0.0, 3.0], 0.0200 [0.0000, 0.0600], 0.1667 [0, 0.5].
    failures = "1.0 [0.0, 3.0] | 0.0200 [0.0000, 0.0600] | 0.1667 [0.0000, 0.5000]"
    assert f"| SAC-PA | {failures} | | |" in table
    assert "| seeds with 0 real failures | 2 of 3 |" in table
    # 1, 2, 3: a resample is all 1s or all 3s with probability 1/27 each.
    assert "| final test return | 2.00 [1.00, 3.00] |" in table
    # The seed that never learned is left out: a resample of 100, 200 is all
    # 100s or all 200s with probability 1/4 each.
    steps = "| env steps to 90 % of the final return (seeds that learned) | 150 [100, 200] |"
    assert steps in table
    assert any("95 % BCa bootstrap interval" in line for line in table)


def test_mean_ci_brackets_the_mean_and_is_repeatable():
    assert intervals.mean_ci([0.5, 0.5, 0.5]) == (0.5, 0.5, 0.5)
    values = np.random.default_rng(1).normal(10.0, 1.0, 50)
    mean, low, high = intervals.mean_ci(values)
    # The interval of a mean of 50 draws of sd 1 is about ±1.96 / √50 = ±0.28.
    assert low < mean < high and 0.4 < high - low < 0.7
    assert intervals.mean_ci(values) == (mean, low, high)
    assert intervals.mean_ci([None, float("nan")]) is None


def test_mean_ci_covers_a_skewed_mean_about_as_often_as_it_says_at_ten_seeds():
    # 500 samples of 10 seeds from an exponential of mean 1, a skewed metric
    # like a failure count: the BCa interval holds the true mean in most of
    # them, short of 95 % as any bootstrap is at 10 seeds (docs/results.md,
    # "Intervals"), and its upper arm is the longer, as the skew asks.
    rng = np.random.default_rng(11)
    samples = rng.exponential(1.0, (500, 10))
    cis = np.array([intervals.mean_ci(x, resamples=2_000) for x in samples])
    covered = (cis[:, 1] <= 1.0) & (1.0 <= cis[:, 2])
    assert 0.86 <= covered.mean() <= 0.94
    upper, lower = cis[:, 2] - cis[:, 0], cis[:, 0] - cis[:, 1]
    assert np.mean(upper > lower) > 0.9
    # One failing seed of ten: the interval reaches 0 and stays below the one failure.
    mean, low, high = intervals.mean_ci([0.0] * 9 + [1.0])
    assert mean == 0.1 and low == 0.0 and mean < high < 1.0


def test_every_table_says_whether_its_base_seed_was_a_tuning_seed():
    tuned = hovership.PAPER.to_dict()
    assert tuned["tuned_on"] == [0, 1, 100]
    held_out = hovership.PAPER.replace(run=dataclasses.replace(hovership.PAPER.run, base_seed=2))
    assert "Base seed 2 (held out)" in report.tuning_line(held_out.to_dict())
    assert "(it informed a choice, so no held-out evidence)" in report.tuning_line(tuned)
    # A study.json written before the field existed reads back with no tuning seeds.
    old = {k: v for k, v in tuned.items() if k != "tuned_on"}
    restored = StudyConfig.from_dict(old, hovership.HovershipTask)
    assert restored.tuned_on == () and "records no tuning seeds" in report.tuning_line(old)


def test_the_paper_table_puts_a_reference_beside_its_named_unit_with_the_ratio():
    # TL-SS fails in 1 of 20 episodes of one seed of two, SAC-PA in 1 of 2 of both.
    def phase(per_episode, failures, episodes):
        return phase_entry(
            "tlss", 2, failure_rate=[f / 1000 for f in failures],
            failure_rate_per_episode=per_episode, failures=failures, episodes=episodes,
        )  # fmt: skip

    results = {
        "config": {
            "sweep": {},
            "run": {"seeds": 2, "base_seed": 0},
            **{p: {"total_steps": 1000} for p in ("lss", "tlss", "sacpa")},
        },  # fmt: skip
        "tlss": phase([0.05, 0.0], [1, 0], [20, 20]),
        "sacpa": phase([0.5, 0.5], [1, 1], [2, 2]),
        "lss": phase_entry("lss", 2),
        "reference": {
            "paper": {"sacpa/failure_rate_per_episode": "0.6996"},
            "ratio": {"figure": "failure_rate_per_episode", "paper": "22.4×"},
        },
    }
    rows = report.paper_table(results)
    paired = [r for r in rows if "0.6996" in r]
    assert len(paired) == 1 and paired[0].startswith("| SAC-PA failures per episode |")
    # 0.5 over TL-SS's mean 0.025.
    assert rows[-1] == "| SAC-PA ÷ TL-SS failures per episode | 20.0× | | | 22.4× | |"
    results["tlss"] = phase([0.0, 0.0], [0, 0], [20, 20])
    assert "unbounded (TL-SS 0.0000)" in report.paper_table(results)[-1]


def test_only_a_study_the_paper_ran_gets_the_paper_table():
    results = json.loads((ROOT / "docs/runs/hopper-quick/results.json").read_text())

    def beside(results):
        return [r for r in report.table(results).splitlines() if r.startswith("| Beside the paper")]

    assert beside(results) == []
    results["reference"] = {"paper": {"tlss/failure_rate": "0.0008"}}
    assert len(beside(results)) == 1
