"""The paper's hovership study (section 5.1): LSS, then TL-SS and SAC-PA.

Its presets, task settings and envs, as a ``StudySpec``; ``python -m
experiments.hovership`` is its command line."""

from __future__ import annotations

import dataclasses

from envs.hovership import Hovership
from safevf_jax import (
    SMOKE_STEPS,
    EvalSettings,
    GroundTruth,
    RunSettings,
    StudyConfig,
    StudyEnvs,
    StudySpec,
    Target,
    TrainConfig,
    setting,
)
from safevf_jax.truth import hovership as hovership_truth

ENV_NAME = "hovership"


@dataclasses.dataclass(frozen=True)
class HovershipTask:
    goal: float = setting(1.3, "task goal height: reward 50 within ± 0.01, where the episode ends")
    lss_fixed_start: bool = setting(
        False, "LSS episodes start at h = 1.8 (the original code), not at random heights in [0, 2]"
    )
    task_start: str = setting(
        "fixed",
        "where TL-SS's and SAC-PA's training episodes start: fixed (h = 1.8) or kernel "
        "(uniform over the brute-force viability kernel); tests always start at 1.8, and "
        "tlss.viable_start screens TL-SS's starts by its supervisor on top",
    )

    def validate(self) -> None:
        if not 0.0 < self.goal < 2.0:
            raise ValueError(f"--goal {self.goal!r}: must be a height in (0, 2)")
        if self.task_start not in TASK_STARTS:
            raise ValueError(f"--task-start {self.task_start!r}: allowed {', '.join(TASK_STARTS)}")


TASK_STARTS = ("fixed", "kernel")


# The original code's hovership LSS settings, but for four changes that reach
# the accuracy targets at the same 5,000 steps (docs/method-choices.md): lr
# 3e-3, polyak 0.99, the "bonus" penalty criterion and 2 gradient steps per env
# step; the study also starts LSS episodes at random heights.
LSS = TrainConfig.of(
    total_steps=5_000, start_steps=10_000, update_after=1_000, update_every=50,
    updates_per_step=2, pi_update_every=2, batch_size=100, lr=3e-3, polyak=0.99, alpha=1.5,
    gamma=1.0, penalty_init=10.0, penalty_criterion="bonus", penalty_lr=1.0, max_ep_len=1_000,
    buffer_size=250_000,
)  # fmt: skip
# Section 5.1's task: γ 0.8, p₀ 50 and the original code's batch, lr and update
# schedule, with the changes that tuning on seeds of their own gave each arm
# (docs/method-choices.md). Both: 1,000 random steps, polyak 0.98, α 0.05 and
# an lr that decays to 0, so that a policy that has found the 0.02-wide band
# stays in it.
TASK = TrainConfig.of(
    total_steps=5_000, start_steps=1_000, update_after=1_000, update_every=50,
    updates_per_step=2, pi_update_every=2, batch_size=100, lr=1e-3, lr_decay=True,
    polyak=0.98, alpha=0.05, gamma=0.8, penalty_init=50.0, penalty_lr=1.0, max_ep_len=1_000,
    buffer_size=250_000,
)  # fmt: skip
# TL-SS: the supervisor's filter, episodes from random heights that the
# supervisor calls viable (as the original code's TL-SS), and 1 gradient step
# per env step, as good as 2 on the tuning seeds and half the cost.
TLSS = TASK.replace(safety_filter=True, viable_start=True, updates_per_step=1)
# SAC-PA: training episodes of 100 steps, the test episode's length, which
# brought 4 of the 8 tuning seeds to the goal against 1 at 1,000 steps.
SACPA = TASK.replace(max_ep_len=100)

PAPER = StudyConfig(
    env=ENV_NAME,
    preset="paper",
    lss=LSS,
    tlss=TLSS,
    sacpa=SACPA,
    task=HovershipTask(),
    eval=EvalSettings(eval_every=500, eval_steps=1_000, test_len=100),
    run=RunSettings(seeds=50),
    # lss_check's 8 seeds (base seed 0), the task phases' 8 (100), the 50 of base seed 1
    # (docs/method-choices.md, "Choices").
    tuned_on=(0, 1, 100),
)


# Every phase and every output in about a minute on 2 cores: a check, not a result.
SMOKE = PAPER.derived(
    "smoke",
    lss=SMOKE_STEPS | {"hidden": (64, 64)},
    task_phases=SMOKE_STEPS | {"hidden": (64, 64), "start_steps": 300},
    eval=EvalSettings(eval_every=250, eval_steps=200, test_len=100),
    run=RunSettings(seeds=4),
)


def make_envs(config: StudyConfig) -> StudyEnvs:
    task = dict(goal_height=config.task.goal, goal_reward=50.0, end_at_goal=True)
    test = Hovership(**task)
    # TL-SS's candidate starts, which its supervisor screens, come from the
    # same range as SAC-PA's starts when both start in the kernel.
    if config.task.task_start == "kernel":
        train = Hovership(random_start=True, start_range=hovership_truth.kernel_range(), **task)
        start = train
    else:
        train, start = test, Hovership(random_start=True, **task)
    return StudyEnvs(
        safety=Hovership(random_start=not config.task.lss_fixed_start),
        lss_eval=Hovership(),
        task=train,
        start=start,
        test=test,
    )


def ground_truth(config: StudyConfig) -> GroundTruth:
    """vibly's brute-force Q_V on its grid, the same for every config."""
    return hovership_truth.ground_truth()


# Table 5.3 as printed, and the original PyTorch code at its published
# settings, measured for 2 seeds on a 2-core machine like this one.
REFERENCE = {
    "paper_table": "Table 5.3",
    "paper": {
        "tlss/failure_rate": "0.0000 ± 0.0000",
        "sacpa/failure_rate": "0.0008 ± 0.0001",
        "lss/empty_set_rate": "0.0028 ± 0.0530",
        "lss/misjudgment_rate": "0.0000 ± 0.0000",
    },
    "original_code": {"sacpa/failure_rate_per_episode": "0.83 (2 seeds)"},
}

# The targets docs/results.md judges a run on, "Hovership, 50 seeds".
TARGETS = (
    Target("tlss", "failures", 0),
    Target("lss", "false_safe", 0.005),
    Target("lss", "empty_set_rate", 0.001),
    Target("lss", "misjudgment_rate", 0.0),
    Target("lss", "misclassified", 0.02),
)

SPEC = StudySpec(
    targets=TARGETS,
    env_name=ENV_NAME,
    description="Hovership study: LSS, then TL-SS and SAC-PA, all seeds at once.",
    presets={"paper": PAPER, "smoke": SMOKE},
    task_cls=HovershipTask,
    make_envs=make_envs,
    reward_title=lambda config: f"hovership, goal h = {config.task.goal}",
    ground_truth=ground_truth,
    task_has_goal=True,
    reference=REFERENCE,
)
