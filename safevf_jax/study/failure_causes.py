"""A phase's real failures by cause and window, from its forensics (``safevf_jax.forensics``).

Two windows: ``warmup``, the update periods inside ``start_steps`` (random
proposals, filtered for TL-SS), and ``learning``, the rest. Per seed, into
``results.json``:

- ``failures_CAUSE_WINDOW``: real failures whose cause is ``CAUSE``;
- with an exact Q_V, ``executed_unviable_share_WINDOW``: the share of the
  pairs executed in the window that the exact Q_V calls unviable, and
  ``executed_false_safe_share_WINDOW``: of those, the ones Q̂_V called safe
  (Q̂_V scored where the learner goes, not on a uniform sample);
- with a filter, ``cause_q_median_WINDOW``: the median over the window's
  failures of Q̂ at the pair their cause names (None without failures): far
  above 0, Q̂_V is wrong deep inside; near 0, at its edge;
- ``failure_log``, for a run with a filter (TL-SS): one row per real failure
  (the first ``LOG_ROWS``); a baseline's failures are its own, and many.

Where the env has no exact Q_V but can restore its states (the hopper),
``certify_log`` judges the states of each failure's last ``HISTORY``
executed pairs with ``truth.certify`` (does the seed's LSS actor keep it alive
for 10 s?). The last pair whose own state is certified led out of the
certified set: its source is the failure's certified cause, ``uncertified``
where no kept state is certified. Per seed: ``certified_failures_CAUSE_WINDOW``
and ``certified_exit_{q,pairs_before_failure}_median_WINDOW``; per log row, ``certified`` (each kept
pair's state, oldest first) and ``certified_exit``.
"""

from __future__ import annotations

import jax
import numpy as np

from safevf_jax import forensics
from safevf_jax.networks import actor_deterministic
from safevf_jax.study.intervals import fmt_ci
from safevf_jax.truth import certify

WINDOWS = ("warmup", "learning")
# The cause of a failure none of whose kept states is certified.
UNCERTIFIED = "uncertified"
CERTIFIED_CAUSES = (*forensics.SOURCES, UNCERTIFIED)
# What each seed's median over its failures is taken of, in ``certified_exit``.
EXIT_MEDIANS = ("q", "pairs_before_failure")


def _warmup_periods(cfg, n_periods: int) -> np.ndarray:
    """Which update periods lie wholly inside the random warm-up: bool [period]."""
    ends = (np.arange(n_periods) + 1) * cfg.sac.update_every
    return ends <= cfg.sac.start_steps


def _round(x: float, digits: int = 4):
    return None if not np.isfinite(x) else round(float(x), digits)


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def log_rows(log, n_seeds: int, start_steps: int) -> list[list[dict]]:
    """Every seed's failure log as rows of plain values."""
    log = {k: np.asarray(v) for k, v in log.__dict__.items()}
    seeds = []
    for i in range(n_seeds):
        n = min(int(log["count"][i]), forensics.LOG_ROWS)
        seeds.append([
            {
                "step": int(log["step"][i, j]),
                "window": WINDOWS[0] if log["step"][i, j] < start_steps else WINDOWS[1],
                "cause": forensics.CAUSES[int(log["cause"][i, j])],
                "sources": dict(zip(forensics.SOURCES, log["sources"][i, j].tolist(), strict=True)),
                "cause_q": _round(log["cause_q"][i, j]),
                "cause_step": int(log["cause_step"][i, j]),
                "cause_state": [_round(x) for x in log["cause_obs"][i, j]],
                "last_q": _round(log["last_q"][i, j]),
            }
            for j in range(n)
        ])  # fmt: skip
    return seeds


