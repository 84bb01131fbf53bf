"""The controllers that check a viability kernel by simulation in its env.

Each gives an action in [-1, 1] at one state, for ``checks.survival``. The
greedy one reads V at every action's successor, the synthesis one V's slope
at the state; both take the kernel as an argument, so a jitted simulation
compiles once for every kernel of a grid shape. The LQR one is a
``KernelTruth``'s own, and knows nothing of V: a witness independent of the
kernel.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.truth.kernel import Kernel

# The actions of every sampled state, evenly over [-1, 1]: Q_V's, and the
# greedy controller's choices.
ACTIONS = np.linspace(-1.0, 1.0, 21, dtype=np.float32)
# The controllers of V that a check may run; "lqr" also names the witness.
CONTROLLERS = ("greedy", "synthesis")


def greedy_action(truth, kernel: Kernel, state, hold: int = 1):
    """The ``ACTIONS`` whose successor has the largest V. With ``hold`` > 1
    the successor is where each action, held that many steps, leads (a
    failure on the way counts): the cart-pole's explicit Euler step advances
    positions with the old velocities, so after one step the force shows only
    in the velocities."""
    actions = jnp.asarray(ACTIONS)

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
    gain = jax.jacfwd(truth.rate, argnums=1)(state, jnp.float32(0.0))
    return jnp.sign(slope @ gain)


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


def lqr_controller(rate, force_scale: float, weights, effort: float):
    """``state -> action``: the LQR controller of ``rate(state, force)``
    linearised at the origin, state weights ``weights``, force weight
    ``effort``, its force saturated at ``force_scale`` (action ±1)."""
    import scipy.linalg

    zero = jnp.zeros(len(weights))
    a = np.asarray(jax.jacfwd(rate, 0)(zero, 0.0), np.float64)
    b = np.asarray(jax.jacfwd(rate, 1)(zero, 0.0), np.float64)[:, None]
    q, r = np.diag(np.asarray(weights, np.float64)), np.array([[effort]])
    gain = np.linalg.solve(r, b.T @ scipy.linalg.solve_continuous_are(a, b, q, r))[0]
    gain = jnp.asarray(gain, jnp.float32)
    return lambda state: jnp.clip(-(gain @ state) / force_scale, -1.0, 1.0)
