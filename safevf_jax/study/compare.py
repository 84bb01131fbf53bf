"""One table row per phase of each run folder, for tuning and ablation tables.

Each row names what its run changed from its preset (as ``--set`` and task
flags), then the task phases' failures, the seeds at the goal in the final
test and over the last ``last`` evaluations, the final discounted test
return, the env steps to 90 % of it (every seed: one that never gets there
counts the budget) and the wall time; LSS rows give Q̂_V's
errors, its empty-set and misjudgment rates and its own failures. Means over
seeds, [95 % BCa bootstrap interval]; diverged seeds are left out.

``paired_rows`` gives each run's per-seed differences from a base run on the
same seeds instead: seed i of both shares its keys, so the interval of the
differences is the one to read when two arms' own intervals overlap.

The presets come from each run's ``StudySpec``, looked up by the run's env
name, so a study of one's own env compares as the built-in ones do.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from safevf_jax import forensics
from safevf_jax.study import failure_causes, run_dir
from safevf_jax.study.config import PHASE_LABELS, PHASES
from safevf_jax.study.intervals import fmt_ci
from safevf_jax.study.records import record_of
from safevf_jax.study.report import excluded_seeds

TASK_HEAD = (
    "| variant | phase | failures (seeds with any) | per env step | per episode | at the goal "
    "| at the goal, last {last} evaluations | final discounted return "
    "| env steps to 90 % of the final return (the budget where never) | wall time |"
)
LSS_HEAD = (
    "| variant | phase | misclassified | false-safe | false-unsafe | empty set | misjudged "
    "| failures per seed | final p (median) | wall time |"
)


def changes(results: dict, spec) -> str:
    """What a run of ``spec``'s study changed from its preset in the phases it
    trained: ``--set`` and task flags, or "preset"."""
    config = results["config"]
    preset = spec.presets[config["preset"]].to_dict()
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


def supervisor(results: dict, path) -> str:
    """The folder name of the LSS run whose supervisor the run at ``path``
    trained its TL-SS with: its ``--safety-checkpoint``, else its own."""
    return Path(results.get("safety_checkpoint") or path).name


def _named(label: str, results: dict, path, supervisors: bool) -> str:
    """A TL-SS row's label, with ``supervisors`` the supervisor it reused,
    for tables whose TL-SS runs differ in it."""
    if supervisors and "safety_checkpoint" in results:
        named = f"supervisor {supervisor(results, path)}"
        return named if label == "preset" else f"{label}, {named}"
    return label


def kept_seeds(results: dict, phase: str) -> list[int]:
    """The seeds of ``phase`` that the means keep: all but those ``excluded_seeds`` drops."""
    dropped = set(excluded_seeds(results).get(phase, []))
    return [i for i in range(len(record_of(results, phase).diverged)) if i not in dropped]


def _ci(values, seeds, digits: int = 4) -> str:
    """The mean [interval] of per-seed ``values`` over ``seeds``; blank for None."""
    return "" if values is None else fmt_ci([values[i] for i in seeds], digits)


def task_row(results: dict, phase: str, label: str, last: int) -> str:
    r, seeds = record_of(results, phase), kept_seeds(results, phase)
    failures = [r.failures[i] for i in seeds]
    with_any = sum(f > 0 for f in failures)
    goal = np.asarray(results["curves"][phase]["test_reached_goal"], bool)[seeds]
    at_goal = f"{int(goal[:, -1].sum())} of {len(seeds)}" if results.get("task_has_goal") else ""
    late = f"{goal[:, -last:].mean():.2f}" if results.get("task_has_goal") else ""
    cells = [
        label,
        PHASE_LABELS[phase],
        f"{sum(failures):g} ({with_any} of {len(seeds)})",
        _ci(r.failure_rate, seeds),
        _ci(r.failure_rate_per_episode, seeds),
        at_goal,
        late,
        _ci(r.final_discounted_return, seeds, 1),
        _ci(r.steps_to_90pct_censored, seeds, 0),
        f"{results['wall_time_s'][phase]:.0f} s",
    ]
    return "| " + " | ".join(cells) + " |"


WINDOW_HEAD = (
    "| variant | phase | failures in the warm-up (seeds with any) | after it (seeds with any) "
    "| executed pairs Q̂_V called safe and Q_V unviable, warm-up | after it "
    "| final test return |"
)


def window_row(results: dict, phase: str, label: str) -> str:
    """A task phase's real failures in and after the warm-up, from its
    forensics (``safevf_jax.study.failure_causes``), and Q̂_V's false-safe
    share of the pairs it executed where the env has an exact Q_V."""
    r, seeds = record_of(results, phase), kept_seeds(results, phase)
    cells = [label, PHASE_LABELS[phase]]
    for window in failure_causes.WINDOWS:
        by_cause = [r.failures_by_cause[f"{c}_{window}"] for c in forensics.CAUSES]
        per_seed = np.sum([[f[i] for i in seeds] for f in by_cause], axis=0)
        cells.append(f"{per_seed.sum():g} ({int((per_seed > 0).sum())} of {len(seeds)})")
    for window in failure_causes.WINDOWS:
        cells.append(_ci(r.executed_false_safe_share.get(window), seeds))
    cells.append(_ci(r.final_return, seeds, 1))
    return "| " + " | ".join(cells) + " |"


def lss_row(results: dict, label: str) -> str:
    r, seeds = record_of(results, "lss"), kept_seeds(results, "lss")
    p = np.median([r.final_penalty[i] for i in seeds])
    cells = [
        label, "LSS", _ci(r.misclassified, seeds), _ci(r.false_safe, seeds),
        _ci(r.false_unsafe, seeds), _ci(r.empty_set_rate, seeds), _ci(r.misjudgment_rate, seeds),
        _ci(r.failures, seeds, 1), f"{p:.0f}", f"{results['wall_time_s']['lss']:.0f} s",
    ]  # fmt: skip
    return "| " + " | ".join(cells) + " |"


# The bracket's bounds a table shows, per stratum (``safevf_jax.truth.bracket``):
# both ends of each, since a "≤" target holds only where the upper bound meets it.
BRACKET = (("uniform", "false_unsafe_lo"), ("uniform", "false_unsafe_hi"),
           ("uniform", "false_safe_lo"), ("uniform", "false_safe_hi"),
           ("kernel", "false_unsafe_lo"), ("kernel", "false_unsafe_hi"),
           ("shell", "false_unsafe_lo"), ("shell", "false_unsafe_hi"),
           ("visited", "false_unsafe_lo"), ("visited", "false_unsafe_hi"))  # fmt: skip
_BOUND_WORDS = {
    "false_unsafe_lo": "false-unsafe ≥",
    "false_unsafe_hi": "false-unsafe ≤",
    "false_safe_lo": "false-safe ≥",
    "false_safe_hi": "false-safe ≤",
}
BRACKET_HEAD = (
    "| {variant} | phase | "
    + " | ".join(f"{stratum}: {_BOUND_WORDS[bound]}" for stratum, bound in BRACKET)
    + " |"
)


def bracket_row(results: dict, label: str, base: dict | None = None) -> str:
    """LSS's certified bracket (``BRACKET``), or with ``base`` its per-seed
    differences from it; blank cells where a run has not been bracketed."""
    seeds = (
        kept_seeds(results, "lss")
        if base is None
        else sorted(set(kept_seeds(base, "lss")) & set(kept_seeds(results, "lss")))
    )
    cells = [label, "LSS"]
    ours = record_of(results, "lss").bracket
    theirs = None if base is None else record_of(base, "lss").bracket
    for stratum, bound in BRACKET:
        name = f"{stratum}_{bound}"
        if name not in ours or (theirs is not None and name not in theirs):
            cells.append("")
            continue
        values = np.asarray([ours[name][i] for i in seeds])
        if theirs is not None:
            values = values - [theirs[name][i] for i in seeds]
        cells.append(fmt_ci(values))
    return "| " + " | ".join(cells) + " |"


def _bracket_table(found: list[str], variant: str) -> list[str]:
    if not found:
        return []
    head = BRACKET_HEAD.format(variant=variant)
    return ["", head, "|---" * head.count("| ") + "|", *found]


def rows(paths, spec_for: Callable[[str], object], last: int = 5) -> list[str]:
    """The markdown rows of every run folder in ``paths``: an LSS table, then a
    task table. ``spec_for(env_name)`` is the ``StudySpec`` of a run's study.

    Raises ``RunDirError`` for a folder that is not a run folder, and
    ValueError for a ``last`` below 1."""
    paths = list(paths)
    runs = [run_dir.read_results(path) for path in paths]
    if last < 1:
        raise ValueError(f"--last {last}: must be a positive integer")
    lss, task, brackets, windows = [], [], [], []
    pairs = list(zip(runs, paths, strict=True))
    supervisors = len({supervisor(r, p) for r, p in pairs if "tlss" in r}) > 1
    for results, path in pairs:
        label = changes(results, spec_for(results["config"]["env"]))
        if "lss" in results:
            lss.append(lss_row(results, label))
            if "bracket" in results:
                brackets.append(bracket_row(results, label))
        if "tlss" in results:
            named = _named(label, results, path, supervisors)
            task.append(task_row(results, "tlss", named, last))
            if record_of(results, "tlss").failures_by_cause:
                windows.append(window_row(results, "tlss", named))
        if "sacpa" in results:
            task.append(task_row(results, "sacpa", label, last))
            if record_of(results, "sacpa").failures_by_cause:
                windows.append(window_row(results, "sacpa", label))
    out = []
    if lss:
        out += [LSS_HEAD, "|---" * LSS_HEAD.count("| ") + "|", *lss]
        out += [*_bracket_table(brackets, "variant"), ""]
    if task:
        head = TASK_HEAD.format(last=last)
        out += [head, "|---" * head.count("| ") + "|", *task]
    if windows:
        out += ["", WINDOW_HEAD, "|---" * WINDOW_HEAD.count("| ") + "|", *windows]
    return out


# The per-seed metrics a paired table differences, with their digits.
PAIRED = {
    "lss": (("misclassified", 4), ("false_safe", 4), ("false_unsafe", 4), ("failures", 1),
            ("empty_set_rate", 4)),
    "tlss": (("failures", 1), ("failure_rate_per_episode", 4), ("final_discounted_return", 1)),
    "sacpa": (("failures", 1), ("failure_rate_per_episode", 4), ("final_discounted_return", 1)),
}  # fmt: skip
PAIRED_HEAD = {
    "lss": "| variant − base | phase | misclassified | false-safe | false-unsafe "
    "| failures per seed | empty set | seeds with fewer misclassified |",
    "tlss": "| variant − base | phase | real failures per seed | failures per episode "
    "| final discounted return | seeds with a higher return |",
}
PAIRED_HEAD["sacpa"] = PAIRED_HEAD["tlss"]


def paired_row(base: dict, results: dict, phase: str, label: str) -> str:
    seeds = sorted(set(kept_seeds(base, phase)) & set(kept_seeds(results, phase)))
    ours, theirs = record_of(results, phase), record_of(base, phase)
    cells = [label, PHASE_LABELS[phase]]
    for name, digits in PAIRED[phase]:
        a, b = getattr(ours, name), getattr(theirs, name)
        if a is not None and b is not None:
            cells.append(fmt_ci(np.subtract([a[i] for i in seeds], [b[i] for i in seeds]), digits))
        else:
            cells.append("")
    if phase == "lss":
        key, better = "misclassified", np.less
    else:
        key, better = "final_discounted_return", np.greater
    a, b = getattr(ours, key), getattr(theirs, key)
    if a is not None and b is not None:
        wins = better([a[i] for i in seeds], [b[i] for i in seeds])
        cells.append(f"{int(wins.sum())} of {len(seeds)}")
    else:
        cells.append("")
    return "| " + " | ".join(cells) + " |"


def paired_rows(base_path, paths, spec_for: Callable[[str], object]) -> list[str]:
    """For every phase each run in ``paths`` shares with the run ``base_path``
    and trained at other settings: the per-seed differences run − base, means
    [95 % BCa bootstrap interval], and in how many seeds the run did better.

    Raises ``RunDirError`` for a folder that is not a run folder, and
    ValueError for a run on other seeds than the base's or with no phase in
    common with it."""
    base = run_dir.read_results(base_path)
    seeds = run_dir.seeds_of(base)
    by_phase = {p: [] for p in PAIRED}
    brackets = []
    for path in paths:
        results = run_dir.read_results(path)
        if run_dir.seeds_of(results) != seeds:
            base_seed, n = run_dir.seeds_of(results)
            raise ValueError(
                f"{str(path)!r} ran --seeds {n} --base-seed {base_seed}, "
                f"the base {str(base_path)!r} --seeds {seeds[1]} --base-seed {seeds[0]}: "
                "paired differences need the same seeds"
            )
        common = [p for p in PAIRED if p in results and p in base]
        if not common:
            raise ValueError(f"{str(path)!r} has no phase in common with {str(base_path)!r}")
        # A phase at the base's own settings (SAC-PA beside a changed LSS) differs
        # by 0; TL-SS from another supervisor does not.
        other = supervisor(results, path) != supervisor(base, base_path)
        common = [
            p for p in common
            if results["config"][p] != base["config"][p] or (p == "tlss" and other)
        ]  # fmt: skip
        label = changes(results, spec_for(results["config"]["env"]))
        for phase in common:
            named = _named(label, results, path, other) if phase == "tlss" else label
            by_phase[phase].append(paired_row(base, results, phase, named))
        if "lss" in common and "bracket" in results and "bracket" in base:
            brackets.append(bracket_row(results, label, base))
    out = []
    for phase, found in by_phase.items():
        if found:
            head = PAIRED_HEAD[phase]
            out += [head, "|---" * head.count("| ") + "|", *found]
            out += [*_bracket_table(brackets if phase == "lss" else [], "variant − base"), ""]
    return out[:-1]
