"""The paper's hovership study (section 5.1): LSS, then TL-SS and SAC-PA.

    python -m experiments.hovership --preset smoke     # every phase in about a minute
    python -m experiments.hovership --seeds 50         # the paper-sized study

trains every phase for all seeds at once and writes a fresh run folder with
``results.json``, ``table.md``, the figures and ``checkpoints/``.
"""

from __future__ import annotations

import sys

from safevf_jax import run_study
from safevf_jax.studies.hovership import SPEC


def main(argv=None) -> int:
    return run_study(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
