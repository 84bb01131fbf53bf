"""The point mass with two thrusters: a study in two action dimensions, scored exactly.

Its presets, task settings and envs, as a ``StudySpec``; ``python -m
experiments.pointmass`` is its command line."""

from __future__ import annotations

import dataclasses

from envs.pointmass import PointMass
from safevf_jax import (
    SAFETY_BELLMAN,
    SMOKE_STEPS,
    EvalSettings,
    GroundTruth,
    RunSettings,
    StudyConfig,
    StudyEnvs,
    StudySpec,
    TrainConfig,
    setting,
)
from safevf_jax.truth import pointmass as pointmass_truth

ENV_NAME = "pointmass"


@dataclasses.dataclass(frozen=True)
class PointMassTask:
    goal: float = setting(
        0.8, "the task's goal sits at (goal, goal), reward exp(-|p - goal|² / 0.1); in (0, 1)"
    )

    reward_width: float = setting(
        0.1, "w of the task reward exp(-|p - goal|² / w): how far from the goal it still pays; > 0"
    )

    def validate(self) -> None:
        if not 0.0 < self.goal < 1.0:
            raise ValueError(f"--goal {self.goal!r}: must be in (0, 1), inside the box")
        if not self.reward_width > 0.0:
            raise ValueError(f"--reward-width {self.reward_width!r}: must be > 0")


# 60,000 steps: on the tuning seeds (base seed 1) misclassified fell from 0.074 at 30,000
# to 0.058, while false-safe rose from 0.008 to 0.014 (docs/method-choices.md).
LSS = TrainConfig.of(
    total_steps=60_000, start_steps=5_000, update_after=1_000, update_every=50, batch_size=100,
    hidden=(64, 64), lr=1e-3, alpha=1.0, gamma=1.0, penalty_init=30.0, penalty_lr=1.0,
    max_ep_len=200, buffer_size=100_000,
)  # fmt: skip
# Both arms alike: the same warm-up of random actions (filtered for TL-SS),
# the same learner and the same episodes.
TASK = TrainConfig.of(
    total_steps=10_000, start_steps=1_000, update_after=1_000, update_every=50, batch_size=100,
    hidden=(64, 64), lr=1e-3, alpha=0.1, gamma=0.99, penalty_init=50.0, penalty_lr=1.0,
    max_ep_len=200, buffer_size=100_000,
)  # fmt: skip

DEFAULT = StudyConfig(
    env=ENV_NAME,
    preset="default",
    lss=LSS,
    tlss=TASK.replace(safety_filter=True),
    sacpa=TASK,
    task=PointMassTask(),
    eval=EvalSettings(eval_every=1_000, eval_steps=1_000, test_len=200),
    run=RunSettings(seeds=10),
    tuned_on=(1,),
)


# The safety Bellman supervisor with the cart-pole's tuned settings, and TL-SS
# behind a margin with the supervisor's actor as its fallback, on a task SAC-PA
# learns: each chosen on base seed 1 (docs/method-choices.md, "The shield beyond
# one actuator").
SHIELD = DEFAULT.replace(
    preset="shield",
    lss=LSS.replace(**SAFETY_BELLMAN),
    tlss=DEFAULT.tlss.replace(safety_margin=0.02, filter_fallback="supervisor_actor"),
    task=PointMassTask(reward_width=1.0),
)


# Every phase and every output in about a minute on 2 cores: a check, not a result.
SMOKE = DEFAULT.derived(
    "smoke",
    lss=SMOKE_STEPS | {"start_steps": 500},
    task_phases=SMOKE_STEPS | {"start_steps": 200},
    eval=EvalSettings(eval_every=500, eval_steps=200, test_len=100),
    run=RunSettings(seeds=4),
)


def ground_truth(config: StudyConfig) -> GroundTruth:
    """The exact Q_V on the fixed sample, the same for every config."""
    return pointmass_truth.ground_truth()


def make_envs(config: StudyConfig) -> StudyEnvs:
    goal = (config.task.goal, config.task.goal)
    task = PointMass(
        start_width=0.0, start_speed=0.0, goal=goal, reward_width=config.task.reward_width
    )
    safety = PointMass()
    return StudyEnvs(
        safety=safety,
        lss_eval=PointMass(start_width=0.0, start_speed=0.0),
        task=task,
        start=task,
        lss_eval_extra={"spread": safety},
    )


SPEC = StudySpec(
    env_name=ENV_NAME,
    description="Point mass with two thrusters: LSS, then TL-SS and SAC-PA, scored exactly.",
    presets={"default": DEFAULT, "shield": SHIELD, "smoke": SMOKE},
    task_cls=PointMassTask,
    make_envs=make_envs,
    reward_title=lambda config: (
        f"point mass, goal ({config.task.goal}, {config.task.goal}), "
        f"width {config.task.reward_width}"
    ),
    ground_truth=ground_truth,
)
