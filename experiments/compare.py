"""One table row per phase of each run folder, for tuning and ablation tables.

    python -m experiments.compare RUN_DIR [RUN_DIR ...] [--last 5]

Each row names what its run changed from its preset (as ``--set`` and task
flags), then the task phases' failures, the seeds at the goal in the final
test and over the last ``--last`` evaluations, the final discounted test
return, the env steps to 90 % of it and the wall time; LSS rows give Q̂_V's errors, its empty-set and
misjudgment rates and its own failures. Means over seeds, [95 % bootstrap
interval]; diverged seeds are left out.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

import numpy as np

from safevf_jax.study.config import PHASE_LABELS, PHASES
from safevf_jax.study.report import excluded_seeds, fmt_ci
from safevf_jax.study.run_dir import RESULTS_FILE

TASK_HEAD = (
    "| variant | phase | failures (seeds with any) | per env step | per episode | at the goal "
    "| at the goal, last {last} evaluations | final discounted return "
    "| env steps to 90 % of the final return | wall time |"
)
LSS_HEAD = (
    "| variant | phase | misclassified | false-safe | false-unsafe | empty set | misjudged "
    "| failures per seed | final p (median) | wall time |"
)


def changes(results: dict) -> str:
    """What a run changed from its preset in the phases it trained: ``--set``
    and task flags, or "preset"."""
    config = results["config"]
    module = importlib.import_module(f"experiments.{config['env']}")
    preset = module.SPEC.presets[config["preset"]].to_dict()
    per_phase = {
        p: {k: v for k, v in config[p].items() if preset[p].get(k) != v} if p in results else {}
        for p in PHASES
    }
    out = []
    shared = {k: v for k, v in per_phase["tlss"].items() if per_phase["sacpa"].get(k) == v}
    for phase, diff in (("task", shared), *per_phase.items()):
        skip = shared if phase in ("tlss", "sacpa") else {}
        out += [f"{phase}.{k}={v}" for k, v in diff.items() if k not in skip]
    out += [f"--{k.replace('_', '-')} {v}" for k, v in config["task"].items()
            if preset["task"].get(k) != v]  # fmt: skip
    return ", ".join(out) or "preset"


def _kept(results: dict, phase: str) -> list[int]:
    dropped = set(excluded_seeds(results).get(phase, []))
    return [i for i in range(len(results[phase]["diverged"])) if i not in dropped]


def task_row(results: dict, phase: str, label: str, last: int) -> str:
    r, seeds = results[phase], _kept(results, phase)
    failures = [r["failures"][i] for i in seeds]
    with_any = sum(f > 0 for f in failures)
    goal = np.asarray(results["curves"][phase]["test_reached_goal"], bool)[seeds]
    at_goal = f"{int(goal[:, -1].sum())} of {len(seeds)}" if results.get("task_has_goal") else ""
    late = f"{goal[:, -last:].mean():.2f}" if results.get("task_has_goal") else ""
    cells = [
        label,
        PHASE_LABELS[phase],
        f"{sum(failures):g} ({with_any} of {len(seeds)})",
        fmt_ci([r["failure_rate"][i] for i in seeds]),
        fmt_ci([r["failure_rate_per_episode"][i] for i in seeds]),
        at_goal,
        late,
        fmt_ci([r["final_discounted_return"][i] for i in seeds], 1),
        fmt_ci([r["steps_to_90pct"][i] for i in seeds], 0),
        f"{results['wall_time_s'][phase]:.0f} s",
    ]
    return "| " + " | ".join(cells) + " |"


def lss_row(results: dict, label: str) -> str:
    r, seeds = results["lss"], _kept(results, "lss")

    def ci(name, digits=4):
        return fmt_ci([r[name][i] for i in seeds], digits) if name in r else ""

    p = np.median([r["final_penalty"][i] for i in seeds])
    cells = [
        label, "LSS", ci("misclassified"), ci("false_safe"), ci("false_unsafe"),
        ci("empty_set_rate"), ci("misjudgment_rate"), ci("failures", 1), f"{p:.0f}",
        f"{results['wall_time_s']['lss']:.0f} s",
    ]  # fmt: skip
    return "| " + " | ".join(cells) + " |"


def rows(paths, last: int = 5) -> list[str]:
    """The markdown rows of every run folder in ``paths``: an LSS table, then a task table."""
    lss, task = [], []
    for path in paths:
        results = json.loads((Path(path) / RESULTS_FILE).read_text())
        label = changes(results)
        if "lss" in results:
            lss.append(lss_row(results, label))
        task += [task_row(results, p, label, last) for p in ("tlss", "sacpa") if p in results]
    out = []
    if lss:
        out += [LSS_HEAD, "|---" * LSS_HEAD.count("| ") + "|", *lss, ""]
    if task:
        head = TASK_HEAD.format(last=last)
        out += [head, "|---" * head.count("| ") + "|", *task]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--last", type=int, default=5, help="evaluations in the late goal rate")
    args = parser.parse_args(argv)
    for path in args.runs:
        if not (path / RESULTS_FILE).is_file():
            print(f"error: {str(path)!r} is not a run folder (no {RESULTS_FILE})", file=sys.stderr)
            return 2
    if args.last < 1:
        print(f"error: --last {args.last}: must be a positive integer", file=sys.stderr)
        return 2
    print("\n".join(rows(args.runs, args.last)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
