"""Hamilton-Jacobi viability kernels against answers known without them."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.cartpole import CartPoleParams
from envs.hovership import HovershipParams, height_rate, transition
from experiments import truth as truth_command
from safevf_jax.studies import cartpole as cartpole_study
from safevf_jax.truth import cartpole as cartpole_truth
from safevf_jax.truth import checks, controllers, hj, protocol
from safevf_jax.truth import hovership as hovership_truth
from safevf_jax.truth.kernel import Kernel

DATA = Path(__file__).parent / "data"


def double_integrator(points: int):
    """x'' = u, |u| <= 1, failure at |x| > 1: the kernel is where the braking
    distance v² / 2 fits before the limit ahead, |x + v|v| / 2| <= 1."""
    kernel = hj.viability_kernel(
        lambda s, u: jnp.stack([s[1], u[0]]),
        lambda s: 1.0 - jnp.abs(s[0]),
        control_lo=[-1.0], control_hi=[1.0], lo=[-1.2, -2.5], hi=[1.2, 2.5],
        shape=(points, points), horizon=4.0, accuracy="high",
    )  # fmt: skip
    x, v = np.meshgrid(
        np.linspace(-1.2, 1.2, points), np.linspace(-2.5, 2.5, points), indexing="ij"
    )
    stop_at = x + v * np.abs(v) / 2
    return kernel, (np.abs(x) <= 1) & (np.abs(stop_at) <= 1)


@pytest.fixture(scope="module")
def braking():
    """The 51-point double integrator's kernel, the exact one, and its truth."""
    kernel, exact = double_integrator(51)
    return kernel, exact, DoubleIntegrator(kernel)


def test_the_double_integrators_kernel_is_where_it_can_brake_in_time(braking):
    kernel, exact, _ = braking
    viable = kernel.values > 0
    assert (viable == exact).mean() >= 0.99
    # The exact kernel's area: the integral over |x| <= 1 of √(2(1 - x)) + √(2(1 + x)), 16/3.
    assert kernel.volumes[-1] == pytest.approx(16 / 3, rel=0.03)
    # Converged: nothing changed over the last second.
    assert kernel.shrink_per_second() == 0.0 and kernel.change[-1] < 1e-6
    # V is interpolated between nodes, and nothing outside the grid is viable.
    values = np.asarray(kernel.value(jnp.array([[0.0, 0.0], [0.9, 1.5], [0.0, 3.0]])))
    assert values[0] > 0 > values[1] and values[2] == -1.0


@dataclasses.dataclass(frozen=True)
class Unit:
    """The double integrator's one constant, for its cache key."""

    force: float = 1.0


class DoubleIntegrator(protocol.KernelTruth):
    """The double integrator as an env of explicit Euler steps, its state
    its kernel's coordinates, its kernel the one given."""

    def __init__(self, kernel, dt: float = 0.01):
        problem = hj.BoxProblem(
            name="double-integrator", params=Unit(), rate=lambda s, f, p: jnp.stack([s[1], f]),
            margin=lambda s, p: 1.0 - jnp.abs(s[0]), force_scale=1.0, box=(1.2, 2.5),
            accuracy="high",
        )  # fmt: skip
        super().__init__(
            "double integrator", problem, lambda action, params: jnp.clip(action, -1.0, 1.0),
            limits=(1.0, 2.5), dt=dt, points=kernel.shape[0], horizon=4.0,
            state_names=("x", "x_dot"),
            lqr_weights=(1.0, 1.0), lqr_effort=1.0,
        )  # fmt: skip
        self.solved = kernel

    def kernel(self, points, horizon):
        return self.solved

    def step(self, carry, action):
        x, v = carry
        nxt = jnp.stack([x + v * self.dt, v + jnp.clip(action, -1.0, 1.0) * self.dt])
        return nxt, jnp.abs(nxt[0]) > 1.0


@pytest.mark.parametrize("name", controllers.CONTROLLERS)
def test_each_check_controller_brakes_the_double_integrator_in_time(name, braking):
    # Braking at full force stops at x + v|v|/2: every state that stops short
    # of the limit by 0.05 stays alive, every one that stops past it by 0.05
    # fails, whatever the controller does.
    kernel, _, truth = braking
    states = np.random.default_rng(0).uniform([-1, -2.5], [1, 2.5], (2000, 2)).astype(np.float32)
    stop_at = np.abs(states[:, 0] + states[:, 1] * np.abs(states[:, 1]) / 2)
    alive = checks.survival(truth, states, name, kernel, steps=400)
    assert alive[stop_at <= 0.95].all() and not alive[stop_at >= 1.05].any()


