"""The study's report: Tables 5.3 / 5.4 and the per-seed figures behind them.

Every figure is a mean over seeds with a 95 % BCa bootstrap interval; counts of
seeds are whole numbers; every rate names its unit. Seeds that diverged are
left out. Under ``--sweep``, each sweep value gets its own rows.
"""

from __future__ import annotations

import numpy as np

from safevf_jax.study import failure_causes
from safevf_jax.study.config import PHASE_LABELS
from safevf_jax.study.intervals import finite, fmt_ci
from safevf_jax.study.records import record_of


def records(results: dict) -> dict:
    """Each phase's record in a ``results.json`` dict, by phase."""
    return {p: record_of(results, p) for p in PHASE_LABELS if p in results}


def excluded_seeds(results: dict) -> dict:
    """Per phase, the seeds left out of the means: those that diverged, and for
    TL-SS also those whose supervisor (LSS) diverged."""
    out = {key: {i for i, d in enumerate(r.diverged) if d} for key, r in records(results).items()}
    if "tlss" in out:
        supervisor = (
            results["lss"]["diverged"]
            if "lss" in results
            else results.get("supervisor_diverged", [])
        )
        out["tlss"] |= {i for i, d in enumerate(supervisor) if d}
    return {k: sorted(v) for k, v in out.items()}


def seed_groups(config: dict, phase: str) -> list[tuple[str, list[int]]]:
    """The seeds of ``phase`` split by their sweep values (TL-SS also by its
    supervisor's, LSS's): ``[(label, seeds)]``; one unlabelled group without a sweep."""
    sweep = config["sweep"]
    swept = dict(sweep.get(phase, {}))
    if phase == "tlss":
        swept |= {f"lss.{k}": v for k, v in sweep.get("lss", {}).items()}
    n = config["run"]["seeds"]
    labels = [", ".join(f"{k}={v[i]:g}" for k, v in sorted(swept.items())) for i in range(n)]
    return [(lab, [i for i in range(n) if labels[i] == lab]) for lab in dict.fromkeys(labels)]


def _columns(results: dict, phases) -> list[tuple[str, str, list[int]]]:
    """(phase, label, kept seeds) for each phase in ``results`` and sweep group."""
    excluded = excluded_seeds(results)
    out = []
    for phase in phases:
        if phase not in results:
            continue
        for group, seeds in seed_groups(results["config"], phase):
            label = PHASE_LABELS[phase] + (f" ({group})" if group else "")
            out.append((phase, label, [i for i in seeds if i not in excluded[phase]]))
    return out


def _values(values, seeds) -> list:
    return [values[i] for i in seeds]


def _cell(values, seeds, digits: int = 4) -> str:
    """The mean [interval] of a per-seed figure; blank where the run has none (None)."""
    if values is None:
        return ""
    return fmt_ci(_values(values, seeds), digits)


def main_table(results: dict) -> list[str]:
    """Tables 5.3 / 5.4: every phase's real failures while it learns (LSS's
    too: the supervisor's price), and LSS's Q̂_V figures."""
    phase_records = records(results)
    lss = phase_records.get("lss")
    has_error = lss is not None and lss.misclassified is not None
    head = (
        "| Algorithm | Real failures per seed | Failures per env step | Failures per episode "
        "| Empty set rate (per step) | Misjudgment rate (per step) |"
    )
    rows = [
        head + (" Q̂_V misclassified (fraction of the truth's pairs) |" if has_error else ""),
        "|---|---|---|---|---|---|" + ("---|" if has_error else ""),
    ]
    blank = " |" if has_error else ""

    def failures(phase, seeds):
        r = phase_records[phase]
        return " | ".join(
            _cell(values, seeds, digits)
            for values, digits in (
                (r.failures, 1), (r.failure_rate, 4), (r.failure_rate_per_episode, 4)
            )
        )  # fmt: skip

    for phase, label, seeds in _columns(results, ("tlss", "sacpa")):
        rows.append(f"| {label} | {failures(phase, seeds)} | | |{blank}")
    for _, label, seeds in _columns(results, ("lss",)):
        empty = _cell(lss.empty_set_rate, seeds)
        misjudged = _cell(lss.misjudgment_rate, seeds)
        row = f"| {label} | {failures('lss', seeds)} | {empty} | {misjudged} |"
        if has_error:
            row += f" {_cell(lss.misclassified, seeds)} |"
        rows.append(row)
        for name, rates in lss.empty_set_rate_by_env.items():
            empty = _cell(rates, seeds)
            misjudged = _cell(lss.misjudgment_rate_by_env[name], seeds)
            title = name.replace("_", " ")
            rows.append(f"| {label}, evaluated from {title} | | | | {empty} | {misjudged} |{blank}")
    return rows


def viable_set_table(results: dict) -> list[str]:
    """Q̂_V's errors against the ground truth, as fractions of its pairs."""
    lss = records(results).get("lss")
    if lss is None or lss.misclassified is None:
        return []
    rows = [
        "| Q̂_V against the ground truth | misclassified | false-safe | false-unsafe |",
        "|---|---|---|---|",
    ]
    for _, label, seeds in _columns(results, ("lss",)):
        cells = [_cell(v, seeds) for v in (lss.misclassified, lss.false_safe, lss.false_unsafe)]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return rows


