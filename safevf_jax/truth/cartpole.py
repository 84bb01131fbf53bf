"""The cart-pole's ground truth: a Hamilton-Jacobi viability kernel of its
own Euler-stepped model, in its state ``(x, x_dot, theta, theta_dot)``."""

from __future__ import annotations

from envs import cartpole
from envs.cartpole import CartPole, CartPoleParams
from safevf_jax.truth.hj import BoxProblem
from safevf_jax.truth.protocol import PhysicsEnvTruth

# The box of the grid, half-widths of (x, x_dot, theta, theta_dot): just past
# the rail and angle limits, so that the failure boundary lies inside it, and
# past the velocities the kernel reaches (braking at 10 m/s² over the 4.8 m of
# rail allows about 10 m/s, the pole's 40 rad/s² over its 1.57 rad about
# 11 rad/s), so that no face cuts it.
TRUTH_BOX = (2.45, 10.0, 0.82, 11.0)
# The default grid and scheme, the finest that solves within 15 minutes on 2
# cores, and its horizon, past which the kernel shrinks by less than 1 % per
# second (docs/method-choices.md, "Ground truth"). WENO5, because ENO2's
# dissipation erodes the kernel: on the same 31-point grid ENO2's is still
# shrinking at 8 s and 27 % smaller.
TRUTH_POINTS = 31
TRUTH_HORIZON = 6.0
TRUTH_ACCURACY = "very_high"


def truth_problem(params: CartPoleParams | None = None) -> BoxProblem:
    """The continuous-time cart-pole's avoid problem: the force bounded as in
    the env, failure past the rail or angle limit, over ``TRUTH_BOX``."""
    params = CartPoleParams() if params is None else params
    return BoxProblem(
        name="cartpole", params=params, rate=cartpole.rate, margin=cartpole.failure_margin,
        force_scale=params.force_scale, box=TRUTH_BOX, accuracy=TRUTH_ACCURACY,
    )  # fmt: skip


def truth(params: CartPoleParams | None = None) -> PhysicsEnvTruth:
    """The cart-pole with its kernel, its state stepped by ``cartpole.transition``."""
    params = CartPoleParams() if params is None else params
    return PhysicsEnvTruth(
        CartPole(params), "cart-pole", truth_problem(params), cartpole.force_from_action,
        limits=(params.x_limit, TRUTH_BOX[1], params.theta_limit, TRUTH_BOX[3]), dt=params.dt,
        points=TRUTH_POINTS, horizon=TRUTH_HORIZON,
        state_names=("x", "x_dot", "theta", "theta_dot"),
        lqr_weights=(1.0, 1.0, 10.0, 1.0), lqr_effort=0.1,
    )  # fmt: skip