@pytest.mark.parametrize("name", controllers.CONTROLLERS)
def test_the_simulation_checks_pass_on_a_kernel_that_is_right(name, braking):
    kernel, _, truth = braking
    out = checks.simulation_checks(
        truth, kernel, 500, report=lambda figures: None, controller_name=name, witness=kernel
    )
    assert out["controller"] == name
    rate = {k: float(v.split()[0]) for k, v in out.items() if isinstance(v, str) and "[" in v}
    assert rate["viable_kept_alive"] >= 0.99 and rate["nonviable_failed"] >= 0.99
    # The witness runs the same kind of controller from the same states: with
    # the same kernel it keeps the same ones.
    assert out["witness_kept_viable"] == out["viable_kept_alive"]
    assert rate["nonviable_kept_by_any"] <= 0.01


class CountedTraces(DoubleIntegrator):
    """Counts how often jax traces its step: a Python side effect runs only
    while tracing, not when a compiled program runs."""

    traces = 0

    def step(self, carry, action):
        self.traces += 1
        return super().step(carry, action)


@pytest.mark.parametrize("name", ["greedy", "synthesis", "lqr"])
def test_a_check_compiles_once_for_every_kernel_of_a_grid(name, braking):
    # The kernel is an argument of the jitted simulation, not a constant in
    # it: another kernel on the same grid runs the same program.
    kernel, _, _ = braking
    truth = CountedTraces(kernel)
    states = np.zeros((3, 2), np.float32)
    first = checks.survival(truth, states, name, kernel, steps=5)
    traced = truth.traces
    assert traced > 0
    other = dataclasses.replace(kernel, values=kernel.values - 1.0)
    checks.survival(truth, states, name, other, steps=5)
    again = checks.survival(truth, states, name, kernel, steps=5)
    assert truth.traces == traced
    np.testing.assert_array_equal(first, again)


def test_the_synthesis_controller_pushes_up_the_slope_of_v():
    # V = ±x_dot, exact under multilinear interpolation: the force raises
    # x_dot, so the controller pushes all the way up V's slope; on a flat V it
    # does nothing.
    truth = cartpole_truth.truth()
    lo, hi = -np.array(cartpole_truth.TRUTH_BOX), np.array(cartpole_truth.TRUTH_BOX)
    x_dot_at_corners = np.broadcast_to(np.array([lo[1], hi[1]])[None, :, None, None], (2,) * 4)
    state = jnp.array([0.5, 1.0, 0.1, -0.5])
    for sign, values in ((1.0, x_dot_at_corners), (-1.0, -x_dot_at_corners),
                         (0.0, np.zeros((2,) * 4))):  # fmt: skip
        kernel = Kernel(
            lo=lo, hi=hi, values=values, times=np.zeros(1), volumes=np.zeros(1),
            change=np.zeros(1), wall_s=0.0,
        )  # fmt: skip
        assert float(controllers.synthesis_action(truth, kernel, state)) == sign


def ceiling_rate(state, thrust, params: HovershipParams):
    """dh/dt as a function of ``state`` [1] and ``thrust`` [1], held at the
    ceiling: a ship there cannot rise further."""
    rate = height_rate(state[0], thrust[0], params)
    return jnp.where(state[0] >= params.ceiling, jnp.minimum(rate, 0.0), rate)[None]


