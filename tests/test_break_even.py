"""The study tools around runs: the variant table, the break-even of a reused
supervisor, and the hovership's start distributions."""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tiny
from fake_results import metrics_of, phase_entry
from probe_envs import linear_supervisor, supervising

from experiments import break_even as break_even_cli
from experiments import compare as compare_cli
from safevf_jax import StudySpec, make_train, run_study
from safevf_jax.forensics import CAUSES
from safevf_jax.studies import builtin_spec, hovership
from safevf_jax.study import arms, break_even, compare, intervals

ROOT = Path(__file__).resolve().parents[1]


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


def test_break_even_names_tasks_with_or_without_a_goal():
    # The hopper's task has no goal: its one setting names it.
    hopper = {"lss": [400, 440], "tasks": [{"tlss": [20, 16], "sacpa": [200, 204],
                                             "task": {"backend": "generalized"}}]}  # fmt: skip
    rows = break_even.table(hopper, break_even.totals(hopper))
    assert rows[3].startswith("| 1 | backend generalized | ")
    assert break_even.task_labels([{"goal": 1.3, "flag": True}]) == ["goal 1.3"]
    assert break_even.task_labels([{"goal": 1.3, "flag": True}, {"goal": 1.3, "flag": False}]) == [
        "flag True",
        "flag False",
    ]
    assert break_even.task_labels([{}]) == ["the study's task"]


def test_break_even_bootstrap_resamples_the_seeds_together():
    # Seed 0's supervisor costs 10, seed 1's 30; SAC-PA fails 20 per task in
    # both. A resample of seed 0 twice breaks even at k = 1, of seed 1 twice
    # (30 against 20) only at the extrapolated ceil(30 / 20) = 2, and the
    # mixed ones (mean 20) at 1: k = 1 in 3 of 4 resamples.
    data = {"lss": [10, 30], "tasks": [{"tlss": [0, 0], "sacpa": [20, 20], "task": {}}]}
    tot = break_even.totals(data)
    assert tot["break_even_measured"] == 1
    boot = tot["bootstrap"]
    assert boot["k"][1] == pytest.approx(0.75, abs=0.02)
    assert boot["k"][2] == pytest.approx(0.25, abs=0.02)
    assert boot["k_interval"] == [1, 2]
    said = break_even.words(data, tot)[0]
    assert "k = 2 (extrapolated) in 2" in said and said.endswith(": 95 % interval k = 1–2.")
    # Every seed alike: every resample is the same study.
    alike = {"lss": [30, 30], "tasks": [{"tlss": [0, 0], "sacpa": [20, 20], "task": {}}]}
    boot = break_even.totals(alike)["bootstrap"]
    assert boot["k"] == {2: 1.0} and boot["extrapolated_interval"] == [2, 2]


def test_break_even_takes_sacpa_runs_of_other_settings_per_task(tmp_path, capsys):
    study = fake_run(tmp_path / "study", hovership.PAPER, ("lss", "tlss", "sacpa"))
    # Committed elsewhere under its own name, the supervisor is still found.
    moved = tmp_path / "elsewhere" / "study"
    transfer = fake_run(
        tmp_path / "transfer", hovership.PAPER, ("tlss", "sacpa"), safety_checkpoint=str(moved),
    )  # fmt: skip
    no_warmup = hovership.PAPER.replace(sacpa=hovership.PAPER.sacpa.replace(start_steps=0))
    stand_ins = [fake_run(tmp_path / f"sacpa{i}", no_warmup, ("sacpa",)) for i in range(2)]
    own = break_even.collect(study, [transfer])
    assert [t["sacpa"] for t in own["tasks"]] == [[2, 0], [2, 0]]
    data = break_even.collect(study, [transfer], stand_ins)
    assert [t["sacpa_run"] for t in data["tasks"]] == list(map(str, stand_ins))
    other_goal = hovership.PAPER.replace(task=dataclasses.replace(hovership.PAPER.task, goal=1.5))
    wrong = fake_run(tmp_path / "wrong", other_goal, ("sacpa",))
    out = tmp_path / "out"
    for sacpa, message in (([stand_ins[0]], "1 --sacpa runs for 2 tasks"),
                           ([stand_ins[0], wrong], "is not on the task and seeds")):  # fmt: skip
        argv = [str(study), str(transfer), "--sacpa", *map(str, sacpa), "--out", str(out)]
        assert break_even_cli.main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
