"""The paper's inverted-pendulum study (section 5.2, Table 5.4, Fig. 5.4).

    python -m experiments.cartpole --seeds 10 [--preset paper|quick]

LSS on the cart-pole with r = 0, then TL-SS and SAC-PA on the task of eq. 5.2:
move from rest at x = 0 to x = 1.5 with the pole up. There is no ground-truth
Q_V for the cart-pole, so the Q̂_V error fields are absent.
"""

from __future__ import annotations

import dataclasses
import sys

from envs.cartpole import CartPole
from experiments import study
from experiments.study import UsageError
from safevf_jax.config import TrainConfig

ENV_NAME = "cartpole"

# The original code's settings (issue "Cart-pole study").
PAPER = {
    "lss": TrainConfig(
        total_steps=85_000, start_steps=10_000, update_after=1_000, update_every=50,
        batch_size=100, lr=4e-4, alpha=1.0, gamma=1.0, penalty_init=30.0, penalty_lr=1.0,
        max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
    "tlss": TrainConfig(
        total_steps=100_000, start_steps=0, update_after=0, update_every=50, batch_size=100,
        lr=4e-4, alpha=1.0, gamma=0.99, penalty_init=50.0, penalty_lr=1.0, max_ep_len=1_000,
        buffer_size=500_000, safety_filter=True, action_grid_size=161,
    ),
    "sacpa": TrainConfig(
        total_steps=100_000, start_steps=5_000, update_after=1_000, update_every=50,
        batch_size=100, lr=4e-4, alpha=1.0, gamma=0.99, penalty_init=50.0, penalty_lr=1.0,
        max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
}  # fmt: skip

# A first look in minutes: shorter phases and (64, 64) networks.
QUICK = {
    "lss": dataclasses.replace(PAPER["lss"], total_steps=20_000, start_steps=5_000,
                               hidden=(64, 64), lr=1e-3),
    "tlss": dataclasses.replace(PAPER["tlss"], total_steps=10_000, hidden=(64, 64), lr=1e-3),
    "sacpa": dataclasses.replace(PAPER["sacpa"], total_steps=10_000, start_steps=2_000,
                                 hidden=(64, 64), lr=1e-3),
}  # fmt: skip

PRESETS = {"paper": PAPER, "quick": QUICK}


def describe_presets() -> str:
    keys = (
        "total_steps",
        "start_steps",
        "update_after",
        "hidden",
        "lr",
        "alpha",
        "gamma",
        "penalty_init",
    )
    lines = ["presets:"]
    for name, preset in PRESETS.items():
        for phase, cfg in preset.items():
            lines.append(f"  {name}/{phase}: " + ", ".join(f"{k}={getattr(cfg, k)}" for k in keys))
    return "\n".join(lines)


def parse_args(argv):
    p = study.Parser(
        prog="python -m experiments.cartpole",
        description="Cart-pole study: LSS, then TL-SS and SAC-PA, all seeds at once.",
        epilog=describe_presets(),
        formatter_class=study.HelpFormatter,
    )
    study.add_common_args(p, seeds=10, eval_every=5_000, eval_steps=1_000, test_len=1_000)
    p.add_argument(
        "--preset",
        default="paper",
        help=f"one of {', '.join(PRESETS)}; their settings are listed below",
    )
    args = p.parse_args(argv)
    study.check_common_args(args)
    if args.preset not in PRESETS:
        raise UsageError(f"--preset {args.preset!r}: allowed {', '.join(PRESETS)}")
    return args


def main(argv=None) -> int:
    args = study.resumed_args(parse_args(argv), ENV_NAME)
    preset = PRESETS[args.preset]
    try:
        cfgs = {
            k: dataclasses.replace(v, compute_dtype=args.compute_dtype).validate()
            for k, v in preset.items()
        }
    except ValueError as err:
        raise UsageError(str(err)) from err
    task_env = CartPole(init_std=0.0, task_reward=True)
    spec = study.StudySpec(
        env_name=ENV_NAME,
        lss_cfg=cfgs["lss"],
        tlss_cfg=cfgs["tlss"],
        sacpa_cfg=cfgs["sacpa"],
        safety_env=CartPole(),
        task_env=task_env,
        start_env=task_env,
        reward_title="cart-pole, move to x = 1.5 with the pole up",
        extra={"preset": args.preset},
    )
    return study.run_study(args, spec)


def cli(argv=None) -> int:
    return study.cli(main, argv)


if __name__ == "__main__":
    sys.exit(cli())
