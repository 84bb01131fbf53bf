"""The whole cost of safety: one supervisor reused for k tasks, against k tasks from scratch.

    python -m experiments.break_even LSS_RUN TRANSFER_RUN [TRANSFER_RUN ...] [--out DIR]
        [--sacpa SACPA_RUN [SACPA_RUN ...]]

``LSS_RUN`` is a study run folder with an LSS phase (and, if it has them, its
own TL-SS and SAC-PA: its task counts as the first); each ``TRANSFER_RUN`` is
a ``--phase transfer --safety-checkpoint LSS_RUN`` run for another task. Per
seed (TL-SS seed i reuses supervisor i), the real failures of LSS plus the
first k TL-SS runs are set against those of the first k SAC-PA runs, and the
break-even k comes with its bootstrap interval over the seeds. ``--sacpa``
puts SAC-PA runs of other settings (one ``--phase sacpa`` run per task, in
order, on the same seeds; e.g. without the random warm-up) in place of the
tasks' own. It prints the table, and writes ``break_even.json`` and
``failures_over_tasks.png`` into ``--out`` (default: ``LSS_RUN``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from safevf_jax.arguments import ArgumentParser
from safevf_jax.study import break_even, plots
from safevf_jax.study.run_dir import write_json


def main(argv=None) -> int:
    parser = ArgumentParser(
        prog="python -m experiments.break_even",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("lss_run", type=Path, metavar="LSS_RUN")
    parser.add_argument("transfer_runs", type=Path, nargs="*", metavar="TRANSFER_RUN")
    parser.add_argument("--out", type=Path, default=None, help="folder for the outputs")
    parser.add_argument(
        "--sacpa", type=Path, nargs="+", default=[], metavar="SACPA_RUN",
        help="SAC-PA runs in place of the tasks' own, one per task",
    )  # fmt: skip
    parser.add_argument("--dpi", type=int, default=plots.DPI, help="resolution of the figure")
    args = parser.parse_args(argv)
    try:
        data = break_even.collect(args.lss_run, args.transfer_runs, args.sacpa)
    except ValueError as err:  # an InputError or a RunDirError: one line, exit status 2
        print(f"error: {err}", file=sys.stderr)
        return 2
    tot = break_even.totals(data)
    out = args.out or args.lss_run
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "break_even.json", data | tot)
    plots.failures_over_tasks(tot, [t["task"] for t in data["tasks"]], out, args.dpi)
    print("\n".join(break_even.table(data, tot)))
    print(f"wrote break_even.json and failures_over_tasks.png in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
