"""The ground truth's controllers and sampling beyond one actuator, on a toy
with two: a point in the plane that sets its own velocity, (ẋ, ẏ) = force,
failing outside the square |x|, |y| ≤ 1. Standing still keeps every state of
the square alive, so its kernel is the square."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from safevf_jax.truth import checks, controllers, hj
from safevf_jax.truth.kernel import Kernel
from safevf_jax.truth.protocol import KernelTruth
from safevf_jax.truth.sampling import env_actions, successor_values


@dataclasses.dataclass(frozen=True)
class Params:
    speed: float = 1.0


def rate(state, force, params):
    return force * params.speed


def margin(state, params):
    return 1.0 - jnp.max(jnp.abs(state))


class Plane(KernelTruth):
    def step(self, carry, action):
        nxt = carry + self.dt * self.rate(carry, action)
        return nxt, jnp.max(jnp.abs(nxt)) > 1.0

    def start(self, key):
        return jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)


PROBLEM = hj.BoxProblem("plane", Params(), rate, margin, 1.0, (1.2, 1.2), "low", forces=2)
TRUTH = Plane(
    "plane", PROBLEM, lambda action, params: action, limits=(1.0, 1.0), dt=0.1, points=21,
    horizon=1.0, state_names=("x", "y"), lqr_weights=(1.0, 1.0), lqr_effort=1.0,
)  # fmt: skip


def square_kernel(points: int = 25) -> Kernel:
    """V = 1 - max(|x|, |y|), the square's own margin, on a grid over the box."""
    axis = np.linspace(-1.2, 1.2, points, dtype=np.float32)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    values = 1.0 - np.maximum(np.abs(x), np.abs(y))
    lo, hi = np.full(2, -1.2, np.float32), np.full(2, 1.2, np.float32)
    return Kernel(lo, hi, values, np.zeros(1), np.zeros(1), np.zeros(1), 0.0)


def test_one_actuator_keeps_its_21_actions_and_more_get_a_product_grid():
    assert controllers.action_grid(1) is controllers.ACTIONS
    grid = controllers.action_grid(2)
    assert grid.shape == (21**2, 2) and TRUTH.actions.shape == (441, 2)
    assert {tuple(corner) for corner in [(-1, -1), (1, 1), (0, 0)]} <= set(map(tuple, grid))
    assert controllers.action_grid(3).shape == (16**3, 3)
    assert controllers.action_grid(13).shape == (2**13, 13)
    assert env_actions(TRUTH).shape == (441, 2)


def test_the_greedy_controller_steers_away_from_the_nearest_wall():
    kernel = square_kernel()
    action = controllers.greedy_action(TRUTH, kernel, jnp.array([0.95, 0.0]))
    assert action.shape == (2,) and float(action[0]) == -1.0
    action = controllers.greedy_action(TRUTH, kernel, jnp.array([0.1, -0.95]))
    assert float(action[1]) == 1.0


def test_the_synthesis_controller_takes_the_extreme_action_along_the_slope():
    action = controllers.synthesis_action(TRUTH, square_kernel(), jnp.array([0.9, 0.2]))
    np.testing.assert_array_equal(np.asarray(action), [-1.0, 0.0])


def test_the_lqr_controller_of_two_forces_pushes_each_axis_home():
    # With unit weights the single integrator's LQR gain is the identity.
    np.testing.assert_allclose(np.asarray(TRUTH.lqr(jnp.array([0.5, -0.5]))), [-0.5, 0.5], 1e-5)
    np.testing.assert_array_equal(np.asarray(TRUTH.lqr(jnp.array([3.0, 0.0]))), [-1.0, 0.0])


def test_a_controller_of_the_kernel_keeps_the_square_alive():
    states = np.array([[0.95, 0.95], [-0.9, 0.3], [0.0, 0.0]], np.float32)
    for name in ("greedy", "synthesis", "lqr"):
        kernel = None if name == "lqr" else square_kernel()
        assert checks.survival(TRUTH, states, name, kernel, steps=50).all(), name


def test_q_v_scores_every_action_of_the_grid():
    values = np.asarray(successor_values(TRUTH, square_kernel(), jnp.array([[0.95, 0.0]])))
    assert values.shape == (1, 441)
    # An action that moves x out past the wall fails (V = -1); one that stops short does not.
    push = TRUTH.actions[:, 0]
    assert (values[0, push > 0.5] == -1.0).all() and (values[0, push < 0.5] > 0).all()


def test_the_hamilton_jacobi_kernel_of_two_forces_is_the_square():
    kernel = hj.solve_box(PROBLEM, 21, 1.0)
    inside = kernel.value(jnp.array([[0.0, 0.0], [0.8, -0.8], [-0.5, 0.7]]))
    outside = kernel.value(jnp.array([[1.1, 0.0], [0.0, -1.15]]))
    assert (np.asarray(inside) > 0).all() and (np.asarray(outside) <= 0).all()


def test_a_state_at_rest_is_built_by_coordinate_name():
    states = TRUTH.at_rest(y=np.array([0.5, -0.5], np.float32))
    np.testing.assert_array_equal(states, [[0.0, 0.5], [0.0, -0.5]])
    with pytest.raises(ValueError, match="no coordinate \\['theta'\\]"):
        TRUTH.at_rest(theta=np.zeros(2))
