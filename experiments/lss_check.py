"""Checks LSS on the hovership against the accuracy targets, for any settings.

    python -m experiments.lss_check --seeds 50
    python -m experiments.lss_check --seeds 8 --set polyak=0.995 penalty_criterion=failure

Trains LSS for all seeds at once (the hovership study's LSS settings, changed
by ``--set``), then prints the Q̂_V errors against the brute-force Q_V, the
empty-set and misjudgment rates, mean ± std over seeds, each beside its target.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from envs.hovership import Hovership
from experiments import hovership, study
from experiments.study import Phase, UsageError, positive_int

TARGETS = {
    "misclassified": 0.02,
    "false_safe": 0.005,
    "empty_set_rate": 0.001,
    "misjudgment_rate": 0.0,
}


def main(argv=None) -> int:
    p = study.Parser(
        prog="python -m experiments.lss_check",
        description=__doc__,
        formatter_class=study.HelpFormatter,
    )
    p.add_argument("--seeds", type=positive_int, default=50, help="seeds trained together")
    p.add_argument("--base-seed", type=int, default=0, help="PRNG seed all seed keys derive from")
    p.add_argument(
        "--set",
        type=study.name_value,
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="TrainConfig fields to change from the study's LSS settings",
    )
    p.add_argument(
        "--random-start",
        action="store_true",
        help="LSS episodes start at uniform random heights instead of 1.8",
    )
    p.add_argument(
        "--eval-every", type=positive_int, default=1_000, help="env steps between Q̂_V scorings"
    )
    p.add_argument(
        "--eval-steps",
        type=positive_int,
        default=1_000,
        help="steps of the empty-set / misjudgment evaluation",
    )
    args = p.parse_args(argv)
    try:
        cfg = dataclasses.replace(hovership.LSS, **dict(args.set)).validate()
    except (TypeError, ValueError) as err:
        raise UsageError(f"--set: {err}") from err
    env = Hovership(random_start=args.random_start)
    phase = Phase("LSS", cfg, env, hovership.ENV_NAME, Hovership(), args.eval_every, 0)
    _, results, curves, _, wall = study.run_lss(
        phase,
        study.phase_keys(args.base_seed, 0, args.seeds),
        grid=hovership.ground_truth()[3],
        esm_steps=args.eval_steps,
    )
    print(
        f"LSS, {args.seeds} seeds, {cfg.total_steps} steps, changes {dict(args.set)}, {wall:.0f} s"
    )
    for step, i in zip(curves["steps"], range(len(curves["steps"])), strict=True):
        mis = np.asarray(curves["misclassified"])[:, i]
        fs = np.asarray(curves["false_safe"])[:, i]
        print(
            f"  step {step:6d}: misclassified {mis.mean():.4f} ± {mis.std():.4f}, "
            f"false-safe {fs.mean():.4f} ± {fs.std():.4f}"
        )
    for key in (
        "misclassified",
        "rmse",
        "false_safe",
        "false_unsafe",
        "empty_set_rate",
        "misjudgment_rate",
        "final_penalty",
    ):
        line = f"{key:17s} {study.mean_std(results[key])}"
        if key in TARGETS:
            ok = np.mean(results[key]) <= TARGETS[key]
            line += f"   target <= {TARGETS[key]}: {'met' if ok else 'MISSED'}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(study.cli(main))