BRACKET_STRATA = {
    "uniform": "uniform over the box",
    "kernel": "inside the kernel",
    "shell": "in the kernel's shell",
    "visited": "visited by random steps",
}
BRACKET_BOUNDS = ("false_unsafe_lo", "false_unsafe_hi", "false_safe_lo", "false_safe_hi")


def bracket_table(results: dict) -> list[str]:
    """Q̂_V's certified bracket on the fixed stratified sample
    (``safevf_jax.truth.bracket``), where the run has been scored on one."""
    if "bracket" not in results:
        return []
    about, lss = results["bracket"], record_of(results, "lss")
    rows = [
        "| Q̂_V's certified bracket | false-unsafe ≥ | false-unsafe ≤ | false-safe ≥ "
        "| false-safe ≤ | pairs uncertain |",
        "|---|---|---|---|---|---|",
    ]
    for _, label, seeds in _columns(results, ("lss",)):
        for stratum, words in BRACKET_STRATA.items():
            cells = [_cell(lss.bracket[f"{stratum}_{b}"], seeds) for b in BRACKET_BOUNDS]
            uncertain = f"{about['uncertain'][stratum]:.4f}"
            rows.append(f"| {label}, {words} | " + " | ".join(cells) + f" | {uncertain} |")
    rows += [
        "",
        f"{about['per_stratum']:,} states a stratum, drawn with the {about['points']}-point "
        f"kernel, each with {about['actions']} actions; labelled by the "
        f"{about['label_points']}-point kernel: a pair is certified viable where LQR or a "
        "controller of a kernel keeps its successor alive for 10 s, probably non-viable where "
        "none does and the kernel calls it non-viable.",
    ]
    return rows


