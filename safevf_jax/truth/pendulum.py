"""The MJX pendulum's ground truth: a Hamilton-Jacobi viability kernel of its
closed form (``envs.pendulum.rate``), checked in the MJX env itself, in
Brax's observation order ``(x, theta, x_dot, theta_dot)``."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import pendulum
from envs.pendulum import PendulumParams, SafePendulum
from safevf_jax.truth.hj import BoxProblem
from safevf_jax.truth.protocol import KernelTruth

# The box of the grid, half-widths of (x, theta, x_dot, theta_dot): just past
# the rail and angle limits, and past the velocities the kernel reaches, so
# that no face cuts it.
TRUTH_BOX = (0.95, 0.82, 8.0, 14.0)
# The default grid, scheme and horizon (docs/method-choices.md, "Ground truth").
TRUTH_POINTS = 21
TRUTH_HORIZON = 5.0
TRUTH_ACCURACY = "very_high"


def truth_problem() -> BoxProblem:
    """The closed-form pendulum's avoid problem: the motor's force bounded as
    in the env, failure past the rail or angle limit, over ``TRUTH_BOX``."""
    params = PendulumParams()
    return BoxProblem(
        name="pendulum", params=params, rate=pendulum.rate, margin=pendulum.failure_margin,
        force_scale=params.force_scale, box=TRUTH_BOX, accuracy=TRUTH_ACCURACY,
    )  # fmt: skip


class PendulumTruth(KernelTruth):
    """The MJX pendulum with its kernel: stepped by the env itself; the greedy
    controller predicts successors with ``pendulum.transition``, the env's
    step in closed form."""

    def __init__(self):
        params = PendulumParams()
        super().__init__(
            "pendulum", truth_problem(), pendulum.force_from_action,
            limits=(params.rail, params.theta_limit, TRUTH_BOX[2], TRUTH_BOX[3]), dt=params.dt,
            points=TRUTH_POINTS, horizon=TRUTH_HORIZON,
            state_names=("x", "theta", "x_dot", "theta_dot"),
            lqr_weights=(1.0, 10.0, 1.0, 1.0), lqr_effort=1e-4,
        )  # fmt: skip
        # Built here, not on first use: a model loaded inside a trace is abstract.
        self.env = SafePendulum("mjx")
        self.random_start_env = SafePendulum("mjx", random_start=True)

    def step(self, carry, action):
        nxt = self.env.step(carry, jnp.reshape(action, (1,)))
        return nxt, nxt.info["failed"] > 0

    def start(self, key):
        return self.random_start_env.reset(key)

    def reset(self, state):
        return self.env.reset_to(state)

    def state(self, carry):
        return carry.obs

    def predict(self, state, actions):
        params = self.problem.params
        forces = pendulum.force_from_action(actions, params)
        return jax.vmap(lambda force: pendulum.transition(state, force, params))(forces)


def truth() -> PendulumTruth:
    """The pendulum's ground truth."""
    return PendulumTruth()
