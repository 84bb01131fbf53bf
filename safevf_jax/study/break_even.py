"""The whole cost of safety: one supervisor reused for k tasks, against k tasks from scratch.

The LSS run folder (with, if it has them, its own TL-SS and SAC-PA: its task
counts as the first) and each transfer run folder (``--phase transfer
--safety-checkpoint LSS_RUN``, another task) give per-seed real failures; TL-SS
seed i reuses supervisor i. The failures of LSS plus the first k TL-SS runs are
set against those of the first k SAC-PA runs. Only the run folders' failures
and task settings are read, so any study's runs take part.

The seeds are resampled together (seed i's supervisor, its tasks and its SAC-PA
runs stay one draw), so the break-even comes with its bootstrap distribution.
SAC-PA runs of other settings (``sacpa_dirs``: one ``--phase sacpa`` run per
task, on the same seeds, e.g. without SAC-PA's random warm-up) can stand in
for the tasks' own, which is how k is read under equal warm-up.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from safevf_jax.study import run_dir
from safevf_jax.study.intervals import fmt_ci
from safevf_jax.study.records import record_of

BOOTSTRAP_RESAMPLES = 10_000


class InputError(ValueError):
    """A run folder that cannot take part."""


def _task(results: dict, path: Path) -> dict:
    if "tlss" not in results or "sacpa" not in results:
        raise InputError(f"{str(path)!r} has no TL-SS and SAC-PA phases to count")
    return {
        "run": str(path),
        "task": results["config"]["task"],
        "tlss": record_of(results, "tlss").failures,
        "sacpa": record_of(results, "sacpa").failures,
    }


def _same_supervisor(source: str | None, lss_dir: Path) -> bool:
    # A run folder moved or committed elsewhere keeps its name.
    return source is not None and (
        Path(source).resolve() == lss_dir.resolve() or Path(source).name == lss_dir.name
    )


def _stand_in(task: dict, lss: dict, path: Path) -> dict:
    results = run_dir.read_results(path)
    if "sacpa" not in results:
        raise InputError(f"{str(path)!r} has no SAC-PA phase to count")
    if results["config"]["task"] != task["task"] or run_dir.seeds_of(results) != run_dir.seeds_of(
        lss
    ):
        raise InputError(
            f"{str(path)!r} is not on the task and seeds of {task['run']!r}: "
            "a --sacpa run must match its task's goal, task flags, --seeds and --base-seed"
        )
    return task | {"sacpa": record_of(results, "sacpa").failures, "sacpa_run": str(path)}


def collect(lss_dir: Path, transfer_dirs, sacpa_dirs=()) -> dict:
    """The per-seed real failures of the supervisor's LSS and of every task,
    with the SAC-PA failures of ``sacpa_dirs`` (one per task, in order) in
    place of the tasks' own where given.

    Raises ``RunDirError`` for a folder that is not a run folder, and
    ``InputError`` for one that cannot take part."""
    lss = run_dir.read_results(lss_dir)
    if "lss" not in lss:
        raise InputError(f"{str(lss_dir)!r} has no LSS phase")
    tasks = [_task(lss, lss_dir)] if "tlss" in lss else []
    for path in transfer_dirs:
        results = run_dir.read_results(path)
        source = results.get("safety_checkpoint")
        if not _same_supervisor(source, lss_dir):
            raise InputError(
                f"{str(path)!r} reuses the supervisor {source!r}, not {str(lss_dir)!r}"
            )
        tasks.append(_task(results, path))
    if not tasks:
        raise InputError("no task to count: give TRANSFER_RUN folders, or an LSS_RUN with tasks")
    sacpa_dirs = list(sacpa_dirs)
    if sacpa_dirs and len(sacpa_dirs) != len(tasks):
        raise InputError(
            f"{len(sacpa_dirs)} --sacpa runs for {len(tasks)} tasks: give one per task, in order"
        )
    if sacpa_dirs:
        tasks = [_stand_in(t, lss, p) for t, p in zip(tasks, sacpa_dirs, strict=True)]
    return {"lss": record_of(lss, "lss").failures, "tasks": tasks}


def _break_even(lss, tlss, sacpa):
    """Over the last axis's seeds: the measured break-even k (the first k whose
    mean SAC-PA total reaches the supervisor's; -1 where never within the K
    tasks), the extrapolated one (-1 where TL-SS saves nothing) and the
    failures saved per task. Leading axes are resamples."""
    k_tasks = tlss.shape[-2]
    zero = np.zeros(lss.shape[:-1] + (1,))
    lss_mean = lss.mean(-1)
    with_supervisor = lss_mean[..., None] + np.concatenate([zero, np.cumsum(tlss.mean(-1), -1)], -1)
    from_scratch = np.concatenate([zero, np.cumsum(sacpa.mean(-1), -1)], -1)
    reached = from_scratch >= with_supervisor
    measured = np.where(reached.any(-1), reached.argmax(-1), -1)
    saved = (sacpa - tlss).mean((-2, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        extrapolated = np.where(saved > 0, np.ceil(lss_mean / saved), -1).astype(int)
    return measured, extrapolated, saved, k_tasks


def _distribution(ks) -> dict:
    values, counts = np.unique(ks, return_counts=True)
    return {int(v): float(c / ks.size) for v, c in zip(values, counts, strict=True)}


def totals(data: dict, resamples: int = BOOTSTRAP_RESAMPLES) -> dict:
    """Cumulative failures per seed after k = 0..K tasks, each arm, and the
    break-even k: measured (the first k whose SAC-PA total reaches the
    supervisor's), and extrapolated from the mean failures per task; each with
    its distribution over ``resamples`` bootstrap resamples of the seeds and a
    95 % interval (k's 2.5th and 97.5th percentiles). A resample that does not
    break even within the measured tasks counts there at its extrapolated k."""
    lss = np.asarray(data["lss"], float)
    tlss = np.asarray([t["tlss"] for t in data["tasks"]], float)
    sacpa = np.asarray([t["sacpa"] for t in data["tasks"]], float)
    zero = np.zeros((1, lss.size))
    with_supervisor = lss + np.concatenate([zero, np.cumsum(tlss, 0)])
    from_scratch = np.concatenate([zero, np.cumsum(sacpa, 0)])
    measured, extrapolated, saved, k_tasks = _break_even(lss, tlss, sacpa)
    draws = np.random.default_rng(0).integers(0, lss.size, (resamples, lss.size))
    b_measured, b_extrapolated, _, _ = _break_even(lss[draws], tlss[:, draws].swapaxes(0, 1),
                                                   sacpa[:, draws].swapaxes(0, 1))  # fmt: skip
    b_k = np.where(b_measured >= 0, b_measured, np.maximum(b_extrapolated, k_tasks + 1))
    repaid = b_extrapolated[b_extrapolated >= 0]

    def interval(ks):
        return [int(math.floor(np.percentile(ks, 2.5))), int(math.ceil(np.percentile(ks, 97.5)))]

    return {
        "with_supervisor": with_supervisor.tolist(),
        "from_scratch": from_scratch.tolist(),
        "break_even_measured": int(measured) if measured >= 0 else None,
        "break_even_extrapolated": int(extrapolated) if extrapolated >= 0 else None,
        "saved_per_task": float(saved),
        "bootstrap": {
            "resamples": resamples,
            "k": _distribution(b_k),
            "k_interval": interval(b_k),
            "extrapolated_interval": interval(repaid) if repaid.size else None,
            "never_repaid": float(np.mean(b_extrapolated < 0)),
        },
    }


def task_labels(settings: list[dict]) -> list[str]:
    """Each task named by the settings in which the tasks differ; where none
    differ, by its goal, or by all its settings where it has no goal."""
    differ = [n for n in settings[0] if len({json.dumps(s[n]) for s in settings}) > 1]
    names = differ or (["goal"] if "goal" in settings[0] else list(settings[0]))
    return [", ".join(f"{n} {s[n]}" for n in names) or "the study's task" for s in settings]


def table(data: dict, tot: dict) -> list[str]:
    """The markdown table of ``totals`` per task k, then the break-even in words."""
    rows = [
        "| tasks k | task | LSS + k TL-SS, real failures per seed | k SAC-PA "
        "| SAC-PA − TL-SS, this task |",
        "|---|---|---|---|---|",
        f"| 0 | (LSS alone) | {fmt_ci(tot['with_supervisor'][0], 1)} | 0 | |",
    ]
    labels = task_labels([t["task"] for t in data["tasks"]])
    for k, (task, goal) in enumerate(zip(data["tasks"], labels, strict=True), start=1):
        gap = fmt_ci(np.subtract(task["sacpa"], task["tlss"]), 1)
        rows.append(
            f"| {k} | {goal} | {fmt_ci(tot['with_supervisor'][k], 1)} "
            f"| {fmt_ci(tot['from_scratch'][k], 1)} | {gap} |"
        )
    rows += ["", *words(data, tot)]
    return rows


def _span(interval) -> str:
    lo, hi = interval
    return f"k = {lo}" if lo == hi else f"k = {lo}–{hi}"


def _shares(k_shares: dict, k_tasks: int) -> str:
    def name(k):
        return f"{k}" if k <= k_tasks else f"{k} (extrapolated)"

    common = [(k, share) for k, share in sorted(k_shares.items()) if share >= 0.01]
    if len(common) <= 4:
        return ", ".join(f"k = {name(k)} in {share:.0%}" for k, share in common)
    k, share = max(k_shares.items(), key=lambda item: item[1])
    return f"k = {name(k)} most often ({share:.0%})"


def words(data: dict, tot: dict) -> list[str]:
    """The break-even in sentences: measured, then extrapolated, each with
    its bootstrap interval over the seeds."""
    boot = tot["bootstrap"]
    measured, extrapolated = tot["break_even_measured"], tot["break_even_extrapolated"]
    k_tasks = len(data["tasks"])
    lines = []
    if measured is not None:
        lines.append(
            f"Break-even, measured: after k = {measured} tasks; over {boot['resamples']:,} "
            f"bootstrap resamples of the seeds, {_shares(boot['k'], k_tasks)}: 95 % interval "
            f"{_span(boot['k_interval'])}."
        )
    else:
        lines.append(f"No break-even within the {k_tasks} measured tasks.")
    lss = np.mean(data["lss"])
    if extrapolated is not None:
        interval = boot["extrapolated_interval"]
        never = f", never repaid in {boot['never_repaid']:.0%}" if boot["never_repaid"] else ""
        lines.append(
            f"At {tot['saved_per_task']:.1f} real failures saved per task (SAC-PA's mean "
            f"minus TL-SS's), LSS's {lss:.1f} per seed are repaid after k = {extrapolated} "
            f"tasks, extrapolated (95 % bootstrap interval {_span(interval)}{never})."
        )
    else:
        lines.append("TL-SS saves no failures per task here: LSS's are never repaid.")
    return lines
