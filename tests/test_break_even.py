"""The study tools around runs: the variant table, the break-even of a reused
supervisor, and the hovership's start distributions."""

import json

import jax
import numpy as np
import pytest
import tiny

from experiments import break_even, compare, hovership


def test_break_even_totals_by_hand():
    data = {
        "lss": [80, 100],
        "tasks": [
            {"tlss": [1, 0], "sacpa": [10, 6], "task": {"goal": 1.3}},
            {"tlss": [0, 2], "sacpa": [8, 12], "task": {"goal": 1.0}},
        ],
    }
    tot = break_even.totals(data)
    # Per seed, LSS then LSS + each TL-SS run; 0 then each SAC-PA run added up.
    assert tot["with_supervisor"] == [[80, 100], [81, 100], [81, 102]]
    assert tot["from_scratch"] == [[0, 0], [10, 6], [18, 18]]
    assert tot["break_even_measured"] is None
    # SAC-PA fails (10 + 6 + 8 + 12) / 4 = 9 times a task, TL-SS 3 / 4 = 0.75:
    # LSS's mean 90 is repaid after ceil(90 / 8.25) = 11 tasks.
    assert tot["saved_per_task"] == pytest.approx(8.25)
    assert tot["break_even_extrapolated"] == 11
    cheap = {"lss": [4, 6], "tasks": data["tasks"]}
    assert break_even.totals(cheap)["break_even_measured"] == 1


def test_break_even_of_the_tiny_study_and_its_transfer(hovership_runs, tmp_path, capsys):
    study, transfer = hovership_runs
    assert break_even.main([str(study), str(transfer), "--out", str(tmp_path)]) == 0
    saved = json.loads((tmp_path / "break_even.json").read_text())
    results = json.loads((study / "results.json").read_text())
    assert saved["lss"] == results["lss"]["failures"]
    assert [t["task"]["goal"] for t in saved["tasks"]] == [1.3, 1.5]
    assert (tmp_path / "failures_over_tasks.png").is_file()
    assert "| 2 | goal 1.5 |" in capsys.readouterr().out


def test_break_even_refuses_a_transfer_from_another_supervisor(hovership_runs, tmp_path, capsys):
    study, transfer = hovership_runs
    other = tmp_path / "other"
    other.mkdir()
    results = json.loads((transfer / "results.json").read_text())
    results["safety_checkpoint"] = str(tmp_path / "elsewhere")
    (other / "results.json").write_text(json.dumps(results))
    out = tmp_path / "out"
    for argv, message in (
        ([str(study), str(other)], "reuses the supervisor"),
        ([str(transfer), str(study)], "has no LSS phase"),
    ):
        assert break_even.main([*argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_compare_names_each_runs_changes_from_its_preset(hovership_runs, capsys):
    study, transfer = hovership_runs
    assert compare.main([str(study), str(transfer)]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and "---" not in line]
    # tiny.HOVERSHIP sets all.total_steps=300 and task.start_steps=100.
    study_row = next(r for r in rows if "| TL-SS |" in r and "--goal" not in r)
    assert "task.start_steps=100" in study_row and "lss.total_steps=300" in study_row
    # A change both task phases share is named once, for the task.
    assert "sacpa.start_steps" not in study_row and "tlss.total_steps" not in study_row
    transfer_rows = [r for r in rows if "--goal 1.5" in r]
    assert [r.split(" | ")[1] for r in transfer_rows] == ["TL-SS", "SAC-PA"]
    results = json.loads((study / "results.json").read_text())
    failures = results["sacpa"]["failures"]
    sacpa_row = next(r for r in rows if "| SAC-PA |" in r and "--goal" not in r)
    assert f"| {sum(failures):g} ({sum(f > 0 for f in failures)} of 2) |" in sacpa_row


def test_kernel_starts_cover_the_viability_kernel_and_tests_start_at_1_8():
    config = hovership.PAPER.replace(task=hovership.HovershipTask(task_start="kernel"))
    envs = hovership.make_envs(config)
    keys = jax.random.split(jax.random.PRNGKey(0), 2000)
    starts = np.asarray(jax.vmap(envs.task.reset)(keys).obs[:, 0])
    # vibly's kernel: heights 0.85 to 2 (tests/data/vibly_hover_map.npz).
    assert starts.min() >= 0.85 and starts.max() <= 2.0
    assert starts.min() < 0.9 and starts.max() > 1.95
    assert float(envs.test.reset(keys[0]).obs[0]) == pytest.approx(1.8)
    fixed = hovership.make_envs(hovership.PAPER)
    assert float(fixed.task.reset(keys[1]).obs[0]) == pytest.approx(1.8)


def test_an_unknown_task_start_is_one_line_and_exit_2(tmp_path, capsys):
    argv = tiny.HOVERSHIP + ["--task-start", "anywhere", "--out", str(tmp_path / "runs")]
    assert hovership.main(argv) == 2
    err = capsys.readouterr().err
    assert "--task-start 'anywhere'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()
