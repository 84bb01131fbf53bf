"""The study's report: Tables 5.3 / 5.4 from the per-seed results, and the seeds left out."""

from __future__ import annotations

import numpy as np

from experiments.config import PHASE_LABELS


def mean_std(values) -> str:
    """Mean ± std over seeds, leaving out seeds without a value (None, NaN)."""
    v = np.asarray([np.nan if x is None else x for x in values], float)
    v = v[np.isfinite(v)]
    return f"{v.mean():.4f} ± {v.std():.4f}" if v.size else "n/a"


def excluded_seeds(results: dict) -> dict:
    """Per phase, the seeds left out of the means: those that diverged, and for
    TL-SS also those whose supervisor (LSS) diverged."""
    out = {}
    for key in PHASE_LABELS:
        if key in results:
            out[key] = {i for i, d in enumerate(results[key].get("diverged", [])) if d}
    if "tlss" in out:
        supervisor = (
            results["lss"]["diverged"]
            if "lss" in results
            else results.get("supervisor_diverged", [])
        )
        out["tlss"] |= {i for i, d in enumerate(supervisor) if d}
    return {k: sorted(v) for k, v in out.items()}


def table(results: dict) -> str:
    """Tables 5.3 / 5.4: failure rates of TL-SS and SAC-PA, LSS's Q̂_V metrics,
    mean ± std over the seeds that did not diverge."""
    excluded = excluded_seeds(results)

    def stat(key, name):
        values = list(results[key][name])
        for i in excluded[key]:
            values[i] = None
        return mean_std(values)

    has_error = "misclassified" in results.get("lss", {})
    head = "| Algorithm | Failure Rate | Empty Set Rate | Misjudgement Rate |"
    rows = [
        head + (" Q̂_V misclassified |" if has_error else ""),
        "|---|---|---|---|" + ("---|" if has_error else ""),
    ]
    blank = " |" if has_error else ""
    for key in ("tlss", "sacpa"):
        if key in results:
            rows.append(f"| {PHASE_LABELS[key]} | {stat(key, 'failure_rate')} | | |{blank}")
    if "lss" in results:
        row = f"| LSS | | {stat('lss', 'empty_set_rate')} | {stat('lss', 'misjudgment_rate')} |"
        rows.append(row + (f" {stat('lss', 'misclassified')} |" if has_error else ""))
    notes = ["", "Mean ± std over seeds. Failure rate: real failures per env step during learning."]
    for key in ("tlss", "sacpa"):
        if key in results:
            r = results[key]
            kept = [f for i, f in enumerate(r["failures"]) if i not in excluded[key]]
            notes.append(
                f"{PHASE_LABELS[key]}: failures per episode {stat(key, 'failure_rate_per_episode')}"
                f"; seeds with 0 failures {sum(f == 0 for f in kept)}/{len(kept)}"
                f"; virtual steps {stat(key, 'virtual_steps')}; final test return "
                f"{stat(key, 'final_return')}; steps to 90 % of final "
                f"{stat(key, 'steps_to_90pct')}."
            )
    for key, seeds in excluded.items():
        if seeds:
            notes.append(
                f"{PHASE_LABELS[key]}: seeds {seeds} diverged (non-finite parameters, Q values or "
                "penalty) and are left out of these means."
            )
    return "\n".join(rows + notes) + "\n"
