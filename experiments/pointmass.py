"""The point mass with two thrusters: a study in two action dimensions, scored exactly.

    python -m experiments.pointmass --preset smoke
    python -m experiments.pointmass --seeds 10
    python -m experiments.pointmass --preset shield --seeds 10

LSS with r = 0 from starts spread over the box, then TL-SS and SAC-PA on a
goal near a corner, from rest at the centre. ``--preset shield``: the safety
Bellman supervisor, TL-SS behind a margin with the supervisor's actor as its
fallback, and a reward SAC-PA learns. Q̂_V is scored against the
exact Q_V (``envs.pointmass.viable_pair``, the product of two braking
kernels in closed form) on a fixed sample of states and a grid of actions.
The filter, the virtual step and the empty-set and misjudgment rates use the
sampled action search (``safevf_jax.action_search``), as any env with more
than one actuator does.
"""

from __future__ import annotations

import sys

from safevf_jax import run_study
from safevf_jax.studies.pointmass import SPEC


def main(argv=None) -> int:
    return run_study(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
