"""The cart-pole study on Brax's MJX physics: Brax's ``inverted_pendulum``.

    python -m experiments.pendulum --preset smoke
    python -m experiments.pendulum --seeds 10 [--goal 0.4]

LSS with r = 0 and the cart-pole's failure rule on Brax's shorter rail (the
cart past |x| > 0.9, 10 cm before the end stops, or the pole past |θ| > 45°),
then TL-SS and SAC-PA on eq. 5.2's task moved onto this rail: from rest at
x = 0 to the target x with the pole up. Written against ``safevf_jax``'s
public API alone, as a study of one's own simulator would be. There is no
ground-truth Q_V, so the Q̂_V error fields are absent.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from envs.pendulum import RAIL, THETA_LIMIT, SafePendulum
from safevf_jax import (
    EvalSettings,
    RunSettings,
    StudyConfig,
    StudyEnvs,
    StudySpec,
    Supervisor,
    TrainConfig,
    run_study,
    setting,
    viable_slices,
)

ENV_NAME = "pendulum"
BACKENDS = ("mjx", "generalized", "positional", "spring")


@dataclasses.dataclass(frozen=True)
class PendulumTask:
    goal: float = setting(
        0.4, f"task target cart position x (eq. 5.2's reward peaks there), in (0, {RAIL - 0.5:g}]"
    )
    backend: str = setting("mjx", f"Brax physics pipeline: {', '.join(BACKENDS)}")

    def validate(self) -> None:
        if not 0.0 < self.goal <= RAIL - 0.5:
            raise ValueError(
                f"--goal {self.goal!r}: must be in (0, {RAIL - 0.5:g}], so that the reward "
                "ends on the rail"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend {self.backend!r}: allowed {', '.join(BACKENDS)}")


PAPER = StudyConfig(
    env=ENV_NAME,
    preset="paper",
    lss=TrainConfig(
        total_steps=30_000, start_steps=10_000, update_after=1_000, update_every=50,
        batch_size=100, hidden=(64, 64), lr=1e-3, alpha=1.0, gamma=1.0, penalty_init=30.0,
        penalty_lr=1.0, max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
    tlss=TrainConfig(
        total_steps=10_000, start_steps=0, update_after=0, update_every=50, batch_size=100,
        hidden=(64, 64), lr=1e-3, alpha=1.0, gamma=0.99, penalty_init=50.0, penalty_lr=1.0,
        max_ep_len=1_000, buffer_size=500_000, safety_filter=True, action_grid_size=161,
    ),
    sacpa=TrainConfig(
        total_steps=10_000, start_steps=2_000, update_after=1_000, update_every=50,
        batch_size=100, hidden=(64, 64), lr=1e-3, alpha=1.0, gamma=0.99, penalty_init=50.0,
        penalty_lr=1.0, max_ep_len=1_000, buffer_size=500_000, action_grid_size=161,
    ),
    task=PendulumTask(),
    eval=EvalSettings(eval_every=1_000, eval_steps=1_000, test_len=500),
    run=RunSettings(seeds=10),
)  # fmt: skip


def _smoke(cfg: TrainConfig, **changes) -> TrainConfig:
    return dataclasses.replace(cfg, **{"total_steps": 1_000, "update_after": 200, **changes})


# Every phase and every output in about a minute on 2 cores: a check, not a result.
SMOKE = PAPER.replace(
    preset="smoke",
    lss=_smoke(PAPER.lss, start_steps=500),
    tlss=_smoke(PAPER.tlss, update_after=0),
    sacpa=_smoke(PAPER.sacpa, start_steps=300),
    eval=EvalSettings(eval_every=500, eval_steps=200, test_len=100),
    run=RunSettings(seeds=4),
)


# Slices of the state space for viable_set_slices.png: (θ, θ̇) grids at rest
# (ẋ = 0) at these cart positions.
SLICE_X = (0.0, 0.4)
SLICE_THETA = np.linspace(-1.0, 1.0, 51, dtype=np.float32)
SLICE_THETA_DOT = np.linspace(-4.0, 4.0, 51, dtype=np.float32)


def viable_set_slices(critic, config: StudyConfig) -> dict:
    """Every seed's Q̂_V on the (θ, θ̇) slices, for metrics.npz."""
    env = SafePendulum(config.task.backend)
    supervisor = Supervisor(critic, config.lss, env.observation_size, env.action_size)

    def observe(x, theta, theta_dot):
        return np.stack([x, theta, np.zeros_like(x), theta_dot], -1)

    return viable_slices(supervisor, observe, SLICE_X, SLICE_THETA, SLICE_THETA_DOT, THETA_LIMIT)


def make_envs(config: StudyConfig) -> StudyEnvs:
    backend = config.task.backend
    task = SafePendulum(backend, goal=config.task.goal)
    return StudyEnvs(
        safety=SafePendulum(backend, random_start=True),
        lss_eval=SafePendulum(backend),
        task=task,
        start=task,
    )


SPEC = StudySpec(
    env_name=ENV_NAME,
    description="Brax inverted-pendulum study: LSS, then TL-SS and SAC-PA, all seeds at once.",
    presets={"paper": PAPER, "smoke": SMOKE},
    task_cls=PendulumTask,
    make_envs=make_envs,
    reward_title=lambda config: f"Brax pendulum, move to x = {config.task.goal:g} with the pole up",
    lss_arrays=viable_set_slices,
)


def main(argv=None) -> int:
    return run_study(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
