"""A study's targets, and their verdicts on a run's per-seed figures.

A "≤" target is met only where the upper end of the figure's 95 % interval over
seeds meets it, missed where the lower end is past it, and otherwise not shown
either way; a "≥" target alike, mirrored. A bound on a certified bracket's
rate is a target on its upper bound (``bracket_..._hi``), judged the same way.
"""

from __future__ import annotations

import dataclasses

from safevf_jax.study.intervals import fmt_ci, mean_ci

MET, MISSED, NOT_SHOWN, NO_DATA = "met", "missed", "not shown", "no figure"


@dataclasses.dataclass(frozen=True)
class Target:
    phase: str
    metric: str
    bound: float
    at_most: bool = True

    @property
    def name(self) -> str:
        return f"{self.phase} {self.metric} {'≤' if self.at_most else '≥'} {self.bound:g}"

    def verdict(self, values) -> str:
        """The verdict on per-seed ``values`` (None entries left out)."""
        ci = mean_ci(values) if values is not None else None
        if ci is None:
            return NO_DATA
        _, lo, hi = ci
        if not self.at_most:
            lo, hi = -hi, -lo
        bound = self.bound if self.at_most else -self.bound
        if hi <= bound:
            return MET
        return MISSED if lo > bound else NOT_SHOWN


def values_of(results: dict, target: Target):
    """The target's per-seed figures in ``results`` (None: the run has none)."""
    return results.get(target.phase, {}).get(target.metric)


def verdict_rows(committed: dict, rerun: dict, targets) -> tuple[list[str], list[str]]:
    """The markdown table of each target's figure and verdict in both runs,
    and the names of the targets whose verdict differs where both have it."""
    lines = [
        "| target | committed | verdict | rerun | verdict |",
        "|---|---|---|---|---|",
    ]
    flipped = []
    for t in targets:
        a, b = values_of(committed, t), values_of(rerun, t)
        if a is None and b is None:
            continue
        va, vb = t.verdict(a), t.verdict(b)
        # A figure that only one run has (an output added since) flips nothing.
        if va != vb and NO_DATA not in (va, vb):
            flipped.append(t.name)
        shown = [fmt_ci(v) if v is not None else "" for v in (a, b)]
        lines.append(f"| {t.name} | {shown[0]} | {va} | {shown[1]} | {vb} |")
    return (lines if len(lines) > 2 else []), flipped
