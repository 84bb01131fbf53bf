"""The hovership study end to end, at a tiny size."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import tiny

from safevf_jax import run_study
from safevf_jax.studies import hovership
from safevf_jax.study import run_dir as run_dirs
from safevf_jax.study.config import StudyConfig


@pytest.mark.slow
def test_study_writes_every_output(hovership_runs):
    run_dir, _ = hovership_runs
    for name in (
        "results.json",
        "table.md",
        "reward.png",
        "viable_set.png",
        "viable_set_error.png",
    ):
        assert (run_dir / name).is_file(), name
    for phase in ("lss", "tlss", "sacpa"):
        assert (run_dir / "checkpoints" / phase / "config.json").is_file()
    results = json.loads((run_dir / "results.json").read_text())
    # The run's software and hardware, as the checkpoints' configs have them.
    recorded = results["provenance"]
    assert recorded["commit"] and recorded["versions"]["jax"] and recorded["device_count"] >= 1
    meta = json.loads((run_dir / "checkpoints" / "lss" / "config.json").read_text())
    assert meta["provenance"]["commit"] == recorded["commit"]
    table = (run_dir / "table.md").read_text()
    assert "Base seed 0 (it informed a choice, so no held-out evidence)" in table
    for key in (
        "misclassified",
        "rmse",
        "false_safe",
        "false_unsafe",
        "empty_set_rate",
        "misjudgment_rate",
        "final_penalty",
    ):
        assert len(results["lss"][key]) == 2, key
    for phase in ("tlss", "sacpa"):
        for key in (
            "failures",
            "failure_rate",
            "failure_rate_per_episode",
            "virtual_steps",
            "empty_set_events",
            "final_return",
            "steps_to_90pct",
        ):
            assert len(results[phase][key]) == 2, (phase, key)
    assert set(results["wall_time_s"]) == {"lss", "tlss", "sacpa", "total"}
    # SAC-PA runs without the filter: it never intervenes, finds no empty set
    # and takes no virtual step.
    sacpa = results["sacpa"]
    assert sacpa["interventions"] == sacpa["virtual_steps"] == sacpa["empty_set_events"] == [0, 0]
    assert "| TL-SS |" in table and "| SAC-PA |" in table and "| LSS |" in table


@pytest.mark.slow
def test_transfer_reuses_a_safety_checkpoint_for_a_new_goal(hovership_runs):
    run_dir, new_dir = hovership_runs
    results = json.loads((new_dir / "results.json").read_text())
    assert "lss" not in results and results["safety_checkpoint"] == str(run_dir)
    assert results["config"]["task"]["goal"] == 1.5
    assert len(results["tlss"]["failures"]) == 2
    # The run's envs pay at 1.5: the thrust that cancels the pull at h = 1.5,
    # 0.1 + tanh(0.75 x 0.5) = 0.4584 (action 0.4584 / 0.8 x 2 - 1), holds the
    # ship there, in the goal band, where the episode ends with reward 50.
    saved = json.loads((new_dir / run_dirs.STUDY_FILE).read_text())
    envs = hovership.make_envs(StudyConfig.from_dict(saved, hovership.HovershipTask))
    hold = (0.1 + np.tanh(0.75 * 0.5)) / 0.8 * 2 - 1
    for env in (envs.test, envs.task):
        state = env.step(env.reset_to(jnp.array([1.5])), jnp.array([hold]))
        assert float(state.pipeline_state[0]) == pytest.approx(1.5, abs=1e-4)
        assert float(state.reward) == 50.0 and float(state.done) == 1.0


@pytest.mark.slow
def test_one_task_phase_alone(hovership_runs, tmp_path):
    study_dir, _ = hovership_runs
    argv = tiny.HOVERSHIP + ["--out", str(tmp_path), "--phase", "tlss"]
    assert run_study(hovership.SPEC, argv + ["--safety-checkpoint", str(study_dir)]) == 0
    (run_dir,) = tmp_path.iterdir()
    results = json.loads((run_dir / "results.json").read_text())
    assert "tlss" in results and "sacpa" not in results and "lss" not in results
    assert results["complete"] and (run_dir / "reward.png").is_file()
    # The same seeds and supervisor as the study's TL-SS: the same results.
    study = json.loads((study_dir / "results.json").read_text())
    assert results["tlss"] == study["tlss"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--seeds", "0"], "--seeds"),
        (["--seeds", "-3"], "--seeds"),
        (["--seeds", "2.5"], "--seeds"),
        (["--phase", "bogus"], "--phase 'bogus'"),
        (["--phase", "transfer"], "needs --safety-checkpoint"),
        (["--phase", "lss", "--safety-checkpoint", "x"], "takes no --safety-checkpoint"),
        (["--phase", "sacpa", "--safety-checkpoint", "x"], "learns from scratch; it takes no"),
        (["--phase", "tlss"], "--phase tlss needs --safety-checkpoint"),
        (["--set", "lss.lr=-1"], "lr=-1"),
        (["--set", "lss.total_steps=125"], "total_steps=125"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, capsys):
    assert run_study(hovership.SPEC, argv + ["--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_missing_safety_checkpoint_is_refused(tmp_path, capsys):
    code = run_study(
        hovership.SPEC,
        [
            "--phase",
            "transfer",
            "--safety-checkpoint",
            str(tmp_path / "nope"),
            "--out",
            str(tmp_path / "runs"),
        ],
    )
    assert code == 2
    assert "does not exist" in capsys.readouterr().err
