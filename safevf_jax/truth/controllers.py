"""The controllers that check a viability kernel by simulation in its env.

Each gives an action in [-1, 1]^A at one state, for ``checks.survival``: a
scalar for one actuator, [A] beyond. The greedy one reads V at the successor
of each of its truth's ``actions``, the synthesis one V's slope at the state;
both take the kernel as an argument, so a jitted simulation compiles once for
every kernel of a grid shape. The LQR one is a ``KernelTruth``'s own, and
knows nothing of V: a witness independent of the kernel.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.action_search import MAX_GRID_ACTIONS
from safevf_jax.truth.kernel import Kernel

# The actions of every sampled state of a one-actuator env, evenly over
# [-1, 1]: Q_V's, and the greedy controller's choices.
ACTIONS = np.linspace(-1.0, 1.0, 21, dtype=np.float32)
# The controllers of V that a check may run; "lqr" also names the witness.
CONTROLLERS = ("greedy", "synthesis")


def action_grid(action_size: int) -> np.ndarray:
    """The actions a truth scores every state at, and the greedy controller
    chooses from: the 21 ``ACTIONS`` [21] for one actuator; beyond one, the
    product of an even grid over [-1, 1] on each axis [M, action_size], the
    finest that keeps M within ``MAX_GRID_ACTIONS`` (at most 21 and at least
    2 points per axis)."""
    if action_size == 1:
        return ACTIONS
    fits = int(MAX_GRID_ACTIONS ** (1.0 / action_size) + 1e-9)
    axis = np.linspace(-1.0, 1.0, max(2, min(len(ACTIONS), fits)), dtype=np.float32)
    grids = np.meshgrid(*[axis] * action_size, indexing="ij")
    return np.stack(grids, -1).reshape(-1, action_size)


def greedy_action(truth, kernel: Kernel, state, hold: int = 1):
    """The one of ``truth.actions`` whose successor has the largest V. With ``hold`` > 1
    the successor is where each action, held that many steps, leads (a
    failure on the way counts): the cart-pole's explicit Euler step advances
    positions with the old velocities, so after one step the force shows only
    in the velocities."""
    actions = jnp.asarray(truth.actions)

    def one_step(state, action):
        nxt, failed = truth.predict(state, action[None])
        return nxt[0], failed[0]

    def held(carry, _):
        states, failed = carry
        nxt, now = jax.vmap(one_step)(states, actions)
        return (nxt, failed | now), None

    nxt, failed = truth.predict(state, actions)
    (nxt, failed), _ = jax.lax.scan(held, (nxt, failed), None, length=hold - 1)
    return actions[jnp.argmax(jnp.where(failed, -jnp.inf, kernel.value(nxt)))]


def synthesis_action(truth, kernel: Kernel, state):
    """Hamilton-Jacobi synthesis, the control that V's own Hamiltonian takes:
    the extreme action along sign(∇V(s) · ∂rate/∂a), with V's multilinear
    slope at the state, and no action where V is flat. Where the greedy
    controller compares V at successors a step away, this reads the slope at
    the state itself."""
    slope = jax.grad(lambda s: kernel.value(s[None])[0])(state)
    gain = jax.jacfwd(truth.rate, argnums=1)(state, no_action(truth.action_size))
    return jnp.sign(slope @ gain)


def no_action(action_size: int):
    """The zero action: a scalar for one actuator, [action_size] beyond."""
    if action_size == 1:
        return jnp.float32(0.0)
    return jnp.zeros(action_size, jnp.float32)


def action(name: str, truth, kernel: Kernel | None, state, hold: int = 1):
    """The action at ``state`` of the controller called ``name``: one of
    ``CONTROLLERS`` (``hold`` is the greedy one's), or "lqr", which needs no
    kernel."""
    if name == "greedy":
        return greedy_action(truth, kernel, state, hold)
    if name == "synthesis":
        return synthesis_action(truth, kernel, state)
    if name == "lqr":
        return truth.lqr(state)
    raise ValueError(f"controller={name!r}: allowed {', '.join(CONTROLLERS)}, lqr")


def lqr_controller(rate, force_scale: float, weights, effort: float, action_size: int = 1):
    """``state -> action``: the LQR controller of ``rate(state, force)``
    linearised at the origin, state weights ``weights``, each force's weight
    ``effort``, every force saturated at ``force_scale`` (action ±1); a
    scalar action for one force, [action_size] beyond."""
    import scipy.linalg

    zero, force = jnp.zeros(len(weights)), no_action(action_size)
    a = np.asarray(jax.jacfwd(rate, 0)(zero, force), np.float64)
    b = np.asarray(jax.jacfwd(rate, 1)(zero, force), np.float64).reshape(len(weights), -1)
    q, r = np.diag(np.asarray(weights, np.float64)), effort * np.eye(action_size)
    gain = np.linalg.solve(r, b.T @ scipy.linalg.solve_continuous_are(a, b, q, r))
    gain = jnp.asarray(gain[0] if action_size == 1 else gain, jnp.float32)
    return lambda state: jnp.clip(-(gain @ state) / force_scale, -1.0, 1.0)
