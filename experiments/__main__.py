"""``safevf ENV [options]`` or ``python -m experiments ENV [options]``: the study
of ENV, e.g. ``safevf hovership --seeds 50``; ``safevf ENV --help`` lists its
options."""

from __future__ import annotations

import importlib
import os
import sys

from safevf_jax.studies import STUDIES


def _prog() -> str:
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return "safevf" if name.startswith("safevf") else "python -m experiments"


def main(argv=None) -> int:
    """The ``safevf`` console script: runs ``experiments.ENV.main`` on the rest
    of ``argv``; returns the exit status (2 for an unknown or missing ENV)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    usage = f"usage: {_prog()} {{{','.join(STUDIES)}}} [options]"
    if argv[:1] in (["-h"], ["--help"]):
        print(f"{usage}\n\n{__doc__}")
        return 0
    if argv[:1] == ["--version"]:
        from safevf_jax import __version__

        print(f"safevf-jax {__version__}")
        return 0
    if not argv or argv[0] not in STUDIES:
        given = repr(argv[0]) if argv else "none"
        print(
            f"error: unknown env {given}: allowed {', '.join(STUDIES)} (see {_prog()} --help)",
            file=sys.stderr,
        )
        return 2
    return importlib.import_module(f"experiments.{argv[0]}").main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
