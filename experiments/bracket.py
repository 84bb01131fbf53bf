"""Q̂_V's certified bracket for the run folders of a study with a kernel truth.

    python -m experiments.bracket RUN_DIR [RUN_DIR ...] [--check-points N]

Each run's LSS supervisors (its ``checkpoints/lss``) are scored on the fixed
stratified sample of ``safevf_jax.truth.bracket``, drawn and labelled with the
study's kernel at the run's ``--truth-points``: per seed and stratum, bounds
on false-unsafe and false-safe that hold whatever the kernel misses. They go
into the run's ``results.json`` (``lss.bracket_STRATUM_BOUND`` per seed, and
``bracket``, how the sample was drawn and labelled), whose ``table.md`` is
made anew; the bracket's table is printed.

With ``--check-points N``, the convergence check: the same sample is labelled
by the N-point kernel too, and each stratum's share of pairs whose label
changes is printed with the largest change of any seed's bound (never more
than that share). Nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import sys
from pathlib import Path

import jax
import numpy as np

from safevf_jax import load_learner, networks, provenance, sharding
from safevf_jax.arguments import ArgumentParser
from safevf_jax.checkpoint import CheckpointError
from safevf_jax.study import report, run_dir
from safevf_jax.study.records import record_of
from safevf_jax.truth import KERNEL_TRUTHS, bracket


def _truth_of(results: dict, path: Path):
    env = results["config"]["env"]
    points = results["config"]["task"].get("truth_points", 0)
    module = KERNEL_TRUTHS.get(env)
    if module is None or not points:
        raise ValueError(f"{str(path)!r}: the {env} run has no kernel ground truth to bracket")
    return (
        importlib.import_module(module).truth(),
        points,
        results["config"]["task"]["truth_horizon"],
    )


def seed_scores(path: Path, samples, n_seeds: int) -> list[dict]:
    """Every seed's bounds (``bracket.scores``) on each of ``samples`` for the
    LSS supervisors of run ``path``."""
    loaded = load_learner(path, "lss")
    q = networks.q_hat(loaded.cfg)
    out = []
    for sample in samples:
        one = bracket.scorer(sample, q)
        scores = sharding.to_host(jax.jit(jax.vmap(one))(loaded.learner.critic))
        out.append({k: np.asarray(v)[:n_seeds] for k, v in scores.items()})
    return out


def score_run(path: Path, per_stratum: int = bracket.BRACKET_STATES) -> list[str]:
    """Scores run ``path`` on its bracket and writes the bounds into it; its table rows."""
    results = run_dir.read_results(path)
    if "lss" not in results:
        raise ValueError(f"{str(path)!r} has no LSS phase to bracket")
    truth, points, horizon = _truth_of(results, path)
    sample = bracket.bracket(truth, points, horizon, per_stratum=per_stratum)
    n_seeds = results["config"]["run"]["seeds"]
    (scores,) = seed_scores(path, [sample], n_seeds)
    lss = record_of(results, "lss")
    bounds = {name: values.tolist() for name, values in scores.items()}
    results["lss"] = dataclasses.replace(lss, bracket=bounds).to_json()
    results["bracket"] = sample.about() | {"provenance": provenance.record()}
    run_dir.write_json(path / run_dir.RESULTS_FILE, results)
    (path / "table.md").write_text(report.table(results))
    return report.bracket_table(results)


def check_run(
    path: Path, check_points: int, per_stratum: int = bracket.BRACKET_STATES
) -> list[str]:
    """The convergence check of run ``path``'s bracket at ``check_points``."""
    results = run_dir.read_results(path)
    truth, points, horizon = _truth_of(results, path)
    own = bracket.bracket(truth, points, horizon, per_stratum=per_stratum)
    finer = bracket.bracket(truth, points, horizon, check_points, per_stratum=per_stratum)
    changed = bracket.label_change(own, finer)
    n_seeds = results["config"]["run"]["seeds"]
    before, after = seed_scores(path, [own, finer], n_seeds)
    rows = [
        f"| labels {points} → {check_points} points | pairs relabelled | largest change of a "
        "seed's bound |",
        "|---|---|---|",
    ]
    for stratum in bracket.STRATA:
        moved = max(
            float(np.max(np.abs(after[f"{stratum}_{b}"] - before[f"{stratum}_{b}"])))
            for b in bracket.BOUNDS
        )
        rows.append(f"| {stratum} | {changed[stratum]:.4f} | {moved:.4f} |")
    return rows


def main(argv=None) -> int:
    parser = ArgumentParser(
        prog="python -m experiments.bracket",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument(
        "--check-points", type=int, default=0,
        help="also label by this grid and print how far the bounds move (0: no)",
    )  # fmt: skip
    parser.add_argument(
        "--per-stratum", type=int, default=bracket.BRACKET_STATES, help="states in each stratum"
    )
    args = parser.parse_args(argv)
    if args.check_points and args.check_points < 5:
        parser.error(f"--check-points {args.check_points}: must be 0 (none) or at least 5")
    if args.per_stratum < 1:
        parser.error(f"--per-stratum {args.per_stratum}: must be a positive integer")
    try:
        for path in args.runs:
            if args.check_points:
                rows = check_run(path, args.check_points, args.per_stratum)
            else:
                rows = score_run(path, args.per_stratum)
            print(f"{path}:", *rows, sep="\n")
    except (ValueError, CheckpointError) as err:  # RunDirError is a ValueError
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
