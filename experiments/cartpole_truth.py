"""The cart-pole's ground truth, Q_V from a Hamilton-Jacobi viability kernel, and its checks.

    python -m experiments.cartpole_truth [--points N] [--horizon S] [--check-points N]
        [--controller greedy|synthesis] [--hold H] [--witness-points N]

The study scores Q̂_V against Q_V = {(s, a): the env's one-step successor of
(s, a) does not fail and the kernel's V, interpolated there, is positive}, on
a fixed sample of pairs (``ground_truth``). The command solves (or loads) the
kernel and prints its convergence over the horizon, its difference from a
kernel at another resolution, and the simulation check: from states the kernel
calls viable, and from states it calls non-viable, a controller of V runs for
10 s in the env (by default the one that takes the action whose successor has
the largest V; ``--controller synthesis``, the one V's slope gives); how much
of what a saturated LQR controller keeps alive the kernel calls viable; and,
with ``--witness-points N``, how many of the same states the same kind of
controller of the N-point kernel keeps alive.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from envs import cartpole
from envs.cartpole import CartPole, CartPoleParams
from safevf_jax.study import kernel_truth
from safevf_jax.study.check_controllers import lqr_controller
from safevf_jax.study.kernel_truth import KernelTruth


def truth(params: CartPoleParams | None = None) -> KernelTruth:
    """The cart-pole with its kernel (``cartpole.viability_kernel``), its
    state ``(x, x_dot, theta, theta_dot)`` stepped by ``cartpole.transition``."""
    params = CartPoleParams() if params is None else params
    box = cartpole.TRUTH_BOX

    def successors(state, actions):
        forces = cartpole.force_from_action(actions, params)
        return jax.vmap(lambda f: cartpole.transition(state, f, params))(forces)

    def step(state, action):
        return cartpole.transition(state, cartpole.force_from_action(action, params), params)

    return KernelTruth(
        name="cart-pole",
        kernel=lambda points, horizon: cartpole.viability_kernel(params, points, horizon),
        limits=np.array([params.x_limit, box[1], params.theta_limit, box[3]], np.float32),
        successors=successors,
        reset=lambda state: state,
        step=step,
        state=lambda state: state,
        start=CartPole(params).initial_physics,
        lqr=lqr_controller(
            lambda s, f: cartpole.rate(s, f, params), params.force_scale, (1.0, 1.0, 10.0, 1.0), 0.1
        ),
        observe=CartPole(params).observe,
        at_rest=lambda x, theta, theta_dot: np.stack([x, np.zeros_like(x), theta, theta_dot], -1),
        dt=params.dt,
        points=cartpole.TRUTH_POINTS,
        horizon=cartpole.TRUTH_HORIZON,
        rate=lambda s, a: cartpole.rate(s, cartpole.force_from_action(a, params), params),
    )


def ground_truth(config):
    """Q_V on the fixed sample of pairs of ``kernel_truth.sample_ground_truth``,
    at the study's grid; None when it asks for none."""
    if config.task.truth_points == 0:
        return None
    task = config.task
    return kernel_truth.sample_ground_truth(truth(), task.truth_points, task.truth_horizon)


def solve_times(points=(21, cartpole.TRUTH_POINTS), horizon=cartpole.TRUTH_HORIZON) -> dict:
    """For ``make bench``: each resolution's ground truth solved anew (not
    from the cache), its wall time, kernel volume and last second's shrinkage."""
    out = {}
    for n in points:
        kernel = cartpole.solve_viability_kernel(points=n, horizon=horizon)
        out[str(n)] = {
            "solve_s": float(kernel.wall_s),
            "horizon_s": horizon,
            "volume": float(kernel.volumes[-1]),
            "shrink_last_second": kernel.shrink_per_second(),
        }
    return out


def main(argv=None) -> int:
    return kernel_truth.check_command(
        truth(), argv, prog="python -m experiments.cartpole_truth", description=__doc__
    )


if __name__ == "__main__":
    sys.exit(main())