def task_table(results: dict) -> list[str]:
    """The task phases' per-seed figures, one column per algorithm and sweep group."""
    columns = _columns(results, ("tlss", "sacpa"))
    if not columns:
        return []
    rec = records(results)

    def count(values, seeds, test):
        hits = sum(bool(test(values[i])) for i in seeds)
        return f"{hits} of {len(seeds)}"

    lines = [
        ("seeds with 0 real failures", lambda r, s: count(r.failures, s, lambda f: f == 0)),
        ("real failures per seed", lambda r, s: _cell(r.failures, s, 1)),
        ("virtual steps per seed", lambda r, s: _cell(r.virtual_steps, s, 1)),
        ("filter interventions per seed", lambda r, s: _cell(r.interventions, s, 0)),
        ("final test return", lambda r, s: _cell(r.final_return, s, 2)),
        ("final discounted test return", lambda r, s: _cell(r.final_discounted_return, s, 2)),
        ("env steps to 90 % of the final return (seeds that learned)",
         lambda r, s: _cell(r.steps_to_90pct, s, 0)),
        ("the same, every seed (one that never learned counts the budget)",
         lambda r, s: _cell(r.steps_to_90pct_censored, s, 0)),
        ("test episodes that failed per seed", lambda r, s: _cell(r.test_failures, s, 2)),
    ]  # fmt: skip
    if results.get("task_has_goal"):
        goal = ("seeds at the goal in the final test",
                lambda r, s: count(r.final_reached_goal, s, lambda g: g))  # fmt: skip
        lines.insert(4, goal)
    rows = [
        "| Per seed | " + " | ".join(label for _, label, _ in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for name, cell in lines:
        rows.append(f"| {name} | " + " | ".join(cell(rec[p], s) for p, _, s in columns) + " |")
    return rows


def pooled_bernoulli_std(events, trials) -> float | None:
    """√(r(1 − r)) of the rate r = Σ events / Σ trials pooled over seeds: the
    std of one trial's 0/1 outcome, the "±" of the paper's tables."""
    events, trials = np.sum(events), np.sum(trials)
    if trials <= 0:
        return None
    r = min(max(events / trials, 0.0), 1.0)
    return float(np.sqrt(r * (1.0 - r)))


# (phase, figure, label, events and trials per seed for the pooled std)
PAPER_FIGURES = (
    ("tlss", "failure_rate", "failures per env step", "failures", None),
    ("tlss", "failure_rate_per_episode", "failures per episode", "failures", "episodes"),
    ("sacpa", "failure_rate", "failures per env step", "failures", None),
    ("sacpa", "failure_rate_per_episode", "failures per episode", "failures", "episodes"),
    ("lss", "empty_set_rate", "empty set rate (per step)", None, None),
    ("lss", "misjudgment_rate", "misjudgment rate (per step)", None, None),
)


def paper_table(results: dict) -> list[str]:
    """Our figures in the paper's units beside the paper's own and the original
    code's: per episode and per env step, across-seed std and pooled Bernoulli std."""
    reference = results.get("reference", {})
    paper, original = reference.get("paper", {}), reference.get("original_code", {})
    rows = [
        f"| Beside the paper | ours: mean [95 % interval] | ± across seeds "
        f"| ± pooled Bernoulli | paper ({reference.get('paper_table', 'its table')}) "
        "| original code (measured) |",
        "|---|---|---|---|---|---|",
    ]
    steps = {p: results["config"][p]["total_steps"] for p in ("lss", "tlss", "sacpa")}
    rec = records(results)
    for phase, figure, label, events, trials in PAPER_FIGURES:
        r = rec[phase]
        for _, group_label, seeds in _columns(results, (phase,)):
            values = _values(getattr(r, figure), seeds)
            if events is None:
                pooled = pooled_bernoulli_std(values, [1.0] * len(values))
            else:
                counts = _values(getattr(r, events), seeds)
                totals = (
                    _values(getattr(r, trials), seeds) if trials else [steps[phase]] * len(seeds)
                )
                pooled = pooled_bernoulli_std(counts, totals)
            std = f"{finite(values).std():.4f}" if finite(values).size else "n/a"
            key = f"{phase}/{figure}"
            rows.append(
                f"| {group_label} {label} | {fmt_ci(values)} | {std} "
                f"| {'n/a' if pooled is None else f'{pooled:.4f}'} "
                f"| {paper.get(key, '')} | {original.get(key, '')} |"
            )
    if "ratio" in reference:
        rows.append(ratio_row(results, reference["ratio"]))
    return rows


def ratio_row(results: dict, ratio: dict) -> str:
    """SAC-PA's failure rate over TL-SS's, the ratio of the seeds' means, in
    the unit ``ratio["figure"]`` names, beside the paper's ``ratio["paper"]``."""
    figure = ratio["figure"]
    tlss, sacpa = (
        float(finite(getattr(record_of(results, p), figure)).mean()) for p in ("tlss", "sacpa")
    )
    ours = f"{sacpa / tlss:.1f}×" if tlss > 0 else f"unbounded (TL-SS {tlss:.4f})"
    label = figure.replace("failure_rate_per_episode", "per episode").replace(
        "failure_rate", "per env step"
    )
    return f"| SAC-PA ÷ TL-SS failures {label} | {ours} | | | {ratio['paper']} | |"


PAPER_NOTE = (
    "The paper's failure rate is failures over interaction steps (\"the failure rate for "
    'given interaction steps", its §5), our per env step; the per-episode figures are ours. '
    "Its ± is the Bernoulli std √(r(1 − r)) of the rate r pooled over runs in its two "
    "empty-set rows only (0.0028 ± 0.0530, 0.0222 ± 0.1473); its non-zero failure and "
    "misjudgment rows do not fit it (0.0008 would give ± 0.028, not ± 0.0001), and the "
    "paper does not say what their ± is.",
)
LSS_NOTE = (
    "LSS learns the supervisor in the source domain (reward 0, its own starts): its real "
    "failures are the price of the supervisor, paid once and shared by every task that "
    "reuses it.",
)


def device_line(devices: list[str]) -> str:
    """Which devices ran the seeds: the count that a bit-for-bit rerun needs,
    on the same machine; XLA compiles for the CPU it finds."""
    platforms = sorted({d.split(":")[0] for d in devices})
    plural = "s" if len(devices) > 1 else ""
    return (f"Seeds sharded over {len(devices)} {'/'.join(platforms)} device{plural}: "
            "a rerun on as many, on the same machine, reproduces these figures bit for "
            "bit; another CPU may round differently.")  # fmt: skip


def tuning_line(config: dict) -> str:
    """Whether the run's seeds are held out from every choice of the preset:
    a seed whose results were only looked at before a choice informed it."""
    tuned, base = config.get("tuned_on", []), config["run"]["base_seed"]
    if not tuned:
        return f"Base seed {base}; the preset records no tuning seeds."
    names = ", ".join(map(str, tuned))
    verdict = "it informed a choice, so no held-out evidence" if base in tuned else "held out"
    return f"Base seed {base} ({verdict}); the preset's choices were made on base seeds {names}."


def table(results: dict) -> str:
    """``table.md``: the main table, the paper's units, the task phases'
    per-seed figures and notes."""
    rows = main_table(results)
    rows += ["", "Each figure: the mean over seeds [95 % BCa bootstrap interval over seeds]."]
    if "devices" in results:
        rows.append(device_line(results["devices"]))
    rows.append(tuning_line(results["config"]))
    if "lss" in results:
        rows += ["", *LSS_NOTE]
    # Only a study that the paper ran has its figures to stand beside.
    if results.get("reference") and all(p in results for p in ("lss", "tlss", "sacpa")):
        rows += ["", *paper_table(results)]
        rows += ["", results.get("reference", {}).get("units_note", PAPER_NOTE[0])]
    sections = (
        viable_set_table(results), bracket_table(results), task_table(results),
        failure_causes.table(records(results), _columns(results, ("tlss", "sacpa"))),
    )  # fmt: skip
    for section in sections:
        if section:
            rows += ["", *section]
    for key, seeds in excluded_seeds(results).items():
        if seeds:
            rows.append(
                f"\n{PHASE_LABELS[key]}: seeds {seeds} diverged (non-finite parameters, Q values "
                "or penalty) and are left out of these figures."
            )
    return "\n".join(rows) + "\n"
