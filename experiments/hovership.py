"""The paper's hovership study (section 5.1): LSS, then TL-SS and SAC-PA.

    python -m experiments.hovership --seeds 50

trains every phase for all seeds at once and writes a fresh run folder with
``results.json``, ``table.md``, the figures and ``checkpoints/``.
"""

from __future__ import annotations

import dataclasses
import sys

import jax.numpy as jnp

from envs.hovership import Hovership, HovershipParams, action_from_thrust
from experiments import study
from experiments.study import UsageError, positive_int
from safevf_jax import viability
from safevf_jax.config import TrainConfig

ENV_NAME = "hovership"

# The original code's hovership LSS settings, but for four changes that reach
# the accuracy targets at the same 5,000 steps (README, "Method choices"):
# lr 3e-3 (was 1e-3), polyak 0.98 (was 0.995), the "bonus" penalty criterion and
# 2 gradient steps per env step (was 1); the study also starts LSS episodes at
# random heights (--lss-fixed-start).
LSS = TrainConfig(
    total_steps=5_000, start_steps=10_000, update_after=1_000, update_every=50,
    updates_per_step=2, pi_update_every=2, batch_size=100, lr=3e-3, polyak=0.98, alpha=1.5,
    gamma=1.0, penalty_init=10.0, penalty_criterion="bonus", penalty_lr=1.0, max_ep_len=1_000,
    buffer_size=250_000,
)  # fmt: skip
# Section 5.1's task: γ 0.8, p₀ 50, and the original code's other settings but
# α 0.2 (was 1.5): at 1.5 neither TL-SS nor SAC-PA finds the goal band in 5,000
# steps (README, "Method choices").
TASK = TrainConfig(
    total_steps=5_000, start_steps=3_000, update_after=1_000, update_every=50,
    pi_update_every=2, batch_size=100, lr=1e-3, alpha=0.2, gamma=0.8, penalty_init=50.0,
    penalty_lr=1.0, max_ep_len=1_000, buffer_size=250_000,
)  # fmt: skip


def parse_args(argv):
    p = study.Parser(
        prog="python -m experiments.hovership",
        description="Hovership study: LSS, then TL-SS and SAC-PA, all seeds at once.",
        formatter_class=study.HelpFormatter,
    )
    study.add_common_args(p, seeds=50, eval_every=500, eval_steps=1_000, test_len=100)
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
        help="LSS penalty update: failure, false_safe or bonus",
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
        "--lss-fixed-start",
        action="store_true",
        help="LSS episodes start at h = 1.8 (the original code) instead of at uniform random "
        "heights in [0, 2]",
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
        "--task-alpha", type=float, default=TASK.alpha, help="TL-SS and SAC-PA entropy weight α"
    )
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
    args = p.parse_args(argv)
    study.check_common_args(args)
    return args


def configs(args):
    common = dict(hidden=tuple(args.hidden), compute_dtype=args.compute_dtype)
    lss = dataclasses.replace(
        LSS,
        total_steps=args.lss_steps,
        updates_per_step=args.lss_updates_per_step,
        penalty_criterion=args.lss_penalty_criterion,
        penalty_lr=args.lss_penalty_lr,
        lr=args.lss_lr,
        polyak=args.lss_polyak,
        **common,
    )
    task = dataclasses.replace(
        TASK,
        total_steps=args.task_steps,
        lr=args.task_lr,
        alpha=args.task_alpha,
        penalty_lr=args.task_penalty_lr,
        **common,
    )
    tlss = dataclasses.replace(task, safety_filter=True, viable_start=not args.fixed_start)
    try:
        return lss.validate(), task.validate(), tlss.validate()
    except ValueError as err:
        raise UsageError(str(err)) from err


def ground_truth():
    s_grid, a_grid, q_v, _ = viability.hovership_ground_truth()
    obs = jnp.asarray(s_grid)[:, None]
    actions = action_from_thrust(jnp.asarray(a_grid), HovershipParams())[:, None]
    return s_grid, a_grid, q_v, (obs, actions, jnp.asarray(q_v))


def main(argv=None) -> int:
    args = study.resumed_args(parse_args(argv), ENV_NAME)
    lss_cfg, sacpa_cfg, tlss_cfg = configs(args)
    task = dict(goal_height=args.goal, goal_reward=50.0, end_at_goal=True)
    spec = study.StudySpec(
        env_name=ENV_NAME,
        lss_cfg=lss_cfg,
        tlss_cfg=tlss_cfg,
        sacpa_cfg=sacpa_cfg,
        safety_env=Hovership(random_start=not args.lss_fixed_start),
        lss_eval_env=Hovership(),
        task_env=Hovership(**task),
        start_env=Hovership(random_start=True, **task),
        reward_title=f"hovership, goal h = {args.goal}",
        ground_truth=ground_truth,
        extra={"goal": args.goal},
    )
    return study.run_study(args, spec)


def cli(argv=None) -> int:
    return study.cli(main, argv)


if __name__ == "__main__":
    sys.exit(cli())
