"""``KernelTruth``: an env with a Hamilton-Jacobi viability kernel, as the
ground truth's sampling, checks and controllers see it.

States are the kernel's coordinates; a "carry" is whatever the env steps
(the state itself, or a Brax ``State``). The defaults suit an env that steps
its state itself; ``PhysicsEnvTruth`` is one made from a ``PhysicsEnv``. A
truth is hashed by identity: jitted checks take it as a static argument and
compile once per truth.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from safevf_jax.truth import hj
from safevf_jax.truth.controllers import action_grid, lqr_controller
from safevf_jax.truth.kernel import Kernel


class KernelTruth:
    """An env with a viability kernel, for its ground truth and checks.

    Args:
      name: the env, for messages.
      problem: the kernel's avoid problem, in force units.
      force_from_action: ``(action, params) -> force``, the env's map.
      limits: half-widths of the box the checks draw states from: the failure
        limits and the kernel's velocity bounds.
      dt: seconds per env step.
      points, horizon: the default grid's points per axis and seconds solved.
      state_names: the kernel's coordinates in order, by the names that
        ``at_rest`` takes (a cart-pole's ``x``, ``x_dot``, ``theta``,
        ``theta_dot``).
      lqr_weights, lqr_effort: the state and force weights of ``lqr``.

    A subclass supplies ``step`` and ``start``, and where the env steps more
    than its state, ``reset`` and ``state``.
    """

    def __init__(
        self,
        name: str,
        problem: hj.BoxProblem,
        force_from_action: Callable,
        *,
        limits,
        dt: float,
        points: int,
        horizon: float,
        state_names: tuple[str, ...],
        lqr_weights,
        lqr_effort: float,
    ):
        self.name = name
        self.problem = problem
        self.force_from_action = force_from_action
        self.limits = np.asarray(limits, np.float32)
        self.dt = float(dt)
        self.points = points
        self.horizon = horizon
        self.state_names = tuple(state_names)
        # One actuator per force; Q_V's actions and the greedy controller's.
        self.action_size = problem.forces
        self.actions = action_grid(self.action_size)
        self.lqr = lqr_controller(
            self.force_rate, problem.force_scale, lqr_weights, lqr_effort, self.action_size
        )

    def kernel(self, points: int, horizon: float) -> Kernel:
        """The kernel at ``points`` per axis over ``horizon`` seconds, solved
        once and cached."""
        return hj.box_kernel(self.problem, points, horizon)

    def at_rest(self, **coordinates):
        """States [...,  d] with the named coordinates (arrays of one shape,
        by ``state_names``) and every other coordinate 0: for a cart-pole,
        ``at_rest(x=..., theta=..., theta_dot=...)`` is the cart at rest."""
        unknown = set(coordinates) - set(self.state_names)
        if unknown:
            raise ValueError(
                f"{self.name}: no coordinate {sorted(unknown)}: has {self.state_names}"
            )
        zero = np.zeros_like(next(iter(coordinates.values())))
        return np.stack([coordinates.get(name, zero) for name in self.state_names], -1)

    def force_rate(self, state, force):
        """ds/dt under ``force``, the kernel's continuous-time dynamics."""
        return self.problem.rate(state, force, self.problem.params)

    def rate(self, state, action):
        """ds/dt under the env's ``action``, for the synthesis controller."""
        return self.force_rate(state, self.force_from_action(action, self.problem.params))

    def step(self, carry, action):
        """``(carry, failed)``: one env step."""
        raise NotImplementedError

    def start(self, key):
        """LSS's random start, a carry."""
        raise NotImplementedError

    def reset(self, state):
        """The env at ``state``, a carry."""
        return state

    def state(self, carry):
        return carry

    def observe(self, state):
        """The env's observation of ``state``."""
        return state

    def successors(self, state, actions):
        """``(next [M, d], failed [M])``: the env's one-step successors of
        ``state`` under each of ``actions`` [M] (or [M, A]), Q_V's."""
        carry = self.reset(state)
        nxt, failed = jax.vmap(lambda action: self.step(carry, action))(actions)
        return jax.vmap(self.state)(nxt), failed

    def predict(self, state, actions):
        """``successors`` as the greedy controller predicts them at every
        step of a simulation: a subclass may give a faster copy of the env."""
        return self.successors(state, actions)


class PhysicsEnvTruth(KernelTruth):
    """The truth of a ``PhysicsEnv`` (``envs.base``), whose physical state is
    the kernel's: stepped by its ``physics_step``, started by its
    ``initial_physics``, observed by its ``observe``."""

    def __init__(self, env, name: str, problem: hj.BoxProblem, force_from_action, **settings):
        super().__init__(name, problem, force_from_action, **settings)
        self.env = env

    def step(self, carry, action):
        return self.env.physics_step(carry, action)

    def start(self, key):
        return self.env.initial_physics(key)

    def observe(self, state):
        return self.env.observe(state)