def test_break_even_of_the_tiny_study_and_its_transfer(hovership_runs, tmp_path, capsys):
    study, transfer = hovership_runs
    assert break_even_cli.main([str(study), str(transfer), "--out", str(tmp_path)]) == 0
    saved = json.loads((tmp_path / "break_even.json").read_text())
    results = json.loads((study / "results.json").read_text())
    assert saved["lss"] == results["lss"]["failures"]
    assert [t["task"]["goal"] for t in saved["tasks"]] == [1.3, 1.5]
    assert (tmp_path / "failures_over_tasks.png").is_file()
    assert "| 2 | goal 1.5 |" in capsys.readouterr().out


def fake_run(folder, config, phases, **more):
    """A run folder with a results.json of two seeds in ``phases``: seed 0
    fails twice and reaches the goal at its last test, seed 1 never fails."""
    per_seed = {
        "failures": [2, 0], "failure_rate": [0.0004, 0.0], "failure_rate_per_episode": [0.5, 0.0],
        "final_discounted_return": [40.0, 0.0], "steps_to_90pct": [500.0, None],
        "diverged": [False, False], "final_penalty": [50.0, 50.0],
    }  # fmt: skip
    goal = [[False, True], [False, False]]
    results = {
        "config": config.to_dict(), "task_has_goal": True,
        **{p: phase_entry(p, 2, **metrics_of(p, per_seed)) for p in phases},
        "curves": {p: {"test_reached_goal": goal} for p in phases},
        "wall_time_s": dict.fromkeys(phases, 10.0), **more,
    }  # fmt: skip
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps(results))
    return folder


