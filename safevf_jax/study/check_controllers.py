"""The controllers that check a viability kernel by simulation in its env.

Each is ``state -> action`` in [-1, 1], for ``kernel_truth.survival``, and
each but LQR is made from an env's ``kernel_truth.KernelTruth``: the
greedy one reads V at every action's successor, the synthesis one V's slope
at the state, and the LQR one knows nothing of V, a witness independent of
the kernel.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.reachability import Kernel

# The actions of every sampled state, evenly over [-1, 1]: Q_V's, and the
# greedy controller's choices.
ACTIONS = np.linspace(-1.0, 1.0, 21, dtype=np.float32)
CONTROLLERS = ("greedy", "synthesis")


def greedy_controller(truth, kernel: Kernel, hold: int = 1):
    """The controller that takes the ``ACTIONS`` whose successor has the
    largest V. With ``hold`` > 1 the successor is where each action, held
    that many steps, leads (a failure on the way counts): the cart-pole's
    explicit Euler step advances positions with the old velocities, so after
    one step the force shows only in the velocities."""
    predict = truth.successors if truth.predict is None else truth.predict
    actions = jnp.asarray(ACTIONS)

    def one_step(state, action):
        nxt, failed = predict(state, action[None])
        return nxt[0], failed[0]

    def held(carry, _):
        states, failed = carry
        nxt, now = jax.vmap(one_step)(states, actions)
        return (nxt, failed | now), None

    def controller(state):
        nxt, failed = predict(state, actions)
        (nxt, failed), _ = jax.lax.scan(held, (nxt, failed), None, length=hold - 1)
        return actions[jnp.argmax(jnp.where(failed, -jnp.inf, kernel.value(nxt)))]

    return controller


def synthesis_controller(truth, kernel: Kernel):
    """Hamilton-Jacobi synthesis, the control that V's own Hamiltonian
    takes: the extreme action along sign(∇V(s) · ∂rate/∂a), with V's
    multilinear slope at the state, and no action where V is flat. Where the
    greedy controller compares V at successors a step away, this reads the
    slope at the state itself; it needs ``truth.rate``."""
    if truth.rate is None:
        raise ValueError(f"{truth.name}: the synthesis controller needs the kernel's rate")
    slope = jax.grad(lambda state: kernel.value(state[None])[0])
    gain = jax.jacfwd(truth.rate, argnums=1)
    return lambda state: jnp.sign(slope(state) @ gain(state, jnp.float32(0.0)))


def controller(name: str, truth, kernel: Kernel, hold: int = 1):
    """The ``CONTROLLERS`` called ``name`` (``hold`` is the greedy one's)."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller={name!r}: allowed {', '.join(CONTROLLERS)}")
    if name == "greedy":
        return greedy_controller(truth, kernel, hold)
    return synthesis_controller(truth, kernel)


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