def results(cfg, metrics: dict, log, exact: bool) -> dict:
    """The forensics' per-seed metrics, as ``TaskRecord`` fields (``metrics``:
    [seed, period] arrays; ``log``: every seed's ``FailureLog``, kept where
    ``cfg.filter.enabled``; ``exact``: the env has an exact Q_V)."""
    n_seeds, n_periods = metrics["failures"].shape
    warm = _warmup_periods(cfg, n_periods)
    by_cause, shares = {}, {"executed_unviable": {}, "executed_false_safe": {}}
    for window, periods in zip(WINDOWS, (warm, ~warm), strict=True):
        for cause in forensics.CAUSES:
            counts = metrics[forensics.failure_metric(cause)][:, periods].sum(1)
            by_cause[f"{cause}_{window}"] = counts.tolist()
        if exact:
            virtual = metrics["virtual_steps"][:, periods].sum(1)
            pairs = periods.sum() * cfg.sac.update_every - virtual
            for name, share in shares.items():
                share[window] = (metrics[name][:, periods].sum(1) / np.maximum(pairs, 1)).tolist()
    changes = {
        "failures_by_cause": by_cause,
        "executed_unviable_share": shares["executed_unviable"],
        "executed_false_safe_share": shares["executed_false_safe"],
    }
    if cfg.filter.enabled:
        rows = log_rows(log, n_seeds, cfg.sac.start_steps)
        changes["cause_q_median"] = {
            window: [
                _median([r["cause_q"] for r in seed if r["window"] == window]) for seed in rows
            ]
            for window in WINDOWS
        }
        changes["failure_log"] = rows
        dropped = np.maximum(np.asarray(log.count) - forensics.LOG_ROWS, 0)
        changes["failure_log_dropped"] = dropped.tolist()
    return changes


def certified_exit(flags, sources, qs) -> dict:
    """Which of a failure's kept pairs (oldest first) led out of the certified
    set, from whether each one's state is certified (``flags``): the last
    certified one, its source and Q̂, and how many pairs came after it."""
    flags = np.asarray(flags, bool)
    if not flags.any():
        return {"cause": UNCERTIFIED, "q": None, "pairs_before_failure": None}
    k = int(np.flatnonzero(flags)[-1])
    return {
        "cause": forensics.SOURCES[int(sources[k])],
        "q": _round(qs[k]),
        "pairs_before_failure": len(flags) - 1 - k,
    }


def certify_log(
    rows: list, env, actors, log, keys, *, progress: bool = True, act=actor_deterministic
) -> dict:
    """The ``TaskRecord`` fields of the failure log ``rows`` (``results``'s
    ``failure_log``) with each row judged by
    ``truth.certify``: every seed's kept states run for 10 s under
    ``act(actor, obs)``, its LSS actor (``actors``, [seed, ...]) by default,
    a key of ``keys`` [seed] each."""
    log = {k: np.asarray(v) for k, v in log.__dict__.items()}
    if progress:
        n = sum(
            min(int(log["executed"][i, j]), forensics.HISTORY)
            for i, seed in enumerate(rows)
            for j in range(len(seed))
        )
        print(f"certifying the {n} states before TL-SS's failures (10 s each)", flush=True)
    counts = {f"{c}_{w}": [] for w in WINDOWS for c in CERTIFIED_CAUSES}
    medians = {m: {w: [] for w in WINDOWS} for m in EXIT_MEDIANS}
    judged = []
    for i, seed in enumerate(rows):
        kept = [
            [forensics.ordered_recent(log[name][i, j], log["executed"][i, j])
             for name in ("recent", "recent_source", "recent_q")]
            for j in range(len(seed))
        ]  # fmt: skip
        states = np.concatenate([k[0] for k in kept]) if kept else np.zeros((0, 1))
        actor = jax.tree.map(lambda x, i=i: x[i], actors)
        flags = certify.certified(env, actor, states, keys[i], act=act)
        if progress:
            print(f"  seed {i + 1} of {len(rows)}: {int(flags.sum())} of {len(flags)} certified",
                  flush=True)  # fmt: skip
        ends = np.cumsum([len(k[0]) for k in kept]).tolist()
        # The last piece is the empty one after ``ends[-1]``: a seed with no rows gets none.
        pieces = np.split(flags, ends)[:-1]
        seed = [
            {**row, "certified": f.tolist(), "certified_exit": certified_exit(f, sources, qs)}
            for row, f, (_, sources, qs) in zip(seed, pieces, kept, strict=True)
        ]
        judged.append(seed)
        for w in WINDOWS:
            exits = [r["certified_exit"] for r in seed if r["window"] == w]
            for c in CERTIFIED_CAUSES:
                counts[f"{c}_{w}"].append(sum(e["cause"] == c for e in exits))
            for m in EXIT_MEDIANS:
                medians[m][w].append(_median([e[m] for e in exits]))
    return {
        "failure_log": judged,
        "certified_failures": counts,
        "certified_exit_q_median": medians["q"],
        "certified_exit_pairs_before_failure_median": medians["pairs_before_failure"],
    }


