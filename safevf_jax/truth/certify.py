"""Certifying states viable without a kernel: a controller keeps them alive in the simulator.

For an env with no kernel (the hopper), a state is **certified viable** when
its seed's LSS actor, acting deterministically, keeps it from failing for
``checks.CHECK_SECONDS``: a witness, as the bracket's controllers are for a
kernel. An uncertified state may still be viable, so a certificate bounds the
viable set from below and never proves a state non-viable.

The env restores a state from its ``snapshot(state)`` by
``restore(fresh_state, snapshot)``, steps ``dt`` seconds at a time, and flags
failure in ``state.info["failed"]``. Snapshots are of states an episode acts
from, never failures themselves.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax import networks
from safevf_jax.truth.checks import CHECK_SECONDS

# States are certified in batches of a multiple of this, so that seeds with
# different numbers of failures share one compiled simulation.
BATCH = 64


def can_certify(env) -> bool:
    """Whether ``env`` can be restored from its snapshots."""
    return all(callable(getattr(env, name, None)) for name in ("snapshot", "restore"))


@functools.partial(jax.jit, static_argnames=("env", "act", "steps"))
def _alive(env, act, actor, snapshots, keys, *, steps: int):
    def run(snapshot, key):
        start = env.restore(env.reset(key), snapshot)

        def body(carry, _):
            state, alive = carry
            nxt = env.step(state, act(actor, state.obs))
            return (nxt, alive & (nxt.info["failed"] == 0)), None

        (_, alive), _ = jax.lax.scan(body, (start, jnp.bool_(True)), None, length=steps)
        return alive

    return jax.vmap(run)(snapshots, keys)


def certified(
    env, actor, snapshots, key, *, seconds: float = CHECK_SECONDS, act=networks.actor_deterministic
) -> np.ndarray:
    """Whether ``act(actor, obs)`` (by default one seed's actor, acting
    deterministically) keeps each of ``snapshots`` [N, state] alive for
    ``seconds``: bool [N]. ``key`` only fills the fresh state that each
    snapshot is restored into."""
    snapshots = jnp.asarray(snapshots, jnp.float32)
    if not len(snapshots):
        return np.zeros((0,), bool)
    n = len(snapshots)
    padded = jnp.concatenate([snapshots, jnp.repeat(snapshots[:1], -n % BATCH, axis=0)])
    keys = jax.random.split(key, len(padded))
    return np.asarray(_alive(env, act, actor, padded, keys, steps=round(seconds / float(env.dt))))[
        :n
    ]