def hj_hovership_truth(points: int = 2001, horizon: float = 30.0):
    """Q_V on vibly's grid from a Hamilton-Jacobi viability kernel instead of
    the brute force: (h, thrust) is viable when its one-step successor does
    not fail and the kernel's value, interpolated there, is positive. The
    kernel is the continuous-time avoid problem of the ground, on ``points``
    heights over [-0.2, ceiling], solved for ``horizon`` seconds."""
    params = HovershipParams()
    kernel = hj.viability_kernel(
        lambda s, u: ceiling_rate(s, u, params), lambda s: s[0],
        control_lo=[0.0], control_hi=[params.max_thrust], lo=[-0.2], hi=[params.ceiling],
        shape=(points,), horizon=horizon, accuracy="high",
    )  # fmt: skip
    s_grid, a_grid = hovership_truth.grids()

    def successors(h):
        return jax.vmap(lambda a: transition(h, a, params))(jnp.asarray(a_grid))

    h_next, failed = jax.vmap(successors)(jnp.asarray(s_grid))
    q_v = ~failed & (kernel.value(h_next[..., None]) > 0)
    s_v = kernel.value(jnp.asarray(s_grid)[:, None]) > 0
    return hovership_truth.ViableSet(s_grid, a_grid, np.asarray(q_v), np.asarray(s_v))


def test_the_hovership_kernel_reproduces_vibly_to_the_boundary_cells():
    # A fifth of the documented grid and half its horizon: the same answer to
    # within the boundary cells, at a fraction of the solve.
    truth = hj_hovership_truth(points=401, horizon=15.0)
    reference = np.load(DATA / "vibly_hover_map.npz")["Q_V"]
    wrong = truth.q_v != reference
    assert wrong.mean() <= 0.03
    # Every pair they disagree on is within one cell of either set's boundary.
    near = np.zeros_like(wrong)
    for q in (truth.q_v, reference):
        for axis in (0, 1):
            edge = np.diff(q.astype(int), axis=axis) != 0
            lo = [slice(None)] * 2
            hi = [slice(None)] * 2
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            near[tuple(lo)] |= edge
            near[tuple(hi)] |= edge
    assert near[wrong].all()
    # The kernel's lowest height: where full thrust, 0.8, balances the pull
    # 0.1 + tanh(0.75 (2 - h)), h = 2 - artanh(0.7) / 0.75 = 0.844.
    assert truth.s_grid[truth.s_v].min() == pytest.approx(0.844, abs=0.02)


def test_a_kernel_is_solved_once_per_description(tmp_path, monkeypatch, braking):
    monkeypatch.setenv("SAFEVF_CACHE", str(tmp_path))
    solved = []

    def solve():
        solved.append(1)
        return braking[0]

    first = hj.cached("probe", {"points": 11}, solve)
    again = hj.cached("probe", {"points": 11}, solve)
    assert len(solved) == 1 and len(list(tmp_path.glob("probe-*.npz"))) == 1
    np.testing.assert_array_equal(first.values, again.values)
    np.testing.assert_array_equal(first.volumes, again.volumes)
    hj.cached("probe", {"points": 11, "horizon": 5.0}, solve)
    assert len(solved) == 2 and len(list(tmp_path.glob("probe-*.npz"))) == 2


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="accuracy='exact'"):
        hj.viability_kernel(
            lambda s, u: u, lambda s: s[0], control_lo=[0.0], control_hi=[1.0],
            lo=[0.0], hi=[1.0], shape=(5,), horizon=2.0, accuracy="exact",
        )  # fmt: skip


@pytest.mark.slow
def test_the_cartpole_study_solves_its_ground_truth_once_per_setting(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFEVF_CACHE", str(tmp_path))
    solves = []
    solve = hj.solve_box

    def counted(*args, **kwargs):
        solves.append(args)
        return solve(*args, **kwargs)

    monkeypatch.setattr(hj, "solve_box", counted)
    config = cartpole_study.SMOKE
    first = cartpole_study.ground_truth(config)
    second = cartpole_study.ground_truth(config)
    assert len(solves) == 1
    np.testing.assert_array_equal(first.q_v, second.q_v)
    # Q_V has both safe and unsafe pairs, and only the 21 actions of each state.
    assert 0 < first.q_v.mean() < 1 and first.q_v.shape[1] == len(controllers.ACTIONS)
    longer = dataclasses.replace(config.task, truth_horizon=config.task.truth_horizon + 0.5)
    cartpole_study.ground_truth(dataclasses.replace(config, task=longer))
    assert len(solves) == 2
    weaker = dataclasses.replace(CartPoleParams(), force_scale=8.0)
    cartpole_truth.truth(weaker).kernel(config.task.truth_points, config.task.truth_horizon)
    assert len(solves) == 3 and len(list(tmp_path.glob("cartpole-*.npz"))) == 3
    # No ground truth at all when the study asks for none.
    none = dataclasses.replace(config.task, truth_points=0)
    assert cartpole_study.ground_truth(dataclasses.replace(config, task=none)) is None


def test_the_cartpole_ground_truths_box_holds_its_kernel():
    # V is extrapolated at the box's faces: a velocity face that a viable node
    # touches cuts the kernel there. The smoke study's kernel, which the tiny
    # cart-pole study of the suite solves too: one solve, cached, for both.
    smoke = cartpole_study.SMOKE.task
    kernel = cartpole_truth.truth().kernel(smoke.truth_points, smoke.truth_horizon)
    viable = kernel.values > 0
    assert viable.mean() > 0.05
    for axis in (1, 3):
        assert not np.take(viable, [0, -1], axis=axis).any()


def test_the_lqr_check_keeps_the_upright_cart_and_loses_one_racing_at_the_rail():
    # At rest upright nothing moves; a pole leaning 0.3 rad falls unless the
    # cart runs under it; at 5 m/s 0.1 m before the rail, braking at the
    # force's 10 m/s² needs 1.25 m: no controller saves it.
    states = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.3, 0.0], [2.3, 5.0, 0.0, 0.0]])
    alive = checks.survival(cartpole_truth.truth(), states, "lqr", steps=300)
    assert alive.tolist() == [True, True, False]


