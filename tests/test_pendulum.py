"""Brax's inverted pendulum as a safe env, and its study at the smoke preset."""

import ast
import dataclasses
import json
import math
from pathlib import Path

import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

import envs
import safevf_jax
from envs import pendulum
from envs.pendulum import SafePendulum
from envs.safe_env import BACKENDS
from safevf_jax import load_supervisor, run_study
from safevf_jax.checkpoint import ChunkCheckpoints
from safevf_jax.studies import pendulum as study
from safevf_jax.truth import checks, hj
from safevf_jax.truth import pendulum as pendulum_truth

ROOT = Path(__file__).resolve().parents[1]


# Three rollouts of 2.4 s in one compiled program, (start, actions): full force
# one way from rest; coasting from x = 0.8 at 1 m/s towards the rail's end; a
# steady 0.3 from rest.
STEPS = 120
STARTS = jnp.array([[0.0, 0.0, 0.0, 0.0], [0.8, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
ACTIONS = jnp.stack([jnp.ones((STEPS, 1)), jnp.zeros((STEPS, 1)), jnp.full((STEPS, 1), 0.3)])
GOAL = 0.4
# The failure limits: the cart past |x| > 0.9 (10 cm inside the end stops at
# ±1), or the pole past 45°.
RAIL, THETA_LIMIT = 0.9, math.pi / 4


@pytest.fixture(scope="module")
def rollouts():
    """``(obs, failed, done, reward)`` [rollout, step] on the task env for
    x = 0.4, stepping on past failures."""
    env = SafePendulum(goal=GOAL)

    def run(start, actions):
        def body(state, action):
            state = env.step(state, action)
            return state, (state.obs, state.info["failed"], state.done, state.reward)

        return jax.lax.scan(body, env.reset_to(start), actions)[1]

    return jax.tree.map(np.asarray, jax.jit(jax.vmap(run))(STARTS, ACTIONS))


def test_registered_name_builds_the_mjx_pendulum():
    env = envs.make("safe_inverted_pendulum")
    assert isinstance(env, SafePendulum) and env.backend == "mjx"
    assert isinstance(brax.envs.get_environment("safe_inverted_pendulum"), SafePendulum)


# The default backend in the fast suite, the others with the slow tests.
@pytest.mark.parametrize(
    "backend",
    [b if b == "mjx" else pytest.param(b, marks=pytest.mark.slow) for b in BACKENDS],
)
def test_every_backend_steps_at_0_02_s(backend):
    env = SafePendulum(backend)
    assert float(env.env.dt) == pytest.approx(0.02)
    # A cart coasting at 1 m/s under an upright, resting pole, no force: one
    # env step moves it by about 1 m/s x 0.02 s (0.04 at Brax's default step).
    # Reset and step in one program: MJX's forward pass run op by op costs
    # more than compiling it.
    step = jax.jit(lambda obs: env.step(env.reset_to(obs), jnp.zeros(1)).obs)
    moved = step(jnp.array([0.0, 0.0, 1.0, 0.0]))[0]
    assert float(moved) == pytest.approx(0.02, rel=0.1)


def test_failure_is_the_only_terminal_and_brax_termination_is_off(rollouts):
    obs, failed, done, _ = rollouts
    expected = (np.abs(obs[..., 0]) > RAIL) | (np.abs(obs[..., 1]) > THETA_LIMIT)
    np.testing.assert_array_equal(failed, expected.astype(np.float32))
    np.testing.assert_array_equal(done, failed)
    assert failed.max(axis=1).tolist() == [1.0, 1.0, 1.0]
    # Full force tips the pole back past Brax's own 0.2 rad limit well before
    # it fails: Brax would have ended the episode there.
    first_fail = int(np.argmax(failed[0]))
    assert np.any(np.abs(obs[0, :first_fail, 1]) > 0.2)


def test_the_cart_fails_at_the_end_of_its_rail(rollouts):
    obs, failed, _, _ = rollouts
    # The coasting cart passes the rail limit before its pole leans 45°.
    first = int(np.argmax(failed[1]))
    assert abs(obs[1, first - 1, 0]) <= RAIL < abs(obs[1, first, 0])
    assert np.all(np.abs(obs[1, : first + 1, 1]) <= THETA_LIMIT)
    # Friction only slows it (|x_dot| <= 1 m/s), so after k steps of 0.02 s
    # x <= 0.8 + 0.02 k: 5 steps reach at most 0.9, and it fails on step 6 at
    # the earliest (index 5); a longer step would fail it sooner.
    assert np.abs(obs[1, : first + 1, 2]).max() <= 1.0
    assert first >= 5


def test_task_reward_is_eq_5_2_on_brax_observations(rollouts):
    obs, failed, _, reward = rollouts
    alive = np.cumsum(failed, axis=1) == 0
    obs, reward = obs[alive], reward[alive]
    x, theta = obs[:, 0], obs[:, 1]
    # Eq. 5.2 moved to the goal 0.4: upright pays 0.5 (1 + cos θ); the cart's
    # position pays x / 0.4 up to the goal, then falls from 1 at x = 0.4 to 0
    # at 0.4 + 0.5 with slope -2, 1 - 2 (x - 0.4) = 1.8 - 2x, and 0 elsewhere.
    ramp_up = (x >= 0.0) & (x <= GOAL)
    ramp_down = (x > GOAL) & (x <= 0.9)
    assert ramp_up.sum() > 10 and ramp_down.sum() >= 5
    position = np.where(ramp_up, x / GOAL, np.where(ramp_down, 1.8 - 2.0 * x, 0.0))
    np.testing.assert_allclose(reward, 0.5 * (1 + np.cos(theta)) + position, rtol=1e-5)
    # The safety task pays nothing.
    state = State(None, jnp.asarray(obs[0]), jnp.zeros(()), jnp.zeros(()))
    assert float(SafePendulum().reward_fn(state)) == 0.0


def test_closest_failure_obs_pushes_the_nearer_limit():
    near_rail = jnp.array([0.8, 0.1, 0.3, -0.2])
    np.testing.assert_allclose(
        pendulum.closest_failure_obs(near_rail), [RAIL, 0.1, 0.3, -0.2], rtol=1e-6
    )
    leaning = jnp.array([-0.2, -0.7, 0.0, 1.0])
    np.testing.assert_allclose(
        pendulum.closest_failure_obs(leaning), [-0.2, -THETA_LIMIT, 0.0, 1.0], rtol=1e-6
    )
    assert pendulum.is_failed(pendulum.closest_failure_obs(near_rail)) == jnp.bool_(False)


def test_random_starts_fill_the_start_box():
    env = SafePendulum(random_start=True)
    obs = jax.jit(jax.vmap(lambda k: env.reset(k).obs))(
        jax.random.split(jax.random.PRNGKey(3), 500)
    )
    box = np.array([0.8, 0.7, 1.0, 1.0])  # |x|, |theta|, |x_dot|, |theta_dot|
    assert np.all(np.abs(obs) <= box)
    assert np.all(np.abs(obs).max(axis=0) > 0.9 * box)
    # The box lies inside the failure limits (0.8 < 0.9, 0.7 < π/4 = 0.785):
    # no start has failed already.
    assert not np.any(jax.vmap(pendulum.is_failed)(obs))
    rest = jax.jit(SafePendulum().reset)(jax.random.PRNGKey(3)).obs
    assert np.all(np.abs(rest) <= 0.01)


def test_the_closed_form_model_is_the_compiled_mjx_model():
    params = pendulum.PendulumParams()
    model = SafePendulum().env.sys.mj_model
    np.testing.assert_allclose([params.cart_mass, params.pole_mass], model.body_mass[1:], rtol=1e-6)
    np.testing.assert_allclose([params.com_x, params.com_z], model.body_ipos[2][[0, 2]])
    np.testing.assert_allclose(params.pole_inertia, model.body_inertia[2][1], rtol=1e-6)
    np.testing.assert_allclose([params.damping] * 2, model.dof_damping)
    force = model.actuator_gear[0, 0] * model.actuator_ctrlrange[0, 1]
    assert params.force_scale == force and params.dt == model.opt.timestep


def test_the_closed_form_step_is_the_envs_step():
    # Random states within the limits and random actions: one step of the
    # MJX env and of ``pendulum.transition`` agree, and the continuous-time
    # rate is the finite difference of the step's velocities as dt -> 0.
    env = SafePendulum()
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    starts = jax.random.uniform(
        keys[0], (64, 4), minval=jnp.array([-0.85, -0.75, -3.0, -5.0]),
        maxval=jnp.array([0.85, 0.75, 3.0, 5.0]),
    )  # fmt: skip
    actions = jax.random.uniform(keys[1], (64,), minval=-1.0, maxval=1.0)
    env_next = jax.jit(jax.vmap(lambda s, a: env.step(env.reset_to(s), a[None]).obs))(
        starts, actions
    )
    params = pendulum.PendulumParams()
    mine, failed = jax.vmap(lambda s, a: pendulum.transition(s, a * params.force_scale))(
        starts, actions
    )
    np.testing.assert_allclose(mine, env_next, atol=2e-5)
    assert not failed.any()
    fine = dataclasses.replace(params, dt=1e-4)
    stepped = jax.vmap(lambda s, a: pendulum.transition(s, a * 300.0, fine)[0])(starts, actions)
    rates = jax.vmap(lambda s, a: pendulum.rate(s, a * 300.0))(starts, actions)
    np.testing.assert_allclose((stepped - starts)[:, 2:] / 1e-4, rates[:, 2:], rtol=0.02, atol=0.05)


def test_the_ground_truth_is_the_mjx_models_only():
    # The kernel solves the MJX model's closed form: another pipeline's
    # physics gets no Q̂_V scores rather than scores against another model.
    for backend in ("spring", "positional", "generalized"):
        task = dataclasses.replace(study.SMOKE.task, backend=backend)
        assert study.ground_truth(study.SMOKE.replace(task=task)) is None
    none = dataclasses.replace(study.SMOKE.task, truth_points=0)
    assert study.ground_truth(study.SMOKE.replace(task=none)) is None


def test_a_goal_off_the_rail_is_refused():
    with pytest.raises(ValueError, match="goal=0.8"):
        SafePendulum(goal=0.8)


def test_the_study_imports_only_the_public_api_its_truth_and_envs():
    tree = ast.parse((ROOT / "safevf_jax" / "studies" / "pendulum.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                top = alias.name.split(".")[0]
                assert top not in ("safevf_jax", "experiments"), alias.name
        elif isinstance(node, ast.ImportFrom):
            top = node.module.split(".")[0]
            assert top != "experiments", node.module
            if node.module == "safevf_jax.truth":
                assert [alias.name for alias in node.names] == ["pendulum"], node.module
            elif top == "safevf_jax":
                assert node.module == "safevf_jax", node.module
                for alias in node.names:
                    assert alias.name in safevf_jax.__all__, alias.name


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pendulum")
    assert run_study(study.SPEC, ["--preset", "smoke", "--no-progress", "--out", str(out)]) == 0
    (run_dir,) = out.iterdir()
    return run_dir


@pytest.mark.slow
def test_smoke_study_writes_every_output(smoke_run):
    results = json.loads((smoke_run / "results.json").read_text())
    assert results["complete"] and results["config"]["preset"] == "smoke"
    seeds = results["config"]["run"]["seeds"]
    lss = results["lss"]
    for key in ("empty_set_rate", "misjudgment_rate", "final_penalty"):
        assert len(lss[key]) == seeds and np.all(np.isfinite(lss[key]))
    # Q̂_V scored against the smoke preset's coarse HJ ground truth, per seed.
    for key in ("misclassified", "false_safe", "false_unsafe"):
        assert len(lss[key]) == seeds and all(0 <= v <= 1 for v in lss[key])
    for phase in ("tlss", "sacpa"):
        assert len(results[phase]["failures"]) == seeds
        assert np.all(np.isfinite(results[phase]["final_return"]))
    # SAC-PA explores from scratch: the pole falls in every seed.
    assert min(results["sacpa"]["failures"]) > 0
    figures = ("reward.png", "failures.png", "penalty.png", "viable_set_slices.png",
               "viable_set_error.png", "supervisor_error_vs_failures.png")  # fmt: skip
    for name in (*figures, "table.md"):
        assert (smoke_run / name).is_file(), name
    assert "Q̂_V against the ground truth" in (smoke_run / "table.md").read_text()
    # The certified bracket, per seed and stratum, on the preset's 8 states a stratum.
    assert results["bracket"]["per_stratum"] == 8
    for stratum in ("uniform", "kernel", "shell", "visited"):
        lo, hi = (np.asarray(lss[f"bracket_{stratum}_false_safe_{b}"]) for b in ("lo", "hi"))
        assert lo.shape == (seeds,) and np.all((0 <= lo) & (lo <= hi) & (hi <= 1))
    assert "LSS, uniform over the box" in (smoke_run / "table.md").read_text()
    with np.load(smoke_run / "metrics.npz") as m:
        assert m["lss/slices"].shape == (2, 51, 51)
        assert m["lss/slice_truth"].shape == (2, 51, 51) and m["lss/slice_truth"].any()
        assert m["lss/misclassified"].shape == (seeds, len(m["lss/eval_steps"]))
    supervisor = load_supervisor(smoke_run)
    assert supervisor.viable(np.zeros((3, 4), np.float32)).shape == (seeds, 3)


@pytest.mark.parametrize(
    "argv, message",
    [(["--goal", "0.8"], "--goal 0.8"), (["--backend", "warp"], "--backend 'warp'")],
)
def test_bad_task_settings_are_refused(tmp_path, capsys, argv, message):
    assert run_study(study.SPEC, ["--preset", "smoke", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_chunk_checkpoints_round_trip_mjx_states(tmp_path):
    # MJX's Data holds zero-size arrays (this model has no actuator
    # activations), which orbax alone refuses to write.
    env = SafePendulum(random_start=True)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(4), 3))
    sizes = [x.size for x in jax.tree.leaves(states)]
    assert 0 in sizes
    ckpt = ChunkCheckpoints(tmp_path / "ckpt", every_steps=1, keep=1)
    ckpt.save(7, states, {"step": np.arange(3)})
    like = jax.tree.map(jnp.zeros_like, states)
    steps, restored, record = ckpt.restore(like)
    assert steps == 7
    np.testing.assert_array_equal(record["step"], np.arange(3))
    for a, b in zip(jax.tree.leaves(states), jax.tree.leaves(restored), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_the_lqr_check_keeps_the_upright_pendulum_and_loses_one_racing_at_the_rail():
    # At rest upright nothing moves; a pole leaning 0.3 rad falls unless the
    # cart runs under it; at 4 m/s 5 cm before the rail, braking at the
    # motor's 19 m/s² needs 0.4 m: no controller saves it. The rollouts run
    # in the MJX env.
    states = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.3, 0.0, 0.0], [0.85, 0.0, 4.0, 0.0]])
    alive = checks.survival(pendulum_truth.truth(), states, "lqr", steps=150)
    assert alive.tolist() == [True, True, False]


@pytest.mark.slow
def test_the_pendulum_ground_truths_box_holds_its_kernel():
    kernel = hj.solve_box(pendulum_truth.truth_problem(), 11, 2.0)
    viable = kernel.values > 0
    assert viable.mean() > 0.02
    for axis in (2, 3):
        assert not np.take(viable, [0, -1], axis=axis).any()