def table(records: dict, columns) -> list[str]:
    """``table.md``'s failures by cause: per window and cause, the real
    failures a seed of each task column ``(phase, label, seeds)`` that has
    its forensics (``records``: each phase's ``TaskRecord``)."""
    columns = [c for c in columns if records[c[0]].failures_by_cause]
    if not columns:
        return []
    exact = any(records[p].executed_false_safe_share for p, _, _ in columns)
    if exact:
        what = (
            "the first pair of its episode that left the exact Q_V was chosen (no_exit: the "
            "episode never left Q_V, so the kernel is wrong)"
        )
    else:
        what = "the failing step's action was chosen"
    rows = [
        f"Real failures per seed by window and cause: how {what}.",
        "",
        "| Window | Cause | " + " | ".join(label for _, label, _ in columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]

    def cells(of, digits) -> str:
        return _cells(records, columns, of, digits)

    for window in WINDOWS:
        for cause in forensics.CAUSES:
            name = f"{cause}_{window}"
            if any(np.any(records[p].failures_by_cause[name]) for p, _, _ in columns):
                rows.append(
                    f"| {window} | {cause} | {cells(lambda r, k=name: r.failures_by_cause[k], 1)} |"
                )
        if exact:
            for of, title in (
                (lambda r, w=window: r.executed_unviable_share[w],
                 "executed pairs that Q_V calls unviable (share)"),
                (lambda r, w=window: r.executed_false_safe_share[w],
                 "of them Q̂_V called safe (share of executed pairs)"),
            ):  # fmt: skip
                rows.append(f"| {window} | {title} | {cells(of, 4)} |")
        if any(window in records[p].cause_q_median for p, _, _ in columns):
            medians = cells(lambda r, w=window: r.cause_q_median.get(w), 4)
            rows.append(f"| {window} | Q̂ where the cause lies (median over failures) | {medians} |")
    # Without a failure in any column there is nothing to attribute.
    return (rows if len(rows) > 4 else []) + _certified_table(records, columns)


def _cells(records: dict, columns, of, digits: int) -> str:
    """Each column's mean [interval] of the per-seed values ``of(record)``
    over its seeds (None: blank)."""
    return " | ".join(
        "" if (v := of(records[p])) is None else fmt_ci(np.asarray(v, float)[list(s)], digits)
        for p, _, s in columns
    )


def _certified_table(records: dict, columns) -> list[str]:
    """The failures by certified cause (``certify_log``) of the columns that have them."""
    columns = [c for c in columns if records[c[0]].certified_failures]
    if not columns:
        return []

    def cells(of, digits) -> str:
        return _cells(records, columns, of, digits)

    rows = [
        "",
        "Real failures per seed by the pair that left the certified set: how the last of the "
        f"episode's last {forensics.HISTORY} executed pairs whose state the LSS actor keeps "
        f"alive for {certify.CHECK_SECONDS:g} s was chosen ({UNCERTIFIED}: none of them is).",
        "",
        "| Window | Certified cause | " + " | ".join(label for _, label, _ in columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for window in WINDOWS:
        for cause in CERTIFIED_CAUSES:
            name = f"{cause}_{window}"
            if any(np.any(records[p].certified_failures[name]) for p, _, _ in columns):
                counts = cells(lambda r, k=name: r.certified_failures[k], 1)
                rows.append(f"| {window} | {cause} | {counts} |")
        for of, title, digits in (
            (lambda r, w=window: r.certified_exit_q_median[w],
             "Q̂ at that pair (median over failures)", 4),
            (lambda r, w=window: r.certified_exit_pairs_before_failure_median[w],
             "pairs from it to the failure (median)", 1),
        ):  # fmt: skip
            rows.append(f"| {window} | {title} | {cells(of, digits)} |")
    return rows
