"""TrainConfig nested by concern: its parts, their own checks, and its flat names."""

import dataclasses
import json

import pytest

from safevf_jax import run_study
from safevf_jax.config import PATHS, TrainConfig
from safevf_jax.config_parts import PARTS, PenaltyConfig, SACConfig
from safevf_jax.studies import hovership


def other_than(value):
    """A value of ``value``'s type that differs from it."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, tuple):
        return (*value, 7)
    return value + 3


def test_every_field_is_reached_by_its_flat_name_and_by_its_path():
    for flat, dotted in PATHS.items():
        part, attr = dotted.split(".")
        default = getattr(getattr(TrainConfig(), part), attr)
        changed = other_than(default)
        by_flat, by_path = TrainConfig.of(**{flat: changed}), TrainConfig.of(**{dotted: changed})
        assert by_flat == by_path
        assert getattr(getattr(by_flat, part), attr) == changed != default
        # Only that one field moved.
        others = [p for p in PARTS if p != part]
        assert all(getattr(by_flat, p) == getattr(TrainConfig(), p) for p in others)
    assert len(PATHS) == sum(len(dataclasses.fields(c)) for c in PARTS.values())


def test_an_unknown_field_is_refused_by_name():
    for name in ("bogus", "sac.bogus", "penalty_lr.x", "nopart.lr"):
        with pytest.raises(ValueError, match=f"^'{name}' is not a TrainConfig field"):
            TrainConfig.of(**{name: 1})


def test_each_part_checks_its_own_fields_and_names_them_by_path():
    with pytest.raises(ValueError, match=r"^penalty\.lr=-1\.0: must be > 0$"):
        PenaltyConfig(lr=-1.0).validate()
    with pytest.raises(ValueError, match=r"^sac\.total_steps=0: must be a positive integer$"):
        SACConfig(total_steps=0).validate()
    with pytest.raises(ValueError, match=r"^sac\.total_steps=4999: must be a multiple of"):
        SACConfig(total_steps=4_999).validate()
    # The whole config runs every part's check: the bad part is named.
    with pytest.raises(ValueError, match=r"^penalty\.init=-2\.0: must be >= 0$"):
        TrainConfig.of(penalty_init=-2.0).validate()
    with pytest.raises(ValueError, match=r"^sac\.auto_alpha='no': must be true or false$"):
        TrainConfig.of(auto_alpha="no").validate()
    assert TrainConfig().validate() == TrainConfig()


def test_a_nested_dict_and_a_flat_one_read_as_the_same_config():
    cfg = TrainConfig.of(penalty_lr=0.5, hidden=(8, 8), critic_obs_scale=(2.0,), safety_filter=True)
    flat = cfg.to_dict()
    assert flat["penalty_lr"] == 0.5 and flat["hidden"] == [8, 8] and "penalty.lr" not in flat
    nested = {p: dataclasses.asdict(getattr(cfg, p)) for p in PARTS}
    assert TrainConfig.from_dict(flat) == TrainConfig.from_dict(nested) == cfg


def test_set_takes_a_path_or_a_flat_name_and_names_a_bad_value_by_its_path(capsys, tmp_path):
    base = ["--preset", "smoke", "--print-config", "--out", str(tmp_path)]
    printed = []
    for setting in ("lss.penalty.lr=0.25", "lss.penalty_lr=0.25"):
        assert run_study(hovership.SPEC, [*base, "--set", setting]) == 0
        printed.append(json.loads(capsys.readouterr().out))
    assert printed[0] == printed[1] and printed[0]["lss"]["penalty_lr"] == 0.25
    assert (
        run_study(hovership.SPEC, [*base, "--seeds", "3", "--sweep", "lss.sac.lr=1e-3,2e-3,3e-3"])
        == 0
    )
    assert json.loads(capsys.readouterr().out)["sweep"] == {"lss": {"lr": [1e-3, 2e-3, 3e-3]}}
    for setting in ("tlss.penalty.lr=-1", "tlss.penalty_lr=-1"):
        assert run_study(hovership.SPEC, [*base, "--set", setting]) == 2
        assert capsys.readouterr().err == "error: --set tlss.penalty.lr=-1.0: must be > 0\n"
    assert run_study(hovership.SPEC, [*base, "--set", "lss.sac.bogus=1"]) == 2
    assert capsys.readouterr().err == (
        "error: --set 'sac.bogus' is not a TrainConfig field (a flat name or PART.FIELD)\n"
    )
    assert not any(tmp_path.iterdir())
