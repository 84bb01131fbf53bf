"""Brax's hopper as a safe env (three actuators), and its study at the smoke preset."""

import json
import types
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.hopper import Hopper

import envs
from envs import hopper
from envs.hopper import SafeHopper
from envs.safe_env import quiet_model_load
from safevf_jax import forensics, load_supervisor, run_study
from safevf_jax.studies import hopper as study
from safevf_jax.study.failure_causes import CERTIFIED_CAUSES, WINDOWS

STANDING = np.array([1.25, 0.0, 0.0, 0.0, 0.0] + [0.0] * 6, np.float32)


def _pipeline_state(z=1.25, pitch=0.0, joint_speed=0.0):
    """The three fields of a Brax pipeline state that the fall rule reads."""
    pos = jnp.zeros((4, 3)).at[0, 2].set(z)
    q = jnp.array([0.0, z - 1.25, pitch, 0.0, 0.0, 0.0])
    qd = jnp.zeros(6).at[4].set(joint_speed)
    return types.SimpleNamespace(x=types.SimpleNamespace(pos=pos), q=q, qd=qd)


def test_building_the_env_does_not_warn_of_brax_pipelines():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        SafeHopper("generalized")
    assert not [w for w in caught if "Brax System" in str(w.message)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        Hopper(backend="generalized")
    assert [w for w in caught if "Brax System" in str(w.message)]


@pytest.mark.parametrize(
    "kwargs, falls",
    [
        ({}, False),
        ({"z": 0.71, "pitch": 0.19}, False),
        ({"z": 0.7}, True),
        ({"pitch": -0.2}, True),
        ({"joint_speed": 99.0}, False),
        ({"joint_speed": -100.0}, True),
    ],
)
def test_the_fall_rule_is_brax_height_pitch_and_state_range(kwargs, falls):
    assert bool(hopper.unhealthy(_pipeline_state(**kwargs))) is falls


def test_the_closest_failure_lowers_the_torso_or_tips_it_whichever_is_nearer():
    low = STANDING.copy()
    low[0], low[1] = 0.8, 0.05
    np.testing.assert_allclose(hopper.closest_failure_obs(jnp.asarray(low))[:2], [0.7, 0.05])
    tipped = STANDING.copy()
    tipped[0], tipped[1] = 1.2, -0.18
    np.testing.assert_allclose(hopper.closest_failure_obs(jnp.asarray(tipped))[:2], [1.2, -0.2])
    # Every other coordinate stays as it was.
    np.testing.assert_array_equal(hopper.closest_failure_obs(jnp.asarray(low))[2:], low[2:])


def test_the_study_learns_lss_from_wide_starts_and_the_task_from_standing():
    roles = study.make_envs(study.SMOKE)
    assert roles.safety.random_start and not roles.safety.task_reward
    assert not roles.task.random_start and roles.task.task_reward
    assert roles.task.action_size == 3 and roles.task.observation_size == 11
    assert isinstance(envs.make("safe_hopper"), SafeHopper)


def test_an_unknown_backend_is_one_line_exit_2(tmp_path, capsys):
    assert (
        run_study(study.SPEC, ["--preset", "smoke", "--backend", "warp", "--out", str(tmp_path)])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'warp'" in err and "generalized" in err
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_failure_and_reward_are_brax_own_unhealthy_and_forward_speed():
    with quiet_model_load():
        brax_env = Hopper(backend="generalized")
    env = SafeHopper("generalized", task_reward=True)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (8, 60, 3), minval=-1.0, maxval=1.0)
    keys = jax.random.split(jax.random.PRNGKey(2), 8)

    def run(e, key, acts):
        def body(s, a):
            s = e.step(s, a)
            return s, (s.done, s.reward, s.info.get("failed", s.done))

        return jax.lax.scan(body, e.reset(key), acts)[1]

    done, brax_reward, _ = jax.jit(jax.vmap(lambda k, a: run(brax_env, k, a)))(keys, actions)
    safe_done, reward, failed = jax.jit(jax.vmap(lambda k, a: run(env, k, a)))(keys, actions)
    # Brax's hopper ends an episode exactly where it is unhealthy; the safe
    # env flags failure there, and only there ends it.
    np.testing.assert_array_equal(np.asarray(failed), np.asarray(done))
    np.testing.assert_array_equal(np.asarray(safe_done), np.asarray(done))
    assert 0 < float(np.asarray(done).mean()) < 1
    # Brax's reward is forward speed + 1 for staying healthy - 0.001 |a|².
    ctrl = 1e-3 * np.sum(np.asarray(actions) ** 2, axis=-1)
    np.testing.assert_allclose(np.asarray(reward), np.asarray(brax_reward) - 1.0 + ctrl, atol=1e-4)


@pytest.mark.slow
def test_a_restored_snapshot_steps_as_the_state_it_was_taken_of():
    env = SafeHopper(random_start=True)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (20, 3), minval=-1.0, maxval=1.0)

    def run(state, acts):
        def body(s, a):
            s = env.step(s, a)
            return s, s.obs

        return jax.lax.scan(body, state, acts)

    @jax.jit
    def replay(key):
        mid, _ = run(env.reset(key), actions[:10])
        _, direct = run(mid, actions[10:])
        restored = env.restore(env.reset(jax.random.PRNGKey(7)), env.snapshot(mid))
        _, again = run(restored, actions[10:])
        return direct, again, env.snapshot(mid)

    direct, again, snapshot = replay(jax.random.PRNGKey(2))
    assert snapshot.shape == (12,)
    np.testing.assert_allclose(np.asarray(again), np.asarray(direct), atol=1e-5)


