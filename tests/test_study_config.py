"""The study config: one source of truth for --help, --print-config, --set,
--sweep and --resume."""

import dataclasses
import json

import jax
import numpy as np
import pytest
import tiny

from envs.cartpole import CartPole
from safevf_jax import load_learner, networks, run_study
from safevf_jax.config import PATHS, TrainConfig
from safevf_jax.config_parts import PARTS
from safevf_jax.studies import cartpole, hovership
from safevf_jax.study.config import StudyConfig, start_mismatch


def test_help_lists_every_train_config_field_with_its_value_and_meaning(capsys):
    with pytest.raises(SystemExit) as exit_:
        run_study(hovership.SPEC, ["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    for name, doc in TrainConfig.docs().items():
        line = next(line for line in text.splitlines() if line.split()[:1] == [PATHS[name]])
        assert doc in line, name
        lss, tlss, sacpa = (
            str(hovership.PAPER.phase(p).get(name)) for p in ("lss", "tlss", "sacpa")
        )
        assert line.split()[1] == name, line
        assert line.split()[2:5] == [lss, tlss, sacpa] or name == "hidden", line
    for flag in ("--seeds", "--base-seed", "--goal", "--eval-every", "--lss-fixed-start"):
        assert flag in text


def test_help_lists_the_fields_under_their_parts(capsys):
    with pytest.raises(SystemExit):
        run_study(hovership.SPEC, ["--help"])
    lines = [line.strip() for line in capsys.readouterr().out.splitlines()]
    headings = [
        next(i for i, line in enumerate(lines) if line.startswith(f"{part}: ")) for part in PARTS
    ]
    assert headings == sorted(headings)
    for part, start in zip(PARTS, headings, strict=True):
        end = min([h for h in headings if h > start], default=len(lines))
        below = {line.split()[0] for line in lines[start + 1 : end] if line}
        fields = {f"{part}.{f.name}" for f in dataclasses.fields(PARTS[part])}
        assert fields <= below, part


def test_print_config_is_the_resolved_config_as_json(capsys, tmp_path):
    argv = [
        "--preset", "smoke", "--seeds", "3", "--goal", "1.5", "--set", "task.alpha=0.3",
        "--set", "lss.hidden=[32,32]", "--set", "tlss.hidden=[32,32]",
        "--sweep", "lss.lr=1e-3,2e-3,3e-3", "--print-config", "--out", str(tmp_path),
    ]  # fmt: skip
    assert run_study(hovership.SPEC, argv) == 0
    printed = json.loads(capsys.readouterr().out)
    config = StudyConfig.from_dict(printed, hovership.HovershipTask)
    assert config.to_dict() == printed
    assert config.preset == "smoke" and config.run.seeds == 3 and config.task.goal == 1.5
    assert config.tlss.sac.alpha == config.sacpa.sac.alpha == 0.3 and config.lss.sac.alpha == 1.5
    assert config.lss.sac.hidden == (32, 32) and config.sacpa.sac.hidden == (64, 64)
    assert config.sweep == {"lss": {"lr": (1e-3, 2e-3, 3e-3)}}
    assert dataclasses.replace(config, sweep={}) != config
    # The rest is the smoke preset's, and no run folder was made.
    assert config.tlss.sac.total_steps == hovership.SMOKE.tlss.sac.total_steps
    assert not any(tmp_path.iterdir())


def test_set_reads_booleans_in_any_case_and_refuses_a_wrong_type(capsys, tmp_path):
    base = ["--preset", "smoke", "--print-config", "--out", str(tmp_path)]
    for text, value in (("false", False), ("FALSE", False), ("True", True)):
        assert run_study(hovership.SPEC, [*base, "--set", f"tlss.safety_filter={text}"]) == 0
        printed = json.loads(capsys.readouterr().out)
        assert printed["tlss"]["safety_filter"] is value
    for setting, allowed in (
        ("tlss.virtual_step=yes", "must be true or false"),
        ("lss.total_steps=1.5", "must be an integer"),
        ("lss.alpha=abc", "must be a number"),
        ("tlss.filter_fallback=3", "a string"),
    ):
        assert run_study(hovership.SPEC, [*base, "--set", setting]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and allowed in err[0] and setting.split("=")[0] in err[0]
    # A float field takes an integer, as a float.
    assert run_study(hovership.SPEC, [*base, "--set", "lss.alpha=2"]) == 0
    assert json.loads(capsys.readouterr().out)["lss"]["alpha"] == 2.0
    assert not any(tmp_path.iterdir())


def test_removed_flags_are_refused(capsys):
    assert run_study(hovership.SPEC, ["--lss-lr", "1e-3"]) == 2
    assert "unrecognized arguments: --lss-lr" in capsys.readouterr().err


@pytest.mark.slow
def test_each_seed_discounts_its_test_return_with_its_own_gamma(cartpole_run):
    run_dir = cartpole_run
    results = json.loads((run_dir / "results.json").read_text())
    env = CartPole(init_std=0.0, task_reward=True)
    step = jax.jit(env.step)
    act = jax.jit(networks.actor_deterministic)
    for phase in ("tlss", "sacpa"):
        actors = load_learner(run_dir, phase=phase).learner.actor
        for seed, gamma in enumerate(tiny.CARTPOLE_GAMMAS):
            actor = jax.tree.map(lambda x, s=seed: x[s], actors)
            # The test episode by hand: the task starts at rest, at most 50
            # steps, each reward discounted by γ^t, until the first terminal.
            state, rewards = env.reset(jax.random.PRNGKey(0)), []
            for _ in range(50):
                state = step(state, act(actor, state.obs))
                rewards.append(float(state.reward))
                if float(state.done):
                    break
            discounts = np.asarray(gamma) ** np.arange(len(rewards))
            assert results[phase]["final_return"][seed] == pytest.approx(sum(rewards), rel=1e-5)
            recorded = results[phase]["final_discounted_return"][seed]
            assert recorded == pytest.approx(float(discounts @ rewards), rel=1e-5)
            # The phase's own, un-swept γ of 0.99 gives another return.
            unswept = 0.99 ** np.arange(len(rewards)) @ rewards
            assert recorded != pytest.approx(float(unswept), rel=1e-3)
    assert results["config"]["sweep"]["tlss"] == {"gamma": [0.9, 0.5]}


@pytest.mark.slow
def test_the_smoke_presets_write_every_output(tmp_path):
    for module, files in (
        (hovership, ("reward.png", "viable_set.png", "viable_set_error.png")),
        (cartpole, ("reward.png",)),
    ):
        out = tmp_path / module.ENV_NAME
        assert (
            run_study(module.SPEC, ["--preset", "smoke", "--no-progress", "--out", str(out)]) == 0
        )
        (run_dir,) = out.iterdir()
        results = json.loads((run_dir / "results.json").read_text())
        assert results["complete"] and len(results["tlss"]["failures"]) == 4
        for name in ("results.json", "table.md", "study.json", *files):
            assert (run_dir / name).is_file(), name
        for phase in ("lss", "tlss", "sacpa"):
            assert (run_dir / "checkpoints" / phase / "config.json").is_file()
        assert sum(results["tlss"]["failures"]) < sum(results["sacpa"]["failures"])


def test_a_tl_ss_config_that_cannot_start_from_its_supervisor_is_named_by_field():
    lss = TrainConfig.of(hidden=(64, 64))
    assert start_mismatch(lss, lss.replace(lr=1.0, alpha=0.5)) is None
    wider = lss.replace(hidden=(128, 64))
    assert start_mismatch(lss, wider) == "hidden must match; lss [64, 64], tlss [128, 64]"
    assert start_mismatch(lss, lss.replace(hidden=[64, 64])) is None
    # How TL-SS reads the supervisor is the supervisor's own rule: TL-SS's own
    # critics may take another quantile.
    quantile = lss.replace(critic_ensemble=4, critic_quantile=0.25)
    assert start_mismatch(quantile, quantile.replace(critic_quantile=0.5)) is None
    scaled = lss.replace(critic_obs_scale=(2.0, 1.0))
    assert start_mismatch(scaled, lss) == ("critic_obs_scale must match; lss [2.0, 1.0], tlss []")
    assert TrainConfig.from_dict(scaled.to_dict()) == scaled