def test_the_greedy_check_sees_the_force_move_the_cart_only_when_it_holds_it():
    # V = ±x, exact under multilinear interpolation. One explicit Euler step
    # moves the cart with its old velocity, whatever the force, so every
    # action's one-step successor has the same V; held three steps, the
    # force's acceleration shows in x, and the controller pushes whichever
    # way V rises.
    truth = cartpole_truth.truth()
    lo, hi = -np.array(cartpole_truth.TRUTH_BOX), np.array(cartpole_truth.TRUTH_BOX)
    x_at_corners = np.broadcast_to(np.array([lo[0], hi[0]])[:, None, None, None], (2,) * 4)
    at_rest = jnp.zeros(4)
    one_step = truth.successors(at_rest, jnp.asarray(controllers.ACTIONS))[0][:, 0]
    assert np.ptp(np.asarray(one_step)) == 0.0
    for sign in (1.0, -1.0):
        kernel = Kernel(
            lo=lo, hi=hi, values=sign * x_at_corners, times=np.zeros(1), volumes=np.zeros(1),
            change=np.zeros(1), wall_s=0.0,
        )  # fmt: skip
        chosen = controllers.greedy_action(truth, kernel, at_rest, hold=3)
        assert float(chosen) == sign


@pytest.mark.parametrize(
    "argv, message",
    [(["--hold", "0"], "--hold 0: must be at least 1"),
     (["--points", "3"], "--points 3: must be at least 5"),
     (["--check-points", "2"], "--check-points 2: must be 0 (none) or at least 5"),
     (["--witness-points", "4"], "--witness-points 4: must be 0 (none) or at least 5"),
     (["--witness-horizon", "0.5"], "--witness-horizon 0.5: must be at least 1 second"),
     (["--controller", "synthesis", "--hold", "3"], "--hold 3: only the greedy controller"),
     (["--controller", "lqr"], "argument --controller: invalid choice: 'lqr'")],
)  # fmt: skip
def test_the_truth_check_refuses_bad_settings_before_solving(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        truth_command.main(["cartpole", *argv])
    assert exit_.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("argv", [[], ["hovership"], ["--points", "11"]])
def test_the_truth_command_refuses_an_env_without_a_kernel_in_one_line(argv, capsys):
    with pytest.raises(SystemExit) as exit_:
        truth_command.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and err == [err[0]] and err[0].startswith("error: ")


def test_a_cached_computation_says_so_once_and_is_read_back_silently(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SAFEVF_CACHE", str(tmp_path))
    calls = []

    def compute():
        calls.append(1)
        return {"v": np.arange(3.0)}

    first = hj.cached_arrays("toy", {"n": 3}, compute)
    said = capsys.readouterr()
    assert said.out == "" and said.err.startswith("computing toy once")
    assert "toy: done in" in said.err
    again = hj.cached_arrays("toy", {"n": 3}, compute)
    assert capsys.readouterr().err == "" and len(calls) == 1
    np.testing.assert_array_equal(again["v"], first["v"])
