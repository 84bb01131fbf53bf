"""Brax's hopper: the method on a robot with three actuators.

Its presets, task settings and envs, as a ``StudySpec``; ``python -m
experiments.hopper`` is its command line."""

from __future__ import annotations

import dataclasses

from envs.hopper import SafeHopper
from envs.safe_env import BACKENDS
from safevf_jax import (
    SAFETY_BELLMAN,
    SMOKE_STEPS,
    EvalSettings,
    RunSettings,
    StudyConfig,
    StudyEnvs,
    StudySpec,
    TrainConfig,
    setting,
)

ENV_NAME = "hopper"


@dataclasses.dataclass(frozen=True)
class HopperTask:
    # docs/method-choices.md, "Hopper: settings": generalized falls as MuJoCo's
    # own model (MJX) does, in a fraction of its step time; spring and
    # positional, faster still, keep the hopper up four times as long.
    backend: str = setting("generalized", f"Brax physics pipeline: {', '.join(BACKENDS)}")

    def validate(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend {self.backend!r}: allowed {', '.join(BACKENDS)}")


LSS = TrainConfig.of(
    total_steps=100_000, start_steps=10_000, update_after=1_000, update_every=50,
    batch_size=100, hidden=(256, 256), lr=1e-3, alpha=1.0, gamma=1.0, penalty_init=30.0,
    penalty_lr=1.0, max_ep_len=1_000, buffer_size=500_000,
)  # fmt: skip
# Both arms alike: the same warm-up of random actions (filtered for TL-SS),
# the same learner, episodes and temperature.
TASK = TrainConfig.of(
    total_steps=50_000, start_steps=2_000, update_after=1_000, update_every=50,
    batch_size=100, hidden=(256, 256), lr=1e-3, alpha=0.1, gamma=0.99, penalty_init=50.0,
    penalty_lr=1.0, max_ep_len=1_000, buffer_size=500_000,
)  # fmt: skip

FULL = StudyConfig(
    env=ENV_NAME,
    preset="full",
    lss=LSS,
    tlss=TASK.replace(safety_filter=True),
    sacpa=TASK,
    task=HopperTask(),
    eval=EvalSettings(eval_every=5_000, eval_steps=1_000, test_len=1_000),
    run=RunSettings(seeds=10),
)


# A first look in minutes: shorter phases and (64, 64) networks.
QUICK = FULL.derived(
    "quick",
    lss=dict(total_steps=30_000, start_steps=5_000, hidden=(64, 64)),
    task_phases=dict(total_steps=15_000, hidden=(64, 64)),
    eval=EvalSettings(eval_every=2_500, eval_steps=500, test_len=500),
)
# Every phase and every output in about a minute on 2 cores: a check, not a result.
SMOKE = QUICK.derived(
    "smoke",
    lss=SMOKE_STEPS | {"start_steps": 500},
    task_phases=SMOKE_STEPS | {"start_steps": 200},
    eval=EvalSettings(eval_every=500, eval_steps=100, test_len=100),
    run=RunSettings(seeds=2),
)


# The safety Bellman supervisor with the cart-pole's tuned settings, and TL-SS
# behind a margin of 0.1 (in failure_margin's units) with the supervisor's actor
# as its fallback: chosen on the quick preset's base seed 1 (docs/method-choices.md,
# "The shield beyond one actuator").
SHIELD = FULL.replace(
    preset="shield",
    lss=LSS.replace(**SAFETY_BELLMAN),
    tlss=FULL.tlss.replace(safety_margin=0.1, filter_fallback="supervisor_actor"),
    tuned_on=(1,),
)


def make_envs(config: StudyConfig) -> StudyEnvs:
    backend = config.task.backend
    task = SafeHopper(backend, task_reward=True)
    safety = SafeHopper(backend, random_start=True)
    return StudyEnvs(
        safety=safety,
        lss_eval=SafeHopper(backend),
        task=task,
        start=task,
        lss_eval_extra={"spread": safety},
    )


SPEC = StudySpec(
    env_name=ENV_NAME,
    description="Brax hopper study: LSS, then TL-SS and SAC-PA, all seeds at once.",
    presets={"full": FULL, "quick": QUICK, "shield": SHIELD, "smoke": SMOKE},
    task_cls=HopperTask,
    make_envs=make_envs,
    reward_title=lambda config: "Brax hopper, forward speed",
)
