"""``python -m experiments ENV [options]``: the study of ENV, e.g.
``python -m experiments hovership --seeds 50``."""

from __future__ import annotations

import importlib
import sys

STUDIES = ("hovership", "cartpole", "pendulum")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] in (["-h"], ["--help"]):
        print(f"usage: python -m experiments {{{','.join(STUDIES)}}} [options]\n{__doc__}")
        return 0
    if not argv or argv[0] not in STUDIES:
        given = repr(argv[0]) if argv else "none"
        print(f"error: unknown env {given}: allowed {', '.join(STUDIES)}", file=sys.stderr)
        return 2
    return importlib.import_module(f"experiments.{argv[0]}").main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
