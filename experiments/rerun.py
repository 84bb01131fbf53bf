"""Reruns a committed run's command and compares the rerun with it, seed by seed.

    python -m experiments.rerun RUN_DIR [--out DIR] [--safety-checkpoint RUN]
    python -m experiments.rerun RUN_DIR --against RERUN_DIR

The command comes from RUN_DIR's ``results.json`` (its provenance), run with
this Python into a new run folder under ``--out``; ``--against`` compares an
earlier rerun instead. The comparison (``safevf_jax.study.rerun``) says "bit for
bit" where every per-seed entry is equal to the bit, and otherwise shows each
differing entry's intervals in both runs; then each of the study's targets,
judged on both. It is printed and written to ``rerun.md`` in the rerun's
folder. Exit 0 where the runs agree (every differing entry's intervals
overlap), 1 where they do not, 2 for bad input.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from safevf_jax.arguments import ArgumentParser
from safevf_jax.studies import builtin_spec
from safevf_jax.study import rerun, run_dir

REPORT_FILE = "rerun.md"


def _run(argv: list[str], out: Path) -> Path:
    """Runs ``python ARGV`` and returns the run folder it made under ``out``."""
    before = set(out.iterdir()) if out.is_dir() else set()
    print("rerunning: python " + " ".join(argv), flush=True)
    status = subprocess.run([sys.executable, *argv], check=False).returncode
    made = sorted(p for p in set(out.iterdir()) - before if (p / run_dir.RESULTS_FILE).exists())
    if status != 0 or not made:
        raise RuntimeError(f"the rerun exited with status {status} and left no run folder")
    return made[-1]


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, metavar="RUN_DIR", help="the committed run folder")
    parser.add_argument(
        "--out", type=Path, default=Path("runs/rerun"), help="folder for the rerun's run folder"
    )
    parser.add_argument(
        "--against", type=Path, default=None, metavar="RERUN_DIR",
        help="compare this earlier rerun instead of running one",
    )  # fmt: skip
    parser.add_argument(
        "--safety-checkpoint", default=None, metavar="RUN",
        help="the LSS run folder the rerun's TL-SS reads, where the command names one not here",
    )  # fmt: skip
    args = parser.parse_args(argv)
    try:
        committed = run_dir.read_results(args.run)
        spec = builtin_spec(committed["config"]["env"])
        if args.against is None:
            command = rerun.command(committed, args.out, args.safety_checkpoint)
            again = _run(command, args.out)
        else:
            again = args.against
        lines, agree, _ = rerun.report(args.run, again, spec.targets)
    except (ValueError, RuntimeError, ImportError) as err:  # RunDirError is a ValueError
        print(f"error: {err}", file=sys.stderr)
        return 2
    text = "\n".join([f"Rerun of `{args.run}`: `{again}`.", "", *lines])
    print(text)
    if args.against is None:
        (again / REPORT_FILE).write_text(text + "\n")
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
