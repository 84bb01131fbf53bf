"""Checks LSS on the hovership against the accuracy targets, for any settings.

    python -m experiments.lss_check --seeds 50
    python -m experiments.lss_check --seeds 8 --set lss.polyak=0.995 --lss-fixed-start

Trains LSS for all seeds at once, with the hovership study's config and the
same options (``--preset``, ``--seeds``, ``--set lss.FIELD=VALUE``, ...), then
prints the Q̂_V errors against the brute-force Q_V, the empty-set and
misjudgment rates, mean ± std over seeds, each beside its target. It writes
no run folder.
"""

from __future__ import annotations

import sys

import numpy as np

from safevf_jax.studies import hovership
from safevf_jax.study import cli
from safevf_jax.study.intervals import mean_std
from safevf_jax.study.phases import phase_keys, train_lss

TARGETS = {
    "misclassified": 0.02,
    "false_safe": 0.005,
    "empty_set_rate": 0.001,
    "misjudgment_rate": 0.0,
}


def check(argv=None) -> int:
    config, options = cli.parse(hovership.SPEC, argv)
    if options.print_config:
        cli.print_config(config)
        return 0
    envs = hovership.make_envs(config)
    run = train_lss(
        config.lss,
        envs.safety,
        phase_keys(config.run.base_seed, 0, config.run.seeds),
        hp=config.hparams("lss"),
        eval_env=envs.lss_eval,
        eval_every=config.eval.eval_every,
        eval_steps=config.eval.eval_steps,
        truth=hovership.ground_truth(),
        progress=options.progress,
    )
    results, curves = run.results, run.curves
    print(f"LSS, {config.run.seeds} seeds, {config.lss.sac.total_steps} steps, {run.wall_s:.0f} s")
    for i, step in enumerate(curves["steps"]):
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
        line = f"{key:17s} {mean_std(getattr(results, key))}"
        if key in TARGETS:
            ok = np.mean(getattr(results, key)) <= TARGETS[key]
            line += f"   target <= {TARGETS[key]}: {'met' if ok else 'MISSED'}"
        print(line)
    return 0


def main(argv=None) -> int:
    return cli.cli(check, argv)


if __name__ == "__main__":
    sys.exit(main())
