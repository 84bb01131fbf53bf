"""The whole cost of safety: one supervisor reused for k tasks, against k tasks from scratch.

The LSS run folder (with, if it has them, its own TL-SS and SAC-PA: its task
counts as the first) and each transfer run folder (``--phase transfer
--safety-checkpoint LSS_RUN``, another task) give per-seed real failures; TL-SS
seed i reuses supervisor i. The failures of LSS plus the first k TL-SS runs are
set against those of the first k SAC-PA runs. Only the run folders' failures
and task settings are read, so any study's runs take part.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from safevf_jax.study import run_dir
from safevf_jax.study.report import fmt_ci


class InputError(ValueError):
    """A run folder that cannot take part."""


def _task(results: dict, path: Path) -> dict:
    if "tlss" not in results or "sacpa" not in results:
        raise InputError(f"{str(path)!r} has no TL-SS and SAC-PA phases to count")
    return {
        "run": str(path),
        "task": results["config"]["task"],
        "tlss": results["tlss"]["failures"],
        "sacpa": results["sacpa"]["failures"],
    }


def collect(lss_dir: Path, transfer_dirs) -> dict:
    """The per-seed real failures of the supervisor's LSS and of every task.

    Raises ``RunDirError`` for a folder that is not a run folder, and
    ``InputError`` for one that cannot take part."""
    lss = run_dir.read_results(lss_dir)
    if "lss" not in lss:
        raise InputError(f"{str(lss_dir)!r} has no LSS phase")
    tasks = [_task(lss, lss_dir)] if "tlss" in lss else []
    for path in transfer_dirs:
        results = run_dir.read_results(path)
        source = results.get("safety_checkpoint")
        if source is None or Path(source).resolve() != lss_dir.resolve():
            raise InputError(
                f"{str(path)!r} reuses the supervisor {source!r}, not {str(lss_dir)!r}"
            )
        tasks.append(_task(results, path))
    if not tasks:
        raise InputError("no task to count: give TRANSFER_RUN folders, or an LSS_RUN with tasks")
    return {"lss": lss["lss"]["failures"], "tasks": tasks}


def totals(data: dict) -> dict:
    """Cumulative failures per seed after k = 0..K tasks, each arm, and the
    break-even k: measured (the first k whose SAC-PA total reaches the
    supervisor's), and extrapolated from the mean failures per task."""
    lss = np.asarray(data["lss"], float)
    tlss = np.asarray([t["tlss"] for t in data["tasks"]], float)
    sacpa = np.asarray([t["sacpa"] for t in data["tasks"]], float)
    zero = np.zeros((1, lss.size))
    with_supervisor = lss + np.concatenate([zero, np.cumsum(tlss, 0)])
    from_scratch = np.concatenate([zero, np.cumsum(sacpa, 0)])
    reached = np.nonzero(from_scratch.mean(1) >= with_supervisor.mean(1))[0]
    saved_per_task = float(sacpa.mean() - tlss.mean())
    extrapolated = math.ceil(float(lss.mean()) / saved_per_task) if saved_per_task > 0 else None
    return {
        "with_supervisor": with_supervisor.tolist(),
        "from_scratch": from_scratch.tolist(),
        "break_even_measured": int(reached[0]) if reached.size else None,
        "break_even_extrapolated": extrapolated,
        "saved_per_task": saved_per_task,
    }


def table(data: dict, tot: dict) -> list[str]:
    """The markdown table of ``totals`` per task k, then the break-even in words."""
    rows = [
        "| tasks k | task | LSS + k TL-SS, real failures per seed | k SAC-PA "
        "| SAC-PA − TL-SS, this task |",
        "|---|---|---|---|---|",
        f"| 0 | (LSS alone) | {fmt_ci(tot['with_supervisor'][0], 1)} | 0 | |",
    ]
    settings = [t["task"] for t in data["tasks"]]
    differ = [n for n in settings[0] if len({json.dumps(s[n]) for s in settings}) > 1]
    for k, task in enumerate(data["tasks"], start=1):
        goal = ", ".join(f"{n} {task['task'][n]}" for n in differ or ["goal"])
        gap = fmt_ci(np.subtract(task["sacpa"], task["tlss"]), 1)
        rows.append(
            f"| {k} | {goal} | {fmt_ci(tot['with_supervisor'][k], 1)} "
            f"| {fmt_ci(tot['from_scratch'][k], 1)} | {gap} |"
        )
    measured, extrapolated = tot["break_even_measured"], tot["break_even_extrapolated"]
    lss = np.mean(data["lss"])
    rows.append("")
    if measured is not None:
        rows.append(f"Break-even, measured: after k = {measured} tasks.")
    else:
        rows.append(f"No break-even within the {len(data['tasks'])} measured tasks.")
    if extrapolated is not None:
        rows.append(
            f"At {tot['saved_per_task']:.1f} real failures saved per task (SAC-PA's mean "
            f"minus TL-SS's), LSS's {lss:.1f} per seed are repaid after k = {extrapolated} tasks."
        )
    else:
        rows.append("TL-SS saves no failures per task here: LSS's are never repaid.")
    return rows
