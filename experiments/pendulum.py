"""The cart-pole study on Brax's MJX physics: Brax's ``inverted_pendulum``.

    python -m experiments.pendulum --preset smoke
    python -m experiments.pendulum --seeds 10 [--goal 0.4]

LSS with r = 0 and the cart-pole's failure rule on Brax's shorter rail (the
cart past |x| > 0.9, 10 cm before the end stops, or the pole past |θ| > 45°),
then TL-SS and SAC-PA on eq. 5.2's task moved onto this rail: from rest at
x = 0 to the target x with the pole up. Written against ``safevf_jax``'s
public API alone, as a study of one's own simulator would be. Q̂_V is scored
against a Hamilton-Jacobi ground truth of the same model in closed form
(``envs.pendulum.rate``), solved once and cached; ``python -m
experiments.truth pendulum`` checks it.
"""

from __future__ import annotations

import sys

from safevf_jax import run_study
from safevf_jax.studies.pendulum import SPEC


def main(argv=None) -> int:
    return run_study(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
