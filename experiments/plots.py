"""``python -m experiments.plots RUN_DIR [RUN_DIR ...] [--out DIR]``: redraws a
run's figures, or overlays several runs (``safevf_jax.study.plots``)."""

import sys

from safevf_jax.study.plots import main

if __name__ == "__main__":
    sys.exit(main())
