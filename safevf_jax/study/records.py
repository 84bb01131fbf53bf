"""What each phase returns: a record whose fields are its per-seed metrics.

Every metric is declared here once, with its unit and meaning. A field holds
one value per seed; a *family* field holds several such lists by name (the
bracket's bounds by stratum, the failures by cause and window), and is
written to ``results.json`` as one key per name, ``pattern.format(name)``.
``to_json`` writes the layout every run folder has; ``from_json`` reads it
back, and refuses a key that no field declares.
"""

from __future__ import annotations

import dataclasses

Seeds = list  # one value per seed


def metric(unit: str, meaning: str, *, optional: bool = False):
    """A per-seed metric; ``optional`` ones exist only in some runs (None: absent)."""
    return dataclasses.field(
        default=None if optional else dataclasses.MISSING,
        metadata={"unit": unit, "meaning": meaning},
    )


def family(pattern: str, unit: str, meaning: str):
    """Per-seed metrics by name, each kept under the key ``pattern.format(name)``."""
    return dataclasses.field(
        default_factory=dict, metadata={"unit": unit, "meaning": meaning, "pattern": pattern}
    )


class Record:
    """The JSON side of a phase's record."""

    def to_json(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if "pattern" in f.metadata:
                out |= {f.metadata["pattern"].format(k): v for k, v in value.items()}
            elif value is not None:
                out[f.name] = value
        return out

    @classmethod
    def from_json(cls, entry: dict):
        """The record of a ``results.json`` phase entry; raises ValueError
        naming a key that no field declares, or the metrics it lacks."""
        fields = dataclasses.fields(cls)
        plain = {f.name for f in fields if "pattern" not in f.metadata}
        families = sorted(
            (f for f in fields if "pattern" in f.metadata),
            key=lambda f: -len(f.metadata["pattern"]),
        )
        kwargs = {f.name: {} for f in families}
        for key, value in entry.items():
            if key in plain:
                kwargs[key] = value
                continue
            for f in families:
                prefix, _, suffix = f.metadata["pattern"].partition("{}")
                name = key[len(prefix) : len(key) - len(suffix)]
                if key.startswith(prefix) and key.endswith(suffix) and name:
                    kwargs[f.name][name] = value
                    break
            else:
                raise ValueError(f"{cls.__name__} has no metric {key!r}")
        missing = [name for name in cls.required() if name not in kwargs]
        if missing:
            raise ValueError(f"{cls.__name__} lacks its metrics {', '.join(missing)}")
        return cls(**kwargs)

    @classmethod
    def required(cls) -> list[str]:
        """The metrics every run has: the fields with no default."""
        return [
            f.name
            for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        ]

    @classmethod
    def metrics(cls) -> dict[str, tuple[str, str]]:
        """Each field's (unit, meaning)."""
        return {
            f.name: (f.metadata["unit"], f.metadata["meaning"]) for f in dataclasses.fields(cls)
        }


@dataclasses.dataclass(frozen=True, kw_only=True)
class LSSRecord(Record):
    """LSS: the supervisor's price in failures, and how good its Q̂_V is."""

    empty_set_rate: Seeds = metric(
        "per step", "evaluation steps at which Q̂_V calls no action safe in a viable state"
    )
    misjudgment_rate: Seeds = metric(
        "per step", "evaluation steps at which Q̂_V calls a state viable that fails"
    )
    empty_set_rate_by_env: dict = family(
        "empty_set_rate_{}", "per step", "empty_set_rate, evaluated on another env (by name)"
    )
    misjudgment_rate_by_env: dict = family(
        "misjudgment_rate_{}", "per step", "misjudgment_rate, evaluated on another env (by name)"
    )
    bracket: dict = family(
        "bracket_{}", "fraction of the stratum's pairs",
        "certified bounds on Q̂_V's errors, by STRATUM_BOUND (truth.bracket)",
    )  # fmt: skip
    final_penalty: Seeds = metric("penalty units", "the penalty p at the end")
    failures: Seeds = metric("failures", "real failures while learning")
    failure_rate: Seeds = metric("per env step", "failures / env steps")
    failure_rate_per_episode: Seeds = metric("per episode", "failures / episodes")
    episodes: Seeds = metric("episodes", "episodes while learning")
    diverged: Seeds = metric("bool", "non-finite parameters, Q values or penalty")
    misclassified: Seeds = metric(
        "fraction of the truth's pairs", "pairs Q̂_V and the truth disagree on", optional=True
    )
    rmse: Seeds = metric("Q units", "root mean square of Q̂_V's error against Q_V", optional=True)
    false_safe: Seeds = metric(
        "fraction of the truth's pairs", "pairs Q̂_V calls safe, the truth not", optional=True
    )
    false_unsafe: Seeds = metric(
        "fraction of the truth's pairs", "pairs Q̂_V calls unsafe, the truth safe", optional=True
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class TaskRecord(Record):
    """TL-SS or SAC-PA: failures while learning the task, and what it learned."""

    failures: Seeds = metric("failures", "real failures while learning")
    failure_rate: Seeds = metric("per env step", "failures / env steps")
    failure_rate_per_episode: Seeds = metric("per episode", "failures / episodes")
    episodes: Seeds = metric("episodes", "episodes while learning")
    virtual_steps: Seeds = metric("steps", "virtual steps: no safe action, a recorded failure")
    empty_set_events: Seeds = metric("steps", "steps at which the filter found no safe action")
    interventions: Seeds = metric("steps", "steps at which the filter replaced the proposal")
    final_return: Seeds = metric("return", "the last test episode's return")
    final_discounted_return: Seeds = metric(
        "return", "the last test episode's return, discounted with the seed's γ"
    )
    final_reached_goal: Seeds = metric("bool", "the last test episode reached the goal")
    test_failures: Seeds = metric("episodes", "test episodes that failed")
    steps_to_90pct: Seeds = metric(
        "env steps", "first test at 90 % of the final return (None: final return 0)"
    )
    steps_to_90pct_censored: Seeds = metric(
        "env steps", "steps_to_90pct, the budget where the seed never learned"
    )
    final_penalty: Seeds = metric("penalty units", "the penalty p at the end")
    diverged: Seeds = metric("bool", "non-finite parameters, Q values or penalty")
    failures_by_cause: dict = family(
        "failures_{}", "failures", "real failures by CAUSE_WINDOW (study.failure_causes)"
    )
    executed_unviable_share: dict = family(
        "executed_unviable_share_{}", "share of executed pairs",
        "executed pairs the exact Q_V calls unviable, by window",
    )  # fmt: skip
    executed_false_safe_share: dict = family(
        "executed_false_safe_share_{}", "share of executed pairs",
        "executed pairs the exact Q_V calls unviable and Q̂_V safe, by window",
    )  # fmt: skip
    cause_q_median: dict = family(
        "cause_q_median_{}", "Q units", "median Q̂ where each failure's cause lies, by window"
    )
    certified_failures: dict = family(
        "certified_failures_{}", "failures",
        "real failures by the pair that left the certified set, by CAUSE_WINDOW",
    )  # fmt: skip
    certified_exit_q_median: dict = family(
        "certified_exit_q_median_{}", "Q units", "median Q̂ at that pair, by window"
    )
    certified_exit_pairs_before_failure_median: dict = family(
        "certified_exit_pairs_before_failure_median_{}", "pairs",
        "median pairs from that pair to the failure, by window",
    )  # fmt: skip
    failure_log: Seeds = metric(
        "rows", "each kept failure's window, cause, step and Q̂ (forensics.FailureLog)",
        optional=True,
    )  # fmt: skip
    failure_log_dropped: Seeds = metric(
        "failures", "failures beyond the log's rows, not kept", optional=True
    )


RECORDS = {"lss": LSSRecord, "tlss": TaskRecord, "sacpa": TaskRecord}


def record_of(results: dict, phase: str):
    """The record of ``phase`` in a ``results.json`` dict."""
    return RECORDS[phase].from_json(results[phase])
