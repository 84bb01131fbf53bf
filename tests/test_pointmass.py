"""The two-thruster point mass: its exact kernel, checked two ways, and its study."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import pointmass
from envs.pointmass import PointMass, PointMassParams
from safevf_jax import load_supervisor, run_study
from safevf_jax.studies import pointmass as study
from safevf_jax.truth import grid
from safevf_jax.truth import pointmass as pointmass_truth
from safevf_jax.truth.sampling import exact_q_v

PARAMS = PointMassParams()


def axis_step(s, a):
    """One axis of the point mass as a 2-D state, for the brute-force grid."""
    state = jnp.array([s[0], 0.0, s[1], 0.0])
    nxt, failed = pointmass.transition(state, jnp.array([a[0], 0.0]), PARAMS)
    return jnp.array([nxt[0], nxt[2]]), failed


@pytest.mark.parametrize("points, gap", [(81, 0.13), (161, 0.06)])
def test_the_grid_kernel_lies_inside_the_closed_form_and_closes_on_it(points, gap):
    # vibly's grid scheme is conservative: it may only miss viable states, and
    # fewer of them the finer it is.
    positions = np.linspace(-1.0, 1.0, points, dtype=np.float32)
    speeds = np.linspace(-2.0, 2.0, points, dtype=np.float32)
    actions = np.linspace(-1.0, 1.0, 21, dtype=np.float32)
    _, s_v = grid.compute_viable_set(axis_step, [positions, speeds], [actions])
    p, v = np.meshgrid(positions, speeds, indexing="ij")
    exact = np.asarray(pointmass.axis_viable(p, v, PARAMS))
    s_v = np.asarray(s_v)
    assert not (s_v & ~exact).any()
    assert (exact & ~s_v).mean() <= gap
    assert 0.6 < exact.mean() < 0.75


def braking(state):
    """Full braking that stops each axis exactly: the control that travels
    least, so it survives from every viable state and from no other."""
    return -jnp.clip(state[2:] / (PARAMS.max_accel * PARAMS.dt), -1.0, 1.0)


def test_braking_keeps_the_kernel_alive_and_fails_from_everywhere_else():
    rng = np.random.default_rng(3)
    states = np.concatenate(
        [rng.uniform(-1, 1, (4000, 2)), rng.uniform(-2, 2, (4000, 2))], axis=1
    ).astype(np.float32)

    def survives(state):
        def step(carry, _):
            s, alive = carry
            nxt, failed = pointmass.transition(s, braking(s), PARAMS)
            return (nxt, alive & ~failed), None

        (_, alive), _ = jax.lax.scan(step, (state, jnp.bool_(True)), None, length=100)
        return alive

    alive = np.asarray(jax.jit(jax.vmap(survives))(jnp.asarray(states)))
    kernel = np.asarray(pointmass.viable(states, PARAMS))
    assert 0.2 < kernel.mean() < 0.6
    np.testing.assert_array_equal(alive, kernel)


def test_the_env_fails_past_a_wall_and_its_failure_state_is_on_it():
    env = PointMass()
    state = env.reset_to(jnp.array([0.95, 0.2, 1.0, 0.0]))
    nxt = env.step(state, jnp.array([1.0, 0.0]))
    assert float(nxt.info["failed"]) == 1.0 and float(nxt.done) == 1.0
    np.testing.assert_allclose(env.failure_obs(state), [1.0, 0.2, 1.0, 0.0])
    inside = env.step(env.reset_to(jnp.zeros(4)), jnp.array([1.0, -1.0]))
    assert float(inside.info["failed"]) == 0.0
    np.testing.assert_allclose(inside.obs, [0.01, -0.01, 0.1, -0.1], atol=1e-7)


TINY = [
    "--preset", "smoke", "--seeds", "2", "--set", "all.total_steps=300", "--set",
    "all.hidden=(16,16)", "--set", "all.update_after=100", "--set", "lss.start_steps=300",
    "--set", "task.start_steps=100", "--eval-every", "100", "--eval-steps", "50", "--test-len",
    "50", "--no-progress", "--no-tensorboard",
]  # fmt: skip


@pytest.mark.slow
def test_the_study_scores_its_saved_supervisor_against_the_exact_kernel(tmp_path):
    assert run_study(study.SPEC, TINY + ["--out", str(tmp_path)]) == 0
    (run,) = tmp_path.iterdir()
    lss = json.loads((run / "results.json").read_text())["lss"]
    states, actions = pointmass_truth.truth_sample()
    q_v = exact_q_v(pointmass.viable_pair, states, actions)
    sup = load_supervisor(run)
    obs = np.repeat(states, len(actions), axis=0)
    acts = np.tile(actions, (len(states), 1))
    q_hat = np.asarray(sup.safe_mask(obs, acts)).reshape(2, *q_v.shape)
    for seed in range(2):
        wrong = q_hat[seed] != q_v
        assert lss["misclassified"][seed] == pytest.approx(wrong.mean(), abs=1e-6)
        assert lss["false_safe"][seed] == pytest.approx((q_hat[seed] & ~q_v).mean(), abs=1e-6)
    assert len(lss["empty_set_rate_spread"]) == 2


def test_a_grid_too_large_for_two_actuators_is_one_line_exit_2(tmp_path, capsys):
    argv = TINY + ["--out", str(tmp_path), "--set", "lss.action_search=grid"]
    assert run_study(study.SPEC, argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "lss: search.grid_size=161" in err
    assert "search.kind='sample'" in err
    assert not any(tmp_path.iterdir())


def test_a_study_without_a_paper_preset_starts_from_its_first(capsys):
    assert run_study(study.SPEC, ["--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["preset"] == "default"


@pytest.mark.parametrize("width", [0.1, 1.0])
def test_the_task_reward_has_its_width_and_the_best_return_is_bracketed(width):
    env = PointMass(goal=(0.8, 0.8), reward_width=width)
    reward, _ = env.task(jnp.array([0.5, 0.4, 0.0, 0.0]))
    assert float(reward) == pytest.approx(np.exp(-(0.3**2 + 0.4**2) / width), rel=1e-5)
    steps = study.DEFAULT.eval.test_len
    controller, bound = pointmass_truth.return_bounds(0.8, width, steps)
    # A braking PD controller earns within 2 % of what no policy can beat.
    assert 0.98 * bound < controller <= bound < steps


def test_the_shield_preset_is_the_committed_held_out_runs_config():
    runs = Path(__file__).resolve().parents[1] / "docs" / "runs"
    lss = json.loads((runs / "pointmass-heldout-lss-bellman" / "study.json").read_text())
    task = json.loads((runs / "pointmass-heldout-shield" / "study.json").read_text())
    preset = study.SHIELD.to_dict()
    assert lss["lss"] == preset["lss"]
    assert task["tlss"] == preset["tlss"] and task["sacpa"] == preset["sacpa"]
    assert task["task"] == preset["task"]
