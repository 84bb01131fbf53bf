"""One table row per phase of each run folder, for tuning and ablation tables.

    python -m experiments.compare RUN_DIR [RUN_DIR ...] [--last 5]
    python -m experiments.compare --against BASE_RUN RUN_DIR [RUN_DIR ...]
    python -m experiments.compare --arms RUN_DIR [SACPA_RUN_DIR]

Each row names what its run changed from its preset (as ``--set`` and task
flags), then the task phases' failures, the seeds at the goal in the final
test and over the last ``--last`` evaluations, the final discounted test
return, the env steps to 90 % of it (the budget where never) and the wall time;
LSS rows give Q̂_V's errors, its empty-set and
misjudgment rates and its own failures. Means over seeds, [95 % bootstrap
interval]; diverged seeds are left out. With ``--against``, the rows are each
run's per-seed differences from BASE_RUN, run on the same seeds, and in how
many seeds the run did better. With ``--arms``, TL-SS against SAC-PA of one
run (or SAC-PA of a second run on the same seeds), seed by seed: the paired
differences and ratios a target on the two arms is judged on. The runs must
be of the built-in studies; ``safevf_jax.study.compare.rows`` takes any
study's ``StudySpec``. With ``--rerun``, RUN_DIR beside the committed run it
reruns (``safevf_jax.study.rerun``): the per-seed entries equal to the bit,
and the others with both intervals; it exits 1 where two intervals do not
overlap.
"""

from __future__ import annotations

import sys
from pathlib import Path

from safevf_jax.arguments import ArgumentParser
from safevf_jax.studies import builtin_spec
from safevf_jax.study import arms, compare


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--last", type=int, default=5, help="evaluations in the late goal rate")
    parser.add_argument(
        "--against", type=Path, default=None, metavar="BASE_RUN",
        help="give per-seed differences from this run, on the same seeds",
    )  # fmt: skip
    parser.add_argument(
        "--arms", action="store_true",
        help="TL-SS against SAC-PA, paired: of RUN_DIR, or SAC-PA from a second RUN_DIR",
    )  # fmt: skip
    args = parser.parse_args(argv)
    try:
        if args.arms:
            if len(args.runs) > 2:
                raise ValueError(f"--arms takes 1 or 2 run folders, not {len(args.runs)}")
            rows = arms.rows(*args.runs)
        elif args.against is not None:
            rows = compare.paired_rows(args.against, args.runs, builtin_spec)
        else:
            rows = compare.rows(args.runs, builtin_spec, args.last)
    except ValueError as err:  # a RunDirError too: a folder that is not a run folder
        print(f"error: {err}", file=sys.stderr)
        return 2
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
