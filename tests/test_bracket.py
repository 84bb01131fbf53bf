"""Q̂_V's certified bracket: its bounds by hand, its labels on the cart-pole,
and the command that scores a run folder on it."""

import dataclasses
import json
import shutil

import jax.numpy as jnp
import numpy as np
import pytest

from experiments import bracket as bracket_cli
from safevf_jax.study import report
from safevf_jax.truth import bracket
from safevf_jax.truth import cartpole as cartpole_truth
from safevf_jax.truth.checks import CHECK_SECONDS


def _sample(certified, nonviable, strata):
    certified, nonviable = np.asarray(certified, bool), np.asarray(nonviable, bool)
    n = len(strata)
    return bracket.Bracket(np.zeros((n, 4)), np.asarray(strata), certified, nonviable,
                           jnp.zeros((n, 5)), jnp.zeros((certified.shape[1], 1)))  # fmt: skip


def test_the_bounds_by_hand():
    # Two uniform states of two pairs each: certified, uncertain; probably
    # non-viable, certified. Q̂_V accepts the first and the third pair.
    sample = _sample([[1, 0], [0, 1]], [[0, 0], [1, 0]], [0, 0])
    accepted = jnp.asarray([[True, False], [True, False]])
    got = {k: float(v) for k, v in bracket.scores(accepted, sample).items()}
    # Refused: the uncertain pair and a certified one; accepted: a certified
    # pair and a probably non-viable one.
    assert got["uniform_false_unsafe_lo"] == 0.25 and got["uniform_false_unsafe_hi"] == 0.5
    assert got["uniform_false_safe_lo"] == 0.25 and got["uniform_false_safe_hi"] == 0.25
    assert np.isnan(got["kernel_false_unsafe_lo"])  # a stratum with no state


def test_a_relabelling_moves_no_bound_further_than_the_pairs_it_relabels():
    a = _sample([[1, 0], [0, 1]], [[0, 0], [1, 0]], [0, 1])
    b = _sample([[1, 1], [0, 1]], [[0, 0], [1, 0]], [0, 1])
    assert bracket.label_change(a, b) == {"uniform": 0.5, "kernel": 0.0}
    with pytest.raises(ValueError, match="different samples"):
        bracket.label_change(a, dataclasses.replace(a, states=a.states + 1.0))


@pytest.fixture(scope="module")
def coarse():
    return bracket.bracket(cartpole_truth.truth(), 11, 2.0, per_stratum=40)


def test_labels_certify_only_pairs_that_survive_and_never_both(coarse):
    assert not (coarse.certified & coarse.nonviable).any()
    in_kernel, uniform = coarse.strata == 1, coarse.strata == 0
    # Inside the kernel nearly every pair is kept alive; uniform over the box
    # (most of it beyond rescue) few are.
    assert coarse.certified[in_kernel].mean() > 0.8
    assert coarse.certified[uniform].mean() < 0.5 < coarse.nonviable[uniform].mean()
    # The sample is drawn by its own kernel: labelled by a finer one, it stays.
    finer = bracket.bracket(cartpole_truth.truth(), 11, 2.0, label_points=13, per_stratum=40)
    np.testing.assert_array_equal(finer.states, coarse.states)


def test_the_command_writes_each_seed_s_bounds_into_the_run(cartpole_run, tmp_path, capsys):
    # The study scored its own bracket on the preset's 8 states a stratum; the
    # command scores the saved supervisors again on the same sample.
    run = tmp_path / "run"
    shutil.copytree(cartpole_run, run)
    own = json.loads((run / "results.json").read_text())
    assert own["bracket"]["per_stratum"] == 8
    assert bracket_cli.main([str(run), "--per-stratum", "8"]) == 0
    results = json.loads((run / "results.json").read_text())
    lss = results["lss"]
    for stratum in bracket.STRATA:
        lo, hi = (np.asarray(lss[f"bracket_{stratum}_false_unsafe_{b}"]) for b in ("lo", "hi"))
        assert len(lo) == results["config"]["run"]["seeds"] and (lo <= hi).all()
        for name in bracket.BOUNDS:
            key = f"bracket_{stratum}_{name}"
            np.testing.assert_allclose(lss[key], own["lss"][key])
    assert (run / "table.md").read_text() == report.table(results)
    assert "| LSS, uniform over the box |" in capsys.readouterr().out


def test_a_run_without_a_kernel_truth_is_one_line_exit_2(hovership_runs, capsys):
    study, _ = hovership_runs
    assert bracket_cli.main([str(study)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no kernel ground truth" in err


def test_the_labelling_reports_each_controller_s_certified_count(coarse):
    truth, lines = cartpole_truth.truth(), []
    kernel = truth.kernel(11, 2.0)
    states = coarse.states[:: len(coarse.states) // 6]
    certified, _ = bracket.label(truth, states, kernel, steps=20, report=lines.append)
    stages = ["lqr", "synthesis of the 11-point kernel", "greedy of the 11-point kernel"]
    assert [line.split(": ")[1] for line in lines] == stages
    counts = [
        [int(n) for n in line.split(": ")[2].split(" live")[0].split(" of ")] for line in lines
    ]
    assert [live for _, live in counts] == [counts[0][1]] * 3
    assert [n for n, _ in counts] == sorted(n for n, _ in counts)
    assert counts[-1][0] == certified.sum() < counts[0][1] <= certified.size


@pytest.mark.slow
def test_a_recheck_at_the_certificates_own_horizon_loses_none():
    # A small sample: every recheck simulates each certified pair again.
    truth = cartpole_truth.truth()
    kernel = truth.kernel(11, 2.0)
    coarse = bracket.bracket(truth, 11, 2.0, per_stratum=10)
    same = bracket.recheck(truth, coarse, kernel, CHECK_SECONDS)
    longer = bracket.recheck(truth, coarse, kernel, 2 * CHECK_SECONDS)
    assert (same["points"], same["per_stratum"]) == (11, 10)
    for stratum, i in zip(bracket.STRATA, range(len(bracket.STRATA)), strict=True):
        certified = int(coarse.certified[coarse.strata == i].sum())
        assert same["strata"][stratum] == {"certified": certified, "lost": 0, "lost_share": 0.0}
        assert 0 <= longer["strata"][stratum]["lost"] <= certified
    # The horizon reaches the simulations: one step certifies pairs that 10 s do not.
    one_step, _ = bracket.label(truth, coarse.states, kernel, steps=1)
    assert (one_step >= coarse.certified).all() and one_step.sum() > coarse.certified.sum()


def test_a_recheck_shorter_than_the_certificates_is_one_line_exit_2(capsys):
    from experiments import truth as truth_cli

    with pytest.raises(SystemExit) as exit_:
        truth_cli.main(["cartpole", "--recheck-seconds", "5"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--recheck-seconds 5.0" in err[-1]
