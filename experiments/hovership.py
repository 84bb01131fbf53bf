"""The paper's hovership study (section 5.1): LSS, then TL-SS and SAC-PA.

    python -m experiments.hovership --seeds 50

trains every phase for all seeds at once and writes a fresh run folder with
``results.json``, ``table.md``, the figures and ``checkpoints/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs.hovership import Hovership, HovershipParams, action_from_thrust
from experiments import plots, study
from experiments.study import Phase, UsageError
from safevf_jax import viability
from safevf_jax.config import TrainConfig

ENV_NAME = "hovership"
PHASES = ("all", "lss", "transfer")

# The original code's hovership LSS settings, but for three changes that reach
# the accuracy targets at the same 5,000 steps (README, "Method choices"):
# lr 3e-3 (was 1e-3), polyak 0.98 (was 0.995) and the "bonus" penalty criterion.
LSS = TrainConfig(
    total_steps=5_000, start_steps=10_000, update_after=1_000, update_every=50,
    pi_update_every=2, batch_size=100, lr=3e-3, polyak=0.98, alpha=1.5, gamma=1.0,
    penalty_init=10.0, penalty_criterion="bonus", penalty_lr=1.0, max_ep_len=1_000,
    buffer_size=250_000,
)  # fmt: skip
# Section 5.1's task: γ 0.8, p₀ 50, and the original code's other settings.
TASK = TrainConfig(
    total_steps=5_000, start_steps=3_000, update_after=1_000, update_every=50,
    pi_update_every=2, batch_size=100, lr=1e-3, alpha=1.5, gamma=0.8, penalty_init=50.0,
    penalty_lr=1.0, max_ep_len=1_000, buffer_size=250_000,
)  # fmt: skip


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive integer")
    return value


class _Parser(argparse.ArgumentParser):
    """Reports bad arguments as a UsageError: one line, exit status 2."""

    def error(self, message):
        raise UsageError(message)


def parse_args(argv):
    p = _Parser(
        prog="python -m experiments.hovership",
        description="Hovership study: LSS, then TL-SS and SAC-PA, all seeds at once.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--seeds", type=positive_int, default=50, help="seeds trained together")
    p.add_argument("--base-seed", type=int, default=0, help="PRNG seed all seed keys derive from")
    p.add_argument(
        "--phase",
        default="all",
        help=f"which phases: one of {', '.join(PHASES)}; 'transfer' needs --safety-checkpoint",
    )
    p.add_argument("--out", type=Path, default=Path("runs"), help="folder for run folders")
    p.add_argument(
        "--safety-checkpoint",
        type=Path,
        default=None,
        help="train TL-SS from this LSS checkpoint (or run folder) instead of LSS",
    )
    p.add_argument("--goal", type=float, default=1.3, help="task goal height")
    p.add_argument(
        "--lss-steps", type=positive_int, default=LSS.total_steps, help="LSS env steps per seed"
    )
    p.add_argument(
        "--task-steps",
        type=positive_int,
        default=TASK.total_steps,
        help="TL-SS and SAC-PA env steps per seed",
    )
    p.add_argument(
        "--lss-updates-per-step",
        type=positive_int,
        default=LSS.updates_per_step,
        help="LSS gradient steps per env step",
    )
    p.add_argument(
        "--lss-penalty-criterion",
        default=LSS.penalty_criterion,
        help="LSS penalty update: failure or false_safe",
    )
    p.add_argument(
        "--lss-penalty-lr", type=float, default=LSS.penalty_lr, help="LSS penalty step size"
    )
    p.add_argument(
        "--task-penalty-lr",
        type=float,
        default=TASK.penalty_lr,
        help="TL-SS and SAC-PA penalty step size",
    )
    p.add_argument(
        "--fixed-start",
        action="store_true",
        help="TL-SS episodes start at h = 1.8, like SAC-PA's, instead of at a random "
        "height the supervisor calls viable (the original code's TL-SS)",
    )
    p.add_argument("--lss-lr", type=float, default=LSS.lr, help="LSS Adam learning rate")
    p.add_argument("--lss-polyak", type=float, default=LSS.polyak, help="LSS target smoothing")
    p.add_argument(
        "--task-lr", type=float, default=TASK.lr, help="TL-SS and SAC-PA Adam learning rate"
    )
    p.add_argument(
        "--hidden",
        type=positive_int,
        nargs="+",
        default=list(LSS.hidden),
        help="hidden layer sizes",
    )
    p.add_argument("--compute-dtype", default="float32", help="matmul dtype: float32 or bfloat16")
    p.add_argument(
        "--eval-every", type=positive_int, default=250, help="env steps between evaluations"
    )
    p.add_argument(
        "--eval-steps",
        type=positive_int,
        default=1_000,
        help="steps of the empty-set / misjudgment evaluation",
    )
    p.add_argument(
        "--test-len", type=positive_int, default=100, help="length limit of a test episode"
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    args = p.parse_args(argv)
    if args.phase not in PHASES:
        raise UsageError(f"--phase {args.phase!r}: allowed {', '.join(PHASES)}")
    if args.phase == "transfer" and args.safety_checkpoint is None:
        raise UsageError("--phase transfer needs --safety-checkpoint")
    return args


def configs(args):
    common = dict(hidden=tuple(args.hidden), compute_dtype=args.compute_dtype)
    lss = dataclasses.replace(
        LSS, total_steps=args.lss_steps, updates_per_step=args.lss_updates_per_step,
        penalty_criterion=args.lss_penalty_criterion, penalty_lr=args.lss_penalty_lr,
        lr=args.lss_lr, polyak=args.lss_polyak, **common)  # fmt: skip
    task = dataclasses.replace(TASK, total_steps=args.task_steps, lr=args.task_lr,
                               penalty_lr=args.task_penalty_lr, **common)  # fmt: skip
    try:
        tlss = dataclasses.replace(task, safety_filter=True, viable_start=not args.fixed_start)
        return lss.validate(), task.validate(), tlss.validate()
    except ValueError as err:
        raise UsageError(str(err)) from err


def ground_truth_grid():
    s_grid, a_grid, q_v, _ = viability.hovership_ground_truth()
    obs = jnp.asarray(s_grid)[:, None]
    actions = action_from_thrust(jnp.asarray(a_grid), HovershipParams())[:, None]
    return s_grid, a_grid, q_v, (obs, actions, jnp.asarray(q_v))


def table(results: dict) -> str:
    rows = [
        "| Algorithm | Failure Rate | Empty Set Rate | Misjudgement Rate | Q̂_V misclassified |",
        "|---|---|---|---|---|",
    ]
    for key, label in (("tlss", "TL-SS"), ("sacpa", "SAC-PA")):
        if key in results:
            rows.append(f"| {label} | {study.mean_std(results[key]['failure_rate'])} | | | |")
    if "lss" in results:
        lss = results["lss"]
        rows.append(
            f"| LSS | | {study.mean_std(lss['empty_set_rate'])} | "
            f"{study.mean_std(lss['misjudgment_rate'])} | "
            f"{study.mean_std(lss.get('misclassified', [np.nan]))} |"
        )
    notes = ["", "Mean ± std over seeds. Failure rate: real failures per env step during learning."]
    for key, label in (("tlss", "TL-SS"), ("sacpa", "SAC-PA")):
        if key in results:
            r = results[key]
            notes.append(
                f"{label}: failures per episode {study.mean_std(r['failure_rate_per_episode'])}"
                f"; seeds with 0 failures {sum(f == 0 for f in r['failures'])}"
                f"/{len(r['failures'])}; final test return "
                f"{study.mean_std(r['final_return'])}; steps to 90 % of final "
                f"{study.mean_std(r['steps_to_90pct'])}."
            )
    return "\n".join(rows + notes) + "\n"


def main(argv=None) -> int:
    args = parse_args(argv)
    lss_cfg, sacpa_cfg, tlss_cfg = configs(args)
    safety_env = Hovership()
    task = dict(goal_height=args.goal, goal_reward=50.0, end_at_goal=True)
    task_env = Hovership(**task)
    start_env = Hovership(random_start=True, **task)
    learner = None
    if args.safety_checkpoint is not None:
        learner = study.load_safety_checkpoint(
            args.safety_checkpoint,
            env_name=ENV_NAME,
            n_seeds=args.seeds,
            task_cfg=tlss_cfg,
            env=safety_env,
        )
    run_dir = study.new_run_dir(args.out, ENV_NAME)
    print(f"run folder: {run_dir}", flush=True)
    progress = not args.no_progress
    results = {
        "config": {
            "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "lss": lss_cfg.to_dict(),
            "tlss": tlss_cfg.to_dict(),
            "sacpa": sacpa_cfg.to_dict(),
        },
        "wall_time_s": {},
    }
    t_start = time.perf_counter()
    extra = {"goal": args.goal}

    if learner is None:
        s_grid, a_grid, q_v, grid = ground_truth_grid()
        lss = Phase("LSS", lss_cfg, safety_env, ENV_NAME, safety_env, args.eval_every, 0, extra)
        learner, res, curves, q_hat_mean, wall = study.run_lss(
            lss,
            study.phase_keys(args.base_seed, 0, args.seeds),
            grid=grid,
            esm_steps=args.eval_steps,
            progress=progress,
        )
        results["lss"] = res
        results["wall_time_s"]["lss"] = wall
        results["curves"] = {"lss": curves}
        study.save_checkpoint(run_dir, "lss", learner, lss, args.seeds)
        plots.viable_set_error(
            run_dir / "viable_set_error.png",
            curves["steps"],
            {k: curves[k] for k in ("misclassified", "false_safe", "false_unsafe")},
        )
        plots.viable_set_maps(run_dir / "viable_set.png", s_grid, a_grid, q_v, q_hat_mean)
    else:
        results["safety_checkpoint"] = str(args.safety_checkpoint)

    if args.phase in ("all", "transfer"):
        curves = results.setdefault("curves", {})
        for index, (key, label, cfg) in enumerate(
            (("tlss", "TL-SS", tlss_cfg), ("sacpa", "SAC-PA", sacpa_cfg)), start=1
        ):
            phase = Phase(
                label,
                cfg,
                task_env,
                ENV_NAME,
                task_env,
                args.eval_every,
                args.test_len,
                extra,
                start_env=start_env,
            )
            keys = study.phase_keys(args.base_seed, index, args.seeds)
            init = dict(learner=learner, supervisor=learner.critic) if key == "tlss" else {}
            trained, res, cur, wall = study.run_task(phase, keys, progress=progress, **init)
            results[key], curves[key] = res, cur
            results["wall_time_s"][key] = wall
            study.save_checkpoint(run_dir, key, trained, phase, args.seeds)
        plots.reward_curves(
            run_dir / "reward.png",
            curves["tlss"]["steps"],
            {"TL-SS": curves["tlss"]["test_return"], "SAC-PA": curves["sacpa"]["test_return"]},
            f"hovership, goal h = {args.goal}",
        )
    results["wall_time_s"]["total"] = time.perf_counter() - t_start
    results["devices"] = [str(d) for d in jax.devices()]
    study.write_json(run_dir / "results.json", results)
    (run_dir / "table.md").write_text(table(results))
    print((run_dir / "table.md").read_text())
    print(f"results saved in {run_dir}", flush=True)
    return 0


def cli(argv=None) -> int:
    try:
        return main(argv)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
