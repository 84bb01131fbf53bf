"""The Brax pendulum's ground truth, Q_V from a Hamilton-Jacobi viability kernel, and its checks.

    python -m experiments.pendulum_truth [--points N] [--horizon S] [--check-points N]
        [--controller greedy|synthesis] [--hold H] [--witness-points N]

The same checks as ``experiments.cartpole_truth``'s, for the kernel of the
pendulum's model in closed form (``envs.pendulum.rate``): its convergence over
the horizon, its difference from a kernel at another resolution, and 10 s
simulations in the MJX env from states it calls viable and non-viable, under
a controller of V (the one that takes the action whose successor has the
largest V, or with ``--controller synthesis`` the one V's slope gives), and
under a saturated LQR controller.
"""

from __future__ import annotations

import sys

from experiments.pendulum import truth
from safevf_jax import check_command


def main(argv=None) -> int:
    return check_command(
        truth(), argv, prog="python -m experiments.pendulum_truth", description=__doc__
    )


if __name__ == "__main__":
    sys.exit(main())
