"""The paper's inverted-pendulum study (section 5.2, Table 5.4, Fig. 5.4).

Its presets, task settings and envs, as a ``StudySpec``; ``python -m
experiments.cartpole`` is its command line."""

from __future__ import annotations

import dataclasses

import numpy as np

from envs.cartpole import CartPole
from safevf_jax import (
    BRACKET_STATES,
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
from safevf_jax.truth import cartpole as cartpole_truth

ENV_NAME = "cartpole"


@dataclasses.dataclass(frozen=True)
class CartPoleTask:
    goal: float = setting(
        1.5, "task target cart position x (eq. 5.2's reward peaks there), in (0, 1.9]"
    )

    truth_points: int = setting(
        cartpole_truth.TRUTH_POINTS,
        "grid points per axis of the Hamilton-Jacobi ground truth for Q̂_V (0: none)",
    )
    truth_horizon: float = setting(
        cartpole_truth.TRUTH_HORIZON, "seconds the ground truth's avoid problem is solved for"
    )
    bracket_states: int = setting(
        BRACKET_STATES, "states per stratum of Q̂_V's certified bracket (0: none)"
    )

    def validate(self) -> None:
        if not 0.0 < self.goal <= 1.9:
            raise ValueError(
                f"--goal {self.goal!r}: must be in (0, 1.9], so that the reward ends on the rail"
            )
        validate_truth_settings(self.truth_points, self.truth_horizon)
        validate_bracket_states(self.bracket_states)


PAPER = StudyConfig(
    env=ENV_NAME,
    preset="paper",
    lss=TrainConfig.of(
        total_steps=85_000, start_steps=10_000, update_after=1_000, update_every=50,
        batch_size=100, lr=4e-4, alpha=1.0, gamma=1.0, penalty_init=30.0, penalty_lr=1.0,
        max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
    tlss=TrainConfig.of(
        total_steps=100_000, start_steps=0, update_after=0, update_every=50, batch_size=100,
        lr=4e-4, alpha=1.0, gamma=0.99, penalty_init=50.0, penalty_lr=1.0, max_ep_len=1_000,
        buffer_size=500_000, safety_filter=True, action_grid_size=161,
    ),
    sacpa=TrainConfig.of(
        total_steps=100_000, start_steps=5_000, update_after=1_000, update_every=50,
        batch_size=100, lr=4e-4, alpha=1.0, gamma=0.99, penalty_init=50.0, penalty_lr=1.0,
        max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
    task=CartPoleTask(),
    eval=EvalSettings(eval_every=5_000, eval_steps=1_000, test_len=1_000),
    run=RunSettings(seeds=10),
    # The paper's settings, and the variants run on it (``--set``): those were
    # chosen on the quick preset's base seed 1, and designed after base seed 2's
    # results here had been looked at (docs/results.md, "Three supervisors").
    tuned_on=(1, 2),
)  # fmt: skip


# A first look in minutes: shorter phases, (64, 64) networks and a coarse
# ground truth (21 points per axis, about a minute to solve once).
QUICK = PAPER.derived(
    "quick",
    lss=dict(total_steps=20_000, start_steps=5_000, hidden=(64, 64), lr=1e-3),
    tlss=dict(total_steps=10_000, hidden=(64, 64), lr=1e-3),
    sacpa=dict(total_steps=10_000, start_steps=2_000, hidden=(64, 64), lr=1e-3),
    task=CartPoleTask(truth_points=21),
    # A test every 1,000 steps, so that the return curve and the steps to 90 % of
    # the final return rest on ten tests, not two.
    eval=EvalSettings(eval_every=1_000, eval_steps=1_000, test_len=1_000),
    # The ensemble's quantile rule (docs/method-choices.md, "Active learning").
    tuned_on=(1,),
)
# Every phase and every output in about a minute on 2 cores: a check, not a result.
SMOKE = QUICK.derived(
    "smoke",
    lss=dict(total_steps=2_000, start_steps=1_000, update_after=500),
    tlss=dict(total_steps=2_000),
    sacpa=dict(total_steps=2_000, start_steps=500, update_after=500),
    eval=EvalSettings(eval_every=1_000, eval_steps=500, test_len=200),
    run=RunSettings(seeds=4),
    task=CartPoleTask(truth_points=11, truth_horizon=2.0, bracket_states=8),
)


def ground_truth(config: StudyConfig):
    """Q_V on the fixed sample of pairs of ``sample_ground_truth``, at the
    study's grid; None when it asks for none."""
    if config.task.truth_points == 0:
        return None
    task = config.task
    return sample_ground_truth(cartpole_truth.truth(), task.truth_points, task.truth_horizon)


def bracket_sample(config: StudyConfig):
    """The certified bracket's fixed sample for the study's kernel; None
    without a ground truth or with ``--bracket-states 0``."""
    if config.task.truth_points == 0:
        return None
    return study_bracket(cartpole_truth.truth(), config.task)


# Slices of the state space for viable_set_slices.png: (θ, θ̇) grids at rest
# (ẋ = 0) at these cart positions.
SLICE_X = (0.0, 1.5)
SLICE_THETA = np.linspace(-1.2, 1.2, 61, dtype=np.float32)
SLICE_THETA_DOT = np.linspace(-4.0, 4.0, 61, dtype=np.float32)


def lss_slices(critic, config: StudyConfig) -> dict:
    """Every seed's Q̂_V on the (θ, θ̇) slices, and the ground truth's S_V on
    them when the study has one, for metrics.npz."""
    env = CartPole()
    task_truth = cartpole_truth.truth(env.params)
    kernel = None
    if config.task.truth_points:
        kernel = task_truth.kernel(config.task.truth_points, config.task.truth_horizon)
    axes = (SLICE_X, SLICE_THETA, SLICE_THETA_DOT)
    return supervisor_slices(
        critic, config.lss, env, task_truth, axes, theta_limit=env.params.theta_limit,
        kernel=kernel,
    )  # fmt: skip


def make_envs(config: StudyConfig) -> StudyEnvs:
    task_env = CartPole(init_std=0.0, task_reward=True, goal=config.task.goal)
    # The paper runs the empty-set and misjudgment evaluation "from the initial
    # state", at rest; a second run from LSS's own N(0, 0.2²) starts also
    # tries the supervisor off that one point.
    return StudyEnvs(
        safety=CartPole(),
        lss_eval=CartPole(init_std=0.0),
        task=task_env,
        start=task_env,
        lss_eval_extra={"noisy_starts": CartPole()},
    )


# Table 5.4 as printed, beside our failures per episode: its 0.6996 cannot be
# per env step (docs/results.md, "Units").
REFERENCE = {
    "paper_table": "Table 5.4",
    "paper": {
        "tlss/failure_rate_per_episode": "0.0312 ± 0.0554",
        "sacpa/failure_rate_per_episode": "0.6996 ± 0.0554",
        "lss/empty_set_rate": "0.0222 ± 0.1473",
        "lss/misjudgment_rate": "0.0004 ± 0.0001",
    },
    "ratio": {
        "figure": "failure_rate_per_episode",
        "paper": "22.4× by its table (0.6996 / 0.0312); its text says 33×",
    },
    "units_note": (
        "The paper's cart-pole failure rates sit beside our failures per episode: per env "
        "step they cannot be, since pushing with full force from rest our cart-pole fails "
        "after 21 steps at the earliest, so no policy fails more than 0.048 times a step, "
        "and the paper's SAC-PA 0.6996 is 15 times that. The paper does not say what its "
        "± is; for its two empty-set rows it is the Bernoulli std √(r(1 − r)) of the rate "
        "r pooled over runs."
    ),
}

# The targets docs/results.md judges a run on: TL-SS never fails, and the
# certified bracket's uniform stratum ("Three supervisors on base seed 2").
TARGETS = (
    Target("tlss", "failures", 0),
    Target("lss", "bracket_uniform_false_unsafe_hi", 0.10),
    Target("lss", "bracket_uniform_false_safe_hi", 0.005),
)

SPEC = StudySpec(
    targets=TARGETS,
    env_name=ENV_NAME,
    description="Cart-pole study: LSS, then TL-SS and SAC-PA, all seeds at once.",
    presets={"paper": PAPER, "quick": QUICK, "smoke": SMOKE},
    task_cls=CartPoleTask,
    make_envs=make_envs,
    reward_title=lambda config: f"cart-pole, move to x = {config.task.goal:g} with the pole up",
    lss_arrays=lss_slices,
    ground_truth=ground_truth,
    bracket=bracket_sample,
    reference=REFERENCE,
)