@pytest.mark.slow
def test_wide_starts_spread_the_angles_and_speeds_and_keep_the_height():
    env = SafeHopper(random_start=True)
    obs = np.asarray(jax.jit(jax.vmap(lambda k: env.reset(k).obs))(
        jax.random.split(jax.random.PRNGKey(0), 400)
    ))  # fmt: skip
    angles = np.abs(obs[:, 1:5]).max(axis=0)
    np.testing.assert_array_less(angles, hopper.START_ANGLES)
    assert np.all(angles > 0.9 * np.asarray(hopper.START_ANGLES))
    assert np.abs(obs[:, 5:]).max() <= hopper.START_SPEED
    np.testing.assert_allclose(obs[:, 0], hopper.START_HEIGHT, atol=0.01)
    standing = np.asarray(jax.jit(SafeHopper().reset)(jax.random.PRNGKey(0)).obs)
    assert np.abs(standing[1:]).max() <= 0.005


@pytest.mark.slow
def test_the_smoke_study_saves_a_supervisor_that_samples_three_actuators(tmp_path):
    argv = [
        "--preset", "smoke", "--set", "all.total_steps=300", "--set", "all.hidden=(16,16)",
        "--set", "all.update_after=100", "--set", "lss.start_steps=300", "--set",
        "task.start_steps=100", "--eval-every", "100", "--eval-steps", "50", "--test-len", "50",
        "--no-progress", "--no-tensorboard", "--out", str(tmp_path),
    ]  # fmt: skip
    assert run_study(study.SPEC, argv) == 0
    (run,) = tmp_path.iterdir()
    results = json.loads((run / "results.json").read_text())
    assert results["complete"] and len(results["tlss"]["failures"]) == 2
    # Every TL-SS failure is judged by the certifier, each in one cause.
    tlss = results["tlss"]
    certified = [
        sum(tlss[f"certified_failures_{c}_{w}"][i] for c in CERTIFIED_CAUSES for w in WINDOWS)
        for i in range(2)
    ]
    assert certified == tlss["failures"]
    for seed in tlss["failure_log"]:
        for row in seed:
            assert 0 < len(row["certified"]) <= forensics.HISTORY
            assert not row["certified"][-1] or row["certified_exit"]["pairs_before_failure"] == 0
    sup = load_supervisor(run)
    assert sup.search.kind == "sample" and sup.search.candidates == 64
    obs = jnp.asarray(np.stack([STANDING, STANDING]))
    safe = sup.viable(obs, key=jax.random.PRNGKey(0))
    assert safe.shape == (2, 2)


def test_the_failure_margin_is_one_standing_zero_on_the_fall_rule_and_negative_past_it():
    states = np.stack([STANDING] * 4)
    states[1, 0] = 0.8  # lowered: 0.1 m of the 0.55 m to the rule left
    states[2, 1] = 0.15  # pitched: 0.05 rad of the 0.2 rad left
    states[3, 0] = 0.6  # below the rule
    margin = np.asarray(jax.vmap(hopper.failure_margin)(jnp.asarray(states)))
    np.testing.assert_allclose(margin, [1.0, 0.1 / 0.55, 0.25, -0.1 / 0.55], rtol=1e-5)
    failures = jax.vmap(hopper.closest_failure_obs)(jnp.asarray(states[:3]))
    np.testing.assert_allclose(jax.vmap(hopper.failure_margin)(failures), 0.0, atol=1e-6)


def test_the_shield_preset_is_the_committed_held_out_runs_config():
    runs = Path(__file__).resolve().parents[1] / "docs" / "runs"
    lss = json.loads((runs / "hopper-heldout-lss-bellman" / "study.json").read_text())
    tlss = json.loads((runs / "hopper-heldout-shield" / "study.json").read_text())
    sacpa = json.loads((runs / "hopper-heldout-sacpa" / "study.json").read_text())
    preset = study.SHIELD.to_dict()
    assert lss["lss"] == preset["lss"] and tlss["tlss"] == preset["tlss"]
    assert sacpa["sacpa"] == preset["sacpa"] and tlss["task"] == preset["task"]
