"""Brax's hopper: the method on a robot with three actuators.

    python -m experiments.hopper --preset smoke
    python -m experiments.hopper --preset quick --seeds 10
    python -m experiments.hopper --seeds 10
    python -m experiments.hopper --preset shield --seeds 10 --base-seed 2

LSS with r = 0 from wide starts (``envs.hopper.START_ANGLES``), failure being
Brax's own fall rule; then TL-SS and SAC-PA on Brax's forward reward from
Brax's standing start. The hopper has no known viable set, so Q̂_V is judged
by what it does: the falls while learning, the empty-set and misjudgment
rates and the return. The filter, the virtual step and those rates use the
sampled action search (``safevf_jax.action_search``).
"""

from __future__ import annotations

import sys

from safevf_jax import run_study
from safevf_jax.studies.hopper import SPEC


def main(argv=None) -> int:
    return run_study(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