def test_break_even_refuses_a_transfer_from_another_supervisor(tmp_path, capsys):
    study = fake_run(tmp_path / "study", hovership.PAPER, ("lss", "tlss", "sacpa"))
    other = fake_run(
        tmp_path / "other", hovership.PAPER, ("tlss", "sacpa"),
        safety_checkpoint=str(tmp_path / "elsewhere"),
    )  # fmt: skip
    out = tmp_path / "out"
    for argv, message in (
        ([str(study), str(other)], "reuses the supervisor"),
        ([str(other), str(study)], "has no LSS phase"),
    ):
        assert break_even_cli.main([*argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_compare_names_each_runs_changes_from_its_preset(tmp_path, capsys):
    tlss = hovership.PAPER.tlss.replace(total_steps=300, start_steps=100)
    sacpa = hovership.PAPER.sacpa.replace(total_steps=300, start_steps=100)
    task = dataclasses.replace(hovership.PAPER.task, goal=1.5)
    changed = hovership.PAPER.replace(tlss=tlss, sacpa=sacpa, task=task)
    # SAC-PA alone: LSS's and TL-SS's settings are not its changes.
    alone = hovership.PAPER.replace(
        lss=hovership.PAPER.lss.replace(lr=1.0),
        sacpa=hovership.PAPER.sacpa.replace(alpha=0.2),
    )
    runs = [
        fake_run(tmp_path / "a", changed, ("tlss", "sacpa")),
        fake_run(tmp_path / "b", alone, ("sacpa",)),
        fake_run(tmp_path / "c", hovership.PAPER, ("sacpa",)),
    ]
    assert compare_cli.main(list(map(str, runs))) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = [r for r in lines if r.startswith("| ") and not r.startswith("| variant")]
    labels = [r.split(" | ")[0][2:] for r in rows]
    # A change both task phases share is named once, for the task.
    assert labels == [
        "task.total_steps=300, task.start_steps=100, --goal 1.5",
        "task.total_steps=300, task.start_steps=100, --goal 1.5",
        "sacpa.alpha=0.2",
        "preset",
    ]
    # 2 failures in seed 0 only; seed 0 at the goal in its final test; the
    # late fraction over both tests of both seeds is 1 of 4.
    cells = rows[0].split(" | ")
    assert cells[1:3] == ["TL-SS", "2 (1 of 2)"]
    assert cells[5:7] == ["1 of 2", "0.25"]


def test_compare_reads_the_presets_of_a_users_own_study(tmp_path):
    # The user's study starts from the paper's hovership settings but makes
    # task.alpha=0.5 its preset: a run of it at 0.5 changed nothing, while a
    # run at the hovership's own alpha changed it back.
    base = hovership.PAPER.replace(env="myship", preset="mine")
    mine = base.replace(
        tlss=base.tlss.replace(alpha=0.5),
        sacpa=base.sacpa.replace(alpha=0.5),
    )
    spec = StudySpec(
        env_name="myship", description="a user's study", presets={"mine": mine},
        task_cls=hovership.HovershipTask, make_envs=None, reward_title=lambda config: "",
    )  # fmt: skip
    asked = []

    def spec_for(env_name):
        asked.append(env_name)
        return spec

    runs = [
        fake_run(tmp_path / "same", mine, ("lss", "tlss", "sacpa")),
        fake_run(tmp_path / "back", base, ("tlss", "sacpa")),
    ]
    rows = [r for r in compare.rows(runs, spec_for=spec_for) if r.startswith("| ")]
    labels = [r.split(" | ")[0][2:] for r in rows if not r.startswith("| variant")]
    assert labels == ["preset", "preset", "preset"] + [f"task.alpha={base.tlss.sac.alpha}"] * 2
    assert asked == ["myship", "myship"]


def test_compare_refuses_a_folder_that_is_not_a_run_folder(tmp_path, capsys):
    run = fake_run(tmp_path / "run", hovership.PAPER, ("sacpa",))
    assert compare_cli.main([str(run), str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert f"{str(tmp_path / 'nothing')!r} is not a run folder" in err
    assert len(err.strip().splitlines()) == 1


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
    # TL-SS's candidate starts: the kernel too, where the default draws from [0, 2].
    candidates = np.asarray(jax.vmap(envs.start.reset)(keys).obs[:, 0])
    assert candidates.min() >= 0.85 and candidates.max() <= 2.0
    assert np.asarray(jax.vmap(fixed.start.reset)(keys).obs[:, 0]).min() < 0.1


def test_tl_ss_episodes_start_in_the_kernel_under_kernel_starts():
    # TL-SS as the study trains it, one step per episode so that every
    # buffer row is a start, under a supervisor that calls every pair safe:
    # each start is a candidate of the study's start env.
    config = hovership.PAPER.replace(task=hovership.HovershipTask(task_start="kernel"))
    envs = hovership.make_envs(config)
    cfg = config.tlss.replace(
        total_steps=200, max_ep_len=1, update_after=10_000, hidden=(8,),
        batch_size=8,
    )  # fmt: skip
    sup = supervising(linear_supervisor(offset=5.0), cfg, envs.task)
    trainer = make_train(cfg, envs.task, start_env=envs.start, supervisor=sup)
    state = trainer.init(jax.random.PRNGKey(0), supervisor=sup)
    state, _ = jax.jit(trainer.run_chunk)(state, jnp.arange(trainer.n_periods))
    starts = np.asarray(state.buffer.data.obs[:200, 0])
    # vibly's kernel: heights 0.85 to 2; the default's candidates reach below 0.1.
    assert starts.min() >= 0.85 and starts.max() <= 2.0 and starts.std() > 0.2


def test_an_unknown_task_start_is_one_line_and_exit_2(tmp_path, capsys):
    argv = tiny.HOVERSHIP + ["--task-start", "anywhere", "--out", str(tmp_path / "runs")]
    assert run_study(hovership.SPEC, argv) == 2
    err = capsys.readouterr().err
    assert "--task-start 'anywhere'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def test_compare_against_a_base_gives_per_seed_differences(tmp_path, capsys):
    base = fake_run(tmp_path / "base", hovership.PAPER, ("lss", "tlss", "sacpa"))
    ensemble = hovership.PAPER.replace(
        lss=hovership.PAPER.lss.replace(critic_ensemble=5),
        tlss=hovership.PAPER.tlss.replace(critic_ensemble=5),
    )
    # SAC-PA at the base's settings differs by 0 and gets no row.
    arm = fake_run(tmp_path / "arm", ensemble, ("lss", "tlss", "sacpa"))
    results = json.loads((arm / "results.json").read_text())
    results["lss"] = results["lss"] | {"failures": [5, 1]}
    results["tlss"] = results["tlss"] | {"final_discounted_return": [41.0, 3.0]}
    (arm / "results.json").write_text(json.dumps(results))
    assert compare_cli.main(["--against", str(base), str(arm)]) == 0
    rows = [r.split(" | ") for r in capsys.readouterr().out.splitlines() if "critic_ensemble" in r]
    lss, tlss = rows
    # LSS failures 5 − 2 and 1 − 0; TL-SS returns 41 − 40 and 3 − 0, higher in both seeds.
    assert lss[1] == "LSS" and lss[5].startswith("2.0 ")
    assert tlss[1] == "TL-SS" and tlss[2].startswith("0.0 ") and tlss[4].startswith("2.0 ")
    assert tlss[5] == "2 of 2 |"
    other = hovership.PAPER.replace(run=dataclasses.replace(hovership.PAPER.run, base_seed=3))
    elsewhere = fake_run(tmp_path / "elsewhere", other, ("lss",))
    assert compare_cli.main(["--against", str(base), str(elsewhere)]) == 2
    err = capsys.readouterr().err
    assert "paired differences need the same seeds" in err and len(err.strip().splitlines()) == 1


def test_compare_gives_the_bracket_of_runs_that_have_one(tmp_path, capsys):
    bounds = {f"bracket_{s}_{b}": [0.1, 0.3] for s, b in compare.BRACKET}
    base = fake_run(tmp_path / "base", hovership.PAPER, ("lss",), bracket={})
    results = json.loads((base / "results.json").read_text())
    results["lss"] |= bounds
    (base / "results.json").write_text(json.dumps(results))
    wider = hovership.PAPER.replace(lss=hovership.PAPER.lss.replace(alpha=3.0))
    arm = fake_run(tmp_path / "arm", wider, ("lss",), bracket={})
    results = json.loads((arm / "results.json").read_text())
    results["lss"] |= bounds | {"bracket_uniform_false_unsafe_lo": [0.0, 0.1]}
    (arm / "results.json").write_text(json.dumps(results))
    plain = fake_run(tmp_path / "plain", wider, ("lss",))
    assert compare_cli.main([str(base), str(arm), str(plain)]) == 0
    printed = capsys.readouterr().out.splitlines()
    brackets = printed[printed.index(compare.BRACKET_HEAD.format(variant="variant")) :]
    # Only the two bracketed runs get a row: the base, then the arm.
    assert [r.split(" | ")[0] for r in brackets[2:4]] == ["| preset", "| lss.alpha=3.0"]
    assert brackets[4] == ""
    assert brackets[3].split(" | ")[2].startswith("0.0500 ")
    assert compare_cli.main(["--against", str(base), str(arm)]) == 0
    paired = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| lss.alpha")]
    # The arm's uniform false-unsafe bound is 0.1 and 0.2 below the base's.
    assert len(paired) == 2 and paired[1].split(" | ")[2].startswith("-0.1500 ")


def test_compare_names_the_supervisor_where_tl_ss_runs_reuse_different_ones(tmp_path, capsys):
    study = fake_run(tmp_path / "study", hovership.PAPER, ("lss", "tlss", "sacpa"))
    again = fake_run(
        tmp_path / "again", hovership.PAPER, ("tlss",), safety_checkpoint=str(study)
    )  # fmt: skip
    other = fake_run(
        tmp_path / "other", hovership.PAPER, ("tlss",), safety_checkpoint=str(tmp_path / "sv")
    )  # fmt: skip
    results = json.loads((other / "results.json").read_text())
    results["tlss"] |= {"failures": [3, 5]}
    (other / "results.json").write_text(json.dumps(results))

    def tlss_labels(argv):
        assert compare_cli.main(argv) == 0
        rows = [r.split(" | ") for r in capsys.readouterr().out.splitlines() if "| TL-SS |" in r]
        return [r[0] for r in rows]

    # The study's own TL-SS and a rerun from its supervisor: one supervisor, no names.
    assert tlss_labels([str(study), str(again)]) == ["| preset", "| preset"]
    assert tlss_labels([str(study), str(other)]) == ["| preset", "| supervisor sv"]
    # Paired: TL-SS at the same settings from another supervisor gets its row,
    # 3 − 2 and 5 − 0 failures; from the same one it differs by 0 and gets none.
    assert compare_cli.main(["--against", str(study), str(other)]) == 0
    (row,) = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| supervisor sv")]
    assert row.split(" | ")[2].startswith("3.0 ")
    assert compare_cli.main(["--against", str(study), str(again)]) == 0
    assert "| TL-SS |" not in capsys.readouterr().out


def test_a_paired_ratio_is_exact_where_every_seed_has_it_and_brackets_it_otherwise():
    sacpa = np.array([10.0, 20.0, 25.0, 11.0, 18.0, 9.0, 12.0, 22.0, 8.0, 13.0])
    assert intervals.ratio_ci(0.1 * sacpa, sacpa) == pytest.approx((0.1, 0.1, 0.1))
    tlss = np.array([1.0, 2.0, 3.0, 1.0, 2.0, 0.0, 1.0, 2.0, 1.0, 1.0])
    ratio, low, high = intervals.ratio_ci(tlss, sacpa)
    assert ratio == pytest.approx(tlss.mean() / sacpa.mean())
    assert low < ratio < high < 0.15
    assert intervals.ratio_ci(tlss, np.zeros(10)) is None


def test_the_arms_table_pairs_tl_ss_with_sac_pa_seed_by_seed(capsys):
    run = ROOT / "docs" / "runs" / "pointmass-heldout"
    results = json.loads((run / "results.json").read_text())
    rows = arms.rows(run)
    for figure, key, sign in (
        ("final test return", "final_return", 1),
        ("real failures per env step", "failure_rate", -1),
    ):
        row = next(r for r in rows if r.startswith(f"| {figure} |"))
        pairs = zip(results["tlss"][key], results["sacpa"][key], strict=True)
        better = sum(sign * (t - s) > 0 for t, s in pairs)
        assert row.endswith(f"| {better} of 10 |")
    lss_only = ROOT / "docs" / "runs" / "pointmass-tuning-lss-paper"
    assert compare_cli.main(["--arms", str(lss_only)]) == 2
    assert "no TL-SS phase in" in capsys.readouterr().err


def test_compare_splits_each_arm_s_failures_at_the_warm_up():
    run = ROOT / "docs" / "runs" / "pointmass-tuning-transfer-paper"
    results = json.loads((run / "results.json").read_text())
    rows = compare.rows([run], spec_for=lambda name: builtin_spec(name))
    head = rows.index(compare.WINDOW_HEAD)
    for phase, label in (("tlss", "TL-SS"), ("sacpa", "SAC-PA")):
        row = next(r for r in rows[head:] if f"| {label} |" in r)
        warm = sum(results[phase][f"failures_{c}_warmup"][i] for c in CAUSES for i in range(10))
        after = sum(results[phase][f"failures_{c}_learning"][i] for c in CAUSES for i in range(10))
        assert warm + after == sum(results[phase]["failures"])
        assert f"| {warm:g} (" in row and f"| {after:g} (" in row
