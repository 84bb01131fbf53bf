"""A phase's record: its metrics declared once, and results.json's layout kept."""

import dataclasses
import json
from pathlib import Path

import pytest

from safevf_jax.study import failure_causes
from safevf_jax.study.records import LSSRecord, TaskRecord

RUNS = Path(__file__).resolve().parents[1] / "docs/runs"
SHIELD = RUNS / "pointmass-heldout-shield"  # TL-SS with its forensics, an exact Q_V
BRACKETED = RUNS / "cartpole-paper-heldout-plain"  # LSS scored against a truth, and bracketed


def test_a_family_is_one_key_per_name_and_reads_back_as_its_field():
    results = json.loads((SHIELD / "results.json").read_text())
    tlss = TaskRecord.from_json(results["tlss"])
    assert tlss.failures_by_cause["policy_learning"] == results["tlss"]["failures_policy_learning"]
    assert set(tlss.executed_false_safe_share) == {"warmup", "learning"}
    assert TaskRecord.from_json(results["sacpa"]).cause_q_median == {}
    bracketed = json.loads((BRACKETED / "results.json").read_text())["lss"]
    lss = LSSRecord.from_json(bracketed)
    assert lss.misclassified == bracketed["misclassified"]
    assert lss.bracket["uniform_false_safe_hi"] == bracketed["bracket_uniform_false_safe_hi"]
    assert len(lss.bracket) == 16 and lss.empty_set_rate_by_env.keys() == {"noisy_starts"}
    # A changed family value is written under its key, and only there.
    changed = dataclasses.replace(tlss, cause_q_median={"warmup": [1.0]})
    written = changed.to_json()
    assert written["cause_q_median_warmup"] == [1.0] and "cause_q_median_learning" not in written


def test_a_key_no_field_declares_and_a_missing_metric_are_refused_by_name():
    results = json.loads((SHIELD / "results.json").read_text())
    with pytest.raises(ValueError, match="^TaskRecord has no metric 'fails'$"):
        TaskRecord.from_json({**results["tlss"], "fails": [0]})
    lss = json.loads((BRACKETED / "results.json").read_text())["lss"]
    entry = {k: v for k, v in lss.items() if k not in ("failures", "episodes")}
    with pytest.raises(ValueError, match="^LSSRecord lacks its metrics failures, episodes$"):
        LSSRecord.from_json(entry)


def test_every_metric_names_its_unit_and_meaning():
    for record in (LSSRecord, TaskRecord):
        for name, (unit, meaning) in record.metrics().items():
            assert unit and meaning, (record.__name__, name)


def test_the_certified_table_shows_only_the_columns_that_were_certified():
    # TL-SS certified, beside a SAC-PA column of the same failures uncertified.
    results = json.loads((RUNS / "hopper-heldout-shield" / "results.json").read_text())
    uncertified = {k: v for k, v in results["tlss"].items() if not k.startswith("certified_")}
    records = {"tlss": TaskRecord.from_json(results["tlss"])}
    records["sacpa"] = TaskRecord.from_json(uncertified)
    columns = [("tlss", "TL-SS", [0, 1]), ("sacpa", "SAC-PA", [0, 1])]
    rows = failure_causes.table(records, columns)
    heads = [r for r in rows if r.startswith("| Window |")]
    assert heads == [
        "| Window | Cause | TL-SS | SAC-PA |",
        "| Window | Certified cause | TL-SS |",
    ]
