"""A rerun beside its committed run (``experiments.rerun``), and the targets it judges."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tiny

from experiments import rerun as rerun_cli
from safevf_jax.study import rerun
from safevf_jax.study.targets import MET, MISSED, NOT_SHOWN, Target

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "docs" / "runs" / "pendulum-heldout-nofilter"


def copy(tmp_path, name: str, change=None) -> Path:
    path = tmp_path / name
    shutil.copytree(RUN, path)
    if change is not None:
        results = json.loads((path / "results.json").read_text())
        change(results)
        (path / "results.json").write_text(json.dumps(results))
    return path


def against(tmp_path, name, change=None) -> int:
    return rerun_cli.main([str(RUN), "--against", str(copy(tmp_path, name, change))])


def test_a_rerun_equal_to_the_bit_says_so(tmp_path, capsys):
    assert against(tmp_path, "same") == 0
    out = capsys.readouterr().out
    assert "Bit for bit: every shared per-seed entry is equal to the bit." in out
    assert "| tlss | 27 | 27 | 0 (0 overlap) |" in out
    assert "| tlss failures ≤ 0 | 0.0000 [0.0000, 0.0000] | met |" in out
    assert "No verdict flips." in out


def test_a_rerun_within_the_intervals_agrees_and_one_beyond_them_exits_1(tmp_path, capsys):
    def nudge(results):
        results["tlss"]["final_return"][0] += 1e-3

    def move(results):
        results["tlss"]["final_return"] = [v + 1e4 for v in results["tlss"]["final_return"]]

    assert against(tmp_path, "nudged", nudge) == 0
    out = capsys.readouterr().out
    assert "| tlss | 27 | 26 | 1 (1 overlap) |" in out
    assert "| tlss | final_return |" in out and "Bit for bit" not in out
    assert against(tmp_path, "moved", move) == 1
    assert "| tlss | final_return |" in capsys.readouterr().out.split("| target |")[0]


def test_a_verdict_that_a_rerun_flips_is_named_not_beyond_doubt(tmp_path, capsys):
    def one_failure(results):
        results["tlss"]["failures"][3] = 2

    assert against(tmp_path, "failed", one_failure) == 0
    out = capsys.readouterr().out
    assert "| tlss failures ≤ 0 | 0.0000 [0.0000, 0.0000] | met | 0.2000" in out
    assert out.rstrip().endswith("Verdicts that flip, so not beyond doubt: tlss failures ≤ 0.")


def test_a_figure_only_the_rerun_has_is_judged_but_flips_nothing(tmp_path, capsys):
    def without_failures(results):
        del results["tlss"]["failures"]

    committed = copy(tmp_path, "old", without_failures)
    assert rerun_cli.main([str(committed), "--against", str(RUN)]) == 0
    out = capsys.readouterr().out
    assert "| tlss failures ≤ 0 |  | no figure | 0.0000 [0.0000, 0.0000] | met |" in out
    assert out.rstrip().endswith("No verdict flips.")


def test_a_rerun_of_other_seeds_is_one_line_exit_2(tmp_path, capsys):
    def other_seeds(results):
        results["config"]["run"]["base_seed"] = 3

    assert against(tmp_path, "o", other_seeds) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must use the same seeds" in err[0]


@pytest.mark.parametrize(
    ("values", "at_most", "verdict"),
    [
        ([0.01] * 10, True, MET),
        ([0.0] * 9 + [0.2], True, NOT_SHOWN),
        ([0.2] * 10, True, MISSED),
        ([0.2] * 10, False, MET),
        ([0.01] * 10, False, MISSED),
    ],
)
def test_a_target_is_judged_on_the_end_of_the_interval_past_its_bound(values, at_most, verdict):
    # The second row's mean, 0.02, is under the bound; its interval's upper end is not.
    assert Target("lss", "x", 0.05, at_most).verdict(values) == verdict


def test_the_rerun_command_is_the_recorded_one_into_a_new_folder(tmp_path):
    recorded = "python -m experiments.cartpole --seeds 10 --out /gone --set 'all.hidden=(16,16)'"
    results = {"provenance": {"command": recorded}}
    assert rerun.command(results, tmp_path) == [
        "-m", "experiments.cartpole", "--seeds", "10", "--set", "all.hidden=(16,16)",
        "--out", str(tmp_path),
    ]  # fmt: skip
    recorded = "python -m experiments.cartpole --phase tlss --safety-checkpoint /gone/lss"
    reads = {"provenance": {"command": recorded}}
    with pytest.raises(ValueError, match="--safety-checkpoint '/gone/lss', which is not here"):
        rerun.command(reads, tmp_path)
    assert rerun.command(reads, tmp_path, str(tmp_path))[-4:] == [
        "--safety-checkpoint", str(tmp_path), "--out", str(tmp_path),
    ]  # fmt: skip
    with pytest.raises(ValueError, match="no study command"):
        rerun.command({"provenance": {"command": "pytest -q"}}, tmp_path)


@pytest.mark.slow
def test_a_run_rerun_on_the_same_machine_is_equal_bit_for_bit(tmp_path, capsys):
    argv = [*tiny.HOVERSHIP, "--phase", "lss", "--no-tensorboard", "--out", str(tmp_path / "a")]
    subprocess.run([sys.executable, "-m", "experiments.hovership", *argv], check=True, cwd=ROOT)
    (committed,) = (tmp_path / "a").iterdir()
    assert rerun_cli.main([str(committed), "--out", str(tmp_path / "b")]) == 0
    (again,) = (tmp_path / "b").iterdir()
    report = (again / rerun_cli.REPORT_FILE).read_text()
    assert "Bit for bit" in report and "| lss failures" not in report
    assert "| lss misclassified ≤ 0.02 |" in report
