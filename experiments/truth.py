"""An env's ground truth, Q_V from a Hamilton-Jacobi viability kernel, and its checks.

    python -m experiments.truth {cartpole,pendulum} [--points N] [--horizon S]
        [--check-points N] [--controller greedy|synthesis] [--hold H] [--witness-points N]

A study scores Q̂_V against Q_V = {(s, a): the env's one-step successor of
(s, a) does not fail and the kernel's V, interpolated there, is positive}, on
a fixed sample of pairs. The command solves (or loads) the env's kernel and
prints its convergence over the horizon, its difference from a kernel at
another resolution, and the simulation checks: from states the kernel calls
viable, and from states it calls non-viable, a controller of V runs for 10 s
in the env (by default the one that takes the action whose successor has the
largest V; ``--controller synthesis``, the one V's slope gives); how much of
what a saturated LQR controller keeps alive the kernel calls viable; and, with
``--witness-points N``, how many of the same states the same kind of
controller of the N-point kernel keeps alive. The cart-pole's kernel is of its
own Euler-stepped model; the pendulum's of Brax's MJX model in closed form
(``envs.pendulum.rate``), checked in the MJX env.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from safevf_jax import check_command
from safevf_jax.arguments import ArgumentParser
from safevf_jax.truth import KERNEL_TRUTHS

PROG = "python -m experiments.truth"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("env", choices=sorted(KERNEL_TRUTHS), help="the env whose kernel to check")
    # The env comes first; its check command parses the flags after it.
    env = parser.parse_args(argv[:1]).env
    truth = importlib.import_module(KERNEL_TRUTHS[env]).truth()
    return check_command(truth, argv[1:], prog=f"{PROG} {env}", description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
