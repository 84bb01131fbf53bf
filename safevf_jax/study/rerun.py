"""A rerun beside its committed run: the per-seed entries equal to the bit, and how the rest agree.

XLA rounds by the CPU it finds, so a rerun on another machine may differ in
every figure while saying the same. Per phase, each per-seed entry of
``results.json`` (a list with a number per seed) is equal to the bit, or
differs; a differing one is shown with both runs' means and intervals, and
whether the intervals overlap. The machines come from each run's provenance.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from safevf_jax.study import run_dir, targets
from safevf_jax.study.intervals import fmt_ci, mean_ci

PHASES = ("lss", "tlss", "sacpa")


def _per_seed(phase: dict, n_seeds: int) -> dict:
    """The entries of a phase that hold one number (or None) per seed."""
    return {
        name: values
        for name, values in phase.items()
        if isinstance(values, list)
        and len(values) == n_seeds
        and all(v is None or isinstance(v, int | float) for v in values)
    }


def overlap(a, b) -> bool | None:
    """Whether the two entries' 95 % intervals over seeds overlap (None where
    one has no value)."""
    ca, cb = mean_ci(a), mean_ci(b)
    if ca is None or cb is None:
        return None
    return ca[1] <= cb[2] and cb[1] <= ca[2]


def _machine(results: dict) -> str:
    p = results.get("provenance", {})
    isa = p.get("cpu_isa")
    return (
        f"{p.get('cpu', '?')}, {p.get('device_count', '?')} devices, "
        f"commit {str(p.get('commit'))[:7]}, instruction sets "
        + ("not recorded" if isa is None else f"{len(isa.split())}")
    )


def rows(committed: Path, rerun: Path) -> tuple[list[str], bool]:
    """The markdown lines of the comparison, and whether the two runs agree:
    every differing entry's intervals overlap. Raises ``RunDirError`` for a
    folder that is not a run folder, and ValueError for two runs of different
    envs or seeds."""
    a, b = run_dir.read_results(committed), run_dir.read_results(rerun)
    if a["config"]["env"] != b["config"]["env"]:
        raise ValueError(
            f"{str(rerun)!r} is a {b['config']['env']} run, {str(committed)!r} a "
            f"{a['config']['env']} one: a rerun must be of the same study"
        )
    seeds_a, seeds_b = run_dir.seeds_of(a), run_dir.seeds_of(b)
    if seeds_a != seeds_b:
        raise ValueError(
            f"{str(rerun)!r} has seeds (base, count) {seeds_b}, {str(committed)!r} "
            f"{seeds_a}: a rerun must use the same seeds"
        )
    n_seeds = seeds_a[1]
    lines = [
        f"Committed: {_machine(a)}. Rerun: {_machine(b)}.",
        "",
        "| phase | per-seed entries in both | equal to the bit | differing, intervals overlap |",
        "|---|---|---|---|",
    ]
    differing = []
    for phase in PHASES:
        if phase not in a or phase not in b:
            continue
        ea, eb = _per_seed(a[phase], n_seeds), _per_seed(b[phase], n_seeds)
        shared = sorted(set(ea) & set(eb))
        equal = [n for n in shared if json.dumps(ea[n]) == json.dumps(eb[n])]
        diff = [n for n in shared if n not in equal]
        overlaps = [overlap(ea[n], eb[n]) for n in diff]
        lines.append(
            f"| {phase} | {len(shared)} | {len(equal)} | {len(diff)} "
            f"({sum(o is True for o in overlaps)} overlap) |"
        )
        differing += [(phase, n, ea[n], eb[n], o) for n, o in zip(diff, overlaps, strict=True)]
    if not differing:
        return [*lines, "", "Bit for bit: every shared per-seed entry is equal to the bit."], True
    lines += [
        "",
        "| phase | entry | committed | rerun | intervals overlap |",
        "|---|---|---|---|---|",
    ]
    for phase, name, va, vb, o in differing:
        said = "n/a" if o is None else ("yes" if o else "**no**")
        lines.append(f"| {phase} | {name} | {fmt_ci(va)} | {fmt_ci(vb)} | {said} |")
    return lines, all(o is not False for *_, o in differing)


def command(results: dict, out: Path, safety_checkpoint: str | None = None) -> list[str]:
    """The arguments after ``python`` that rerun ``results``'s run into a new
    run folder under ``out``: its recorded command with ``--out`` replaced, and
    ``--safety-checkpoint`` replaced where ``safety_checkpoint`` is given.
    ValueError where the run recorded no study command, or reads a checkpoint
    that is not here."""
    recorded = results.get("provenance", {}).get("command")
    words = shlex.split(recorded) if isinstance(recorded, str) else []
    if "-m" not in words or words.index("-m") + 1 >= len(words):
        raise ValueError(f"the run recorded no study command to rerun (command: {recorded!r})")
    i = words.index("-m")
    module, args = words[i + 1], _without(words[i + 2 :], "--out")
    if safety_checkpoint is not None:
        args = [*_without(args, "--safety-checkpoint"), "--safety-checkpoint", safety_checkpoint]
    elif "--safety-checkpoint" in args:
        path = args[args.index("--safety-checkpoint") + 1]
        if not Path(path).exists():
            raise ValueError(
                f"its command reads --safety-checkpoint {path!r}, which is not here: "
                "give --safety-checkpoint a run folder of the same LSS"
            )
    return ["-m", module, *args, "--out", str(out)]


def _without(args: list[str], flag: str) -> list[str]:
    """``args`` less ``flag`` and its value (as two words or as ``flag=value``)."""
    out, skip = [], False
    for word in args:
        if skip:
            skip = False
        elif word == flag:
            skip = True
        elif not word.startswith(flag + "="):
            out.append(word)
    return out


def report(committed: Path, rerun: Path, study_targets=()) -> tuple[list[str], bool, list[str]]:
    """``rows`` and, under them, each of ``study_targets`` judged on both runs:
    the markdown lines, whether the runs agree, and the targets whose verdict
    flips (a verdict that a rerun flips is not beyond doubt)."""
    lines, agree = rows(committed, rerun)
    verdicts, flipped = targets.verdict_rows(
        run_dir.read_results(committed), run_dir.read_results(rerun), study_targets
    )
    if verdicts:
        lines += ["", *verdicts, ""]
        lines.append(
            "No verdict flips."
            if not flipped
            else f"Verdicts that flip, so not beyond doubt: {', '.join(flipped)}."
        )
    return lines, agree, flipped
