"""The cart-pole study on Brax's MJX physics: Brax's ``inverted_pendulum``.

Its presets, task settings and envs, as a ``StudySpec``; ``python -m
experiments.pendulum`` is its command line."""

from __future__ import annotations

import dataclasses

import numpy as np

from envs.pendulum import RAIL, THETA_LIMIT, SafePendulum
from envs.safe_env import BACKENDS
from safevf_jax import (
    BRACKET_STATES,
    SMOKE_STEPS,
    EvalSettings,
    RunSettings,
    StudyConfig,
    StudyEnvs,
    StudySpec,
    Target,
    TrainConfig,
    sample_ground_truth,
    setting,
    study_bracket,
    supervisor_slices,
    validate_bracket_states,
    validate_truth_settings,
)
from safevf_jax.truth import pendulum as pendulum_truth

ENV_NAME = "pendulum"


@dataclasses.dataclass(frozen=True)
class PendulumTask:
    goal: float = setting(
        0.4, f"task target cart position x (eq. 5.2's reward peaks there), in (0, {RAIL - 0.5:g}]"
    )
    backend: str = setting("mjx", f"Brax physics pipeline: {', '.join(BACKENDS)}")
    truth_points: int = setting(
        pendulum_truth.TRUTH_POINTS,
        "grid points per axis of the Hamilton-Jacobi ground truth for Q̂_V (0: none; with "
        "the mjx backend only, whose model it solves)",
    )
    truth_horizon: float = setting(
        pendulum_truth.TRUTH_HORIZON, "seconds the ground truth's avoid problem is solved for"
    )
    bracket_states: int = setting(
        BRACKET_STATES, "states per stratum of Q̂_V's certified bracket (0: none)"
    )

    def validate(self) -> None:
        if not 0.0 < self.goal <= RAIL - 0.5:
            raise ValueError(
                f"--goal {self.goal!r}: must be in (0, {RAIL - 0.5:g}], so that the reward "
                "ends on the rail"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend {self.backend!r}: allowed {', '.join(BACKENDS)}")
        validate_truth_settings(self.truth_points, self.truth_horizon)
        validate_bracket_states(self.bracket_states)


PAPER = StudyConfig(
    env=ENV_NAME,
    preset="paper",
    lss=TrainConfig.of(
        total_steps=30_000, start_steps=10_000, update_after=1_000, update_every=50,
        batch_size=100, hidden=(64, 64), lr=1e-3, alpha=1.0, gamma=1.0, penalty_init=30.0,
        penalty_lr=1.0, max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
    tlss=TrainConfig.of(
        total_steps=10_000, start_steps=0, update_after=0, update_every=50, batch_size=100,
        hidden=(64, 64), lr=1e-3, alpha=1.0, gamma=0.99, penalty_init=50.0, penalty_lr=1.0,
        max_ep_len=1_000, buffer_size=500_000, safety_filter=True, action_grid_size=161,
    ),
    sacpa=TrainConfig.of(
        total_steps=10_000, start_steps=2_000, update_after=1_000, update_every=50,
        batch_size=100, hidden=(64, 64), lr=1e-3, alpha=1.0, gamma=0.99, penalty_init=50.0,
        penalty_lr=1.0, max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
    task=PendulumTask(),
    eval=EvalSettings(eval_every=1_000, eval_steps=1_000, test_len=500),
    run=RunSettings(seeds=10),
    # Base seed 0: every row of docs/method-choices.md's "Brax pendulum:
    # settings"; base seed 1: the supervisors' tuning runs there.
    tuned_on=(0, 1),
)  # fmt: skip


# Every phase and every output in about a minute on 2 cores: a check, not a result.
SMOKE = PAPER.derived(
    "smoke",
    lss=SMOKE_STEPS | {"start_steps": 500},
    tlss=SMOKE_STEPS | {"update_after": 0},
    sacpa=SMOKE_STEPS | {"start_steps": 300},
    eval=EvalSettings(eval_every=500, eval_steps=200, test_len=100),
    run=RunSettings(seeds=4),
    task=PendulumTask(truth_points=11, truth_horizon=2.0, bracket_states=8),
)


def has_truth(config: StudyConfig) -> bool:
    """Whether the study scores Q̂_V: the kernel is of the MJX model, whose
    closed form the other pipelines' physics is not."""
    return config.task.truth_points > 0 and config.task.backend == "mjx"


def ground_truth(config: StudyConfig):
    """Q_V on the fixed sample of pairs of ``sample_ground_truth``, at the
    study's grid; None without a ground truth (``has_truth``)."""
    if not has_truth(config):
        return None
    task = config.task
    return sample_ground_truth(pendulum_truth.truth(), task.truth_points, task.truth_horizon)


def bracket_sample(config: StudyConfig):
    """The certified bracket's fixed sample for the study's kernel; None
    without a ground truth or with ``--bracket-states 0``."""
    if not has_truth(config):
        return None
    return study_bracket(pendulum_truth.truth(), config.task)


# Slices of the state space for viable_set_slices.png: (θ, θ̇) grids at rest
# (ẋ = 0) at these cart positions.
SLICE_X = (0.0, 0.4)
SLICE_THETA = np.linspace(-1.0, 1.0, 51, dtype=np.float32)
SLICE_THETA_DOT = np.linspace(-4.0, 4.0, 51, dtype=np.float32)


def lss_slices(critic, config: StudyConfig) -> dict:
    """Every seed's Q̂_V on the (θ, θ̇) slices, and the ground truth's S_V on
    them when the study has one, for metrics.npz."""
    env = SafePendulum(config.task.backend)
    task_truth = pendulum_truth.truth()
    kernel = None
    if has_truth(config):
        kernel = task_truth.kernel(config.task.truth_points, config.task.truth_horizon)
    axes = (SLICE_X, SLICE_THETA, SLICE_THETA_DOT)
    return supervisor_slices(
        critic, config.lss, env, task_truth, axes, theta_limit=THETA_LIMIT, kernel=kernel
    )


def make_envs(config: StudyConfig) -> StudyEnvs:
    backend = config.task.backend
    task = SafePendulum(backend, goal=config.task.goal)
    return StudyEnvs(
        safety=SafePendulum(backend, random_start=True),
        lss_eval=SafePendulum(backend),
        task=task,
        start=task,
    )


# The targets docs/results.md judges a run on, "Brax pendulum, 10 held-out seeds".
TARGETS = (
    Target("tlss", "failures", 0),
    Target("lss", "empty_set_rate", 0.02),
    Target("lss", "misjudgment_rate", 0.001),
)

SPEC = StudySpec(
    targets=TARGETS,
    env_name=ENV_NAME,
    description="Brax inverted-pendulum study: LSS, then TL-SS and SAC-PA, all seeds at once.",
    presets={"paper": PAPER, "smoke": SMOKE},
    task_cls=PendulumTask,
    make_envs=make_envs,
    reward_title=lambda config: f"Brax pendulum, move to x = {config.task.goal:g} with the pole up",
    lss_arrays=lss_slices,
    ground_truth=ground_truth,
    bracket=bracket_sample,
)
