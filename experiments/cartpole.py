"""The paper's inverted-pendulum study (section 5.2, Table 5.4, Fig. 5.4).

    python -m experiments.cartpole --preset smoke
    python -m experiments.cartpole --seeds 10 [--preset paper|quick]

LSS on the cart-pole with r = 0, then TL-SS and SAC-PA on the task of eq. 5.2:
move from rest at x = 0 to x = 1.5 with the pole up. Q̂_V is scored against
a Hamilton-Jacobi ground truth, solved once and cached; ``python -m
experiments.truth cartpole`` checks it.
"""

from __future__ import annotations

import sys

from safevf_jax import run_study
from safevf_jax.studies.cartpole import SPEC


def main(argv=None) -> int:
    return run_study(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
