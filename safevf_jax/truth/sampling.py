"""A study's ground truth: Q_V on a fixed sample of pairs, and the kernel's
slices.

From a ``KernelTruth``, ``sample_ground_truth`` gives Q_V = {(s, a): the
env's one-step successor of (s, a) does not fail and the kernel's V,
interpolated there, is positive} at states inside the kernel, in the shell
just outside it and where LSS's first random steps go. A ``GroundTruth`` is
what a study scores Q̂_V against, whether from a kernel or a brute-force grid.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax.truth.kernel import Kernel

# States just outside the kernel: V in (-SHELL, 0].
SHELL = 0.1


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """A ground-truth Q_V [n_obs, n_actions] at each pair of ``obs`` [n_obs,
    obs] and ``actions`` [n_actions, act] (env observations and actions). A
    grid's ``s_grid`` and ``a_grid`` (physical states and controls), when the
    pairs are one, also give the Q̂_V maps of metrics.npz and viable_set.png."""

    q_v: np.ndarray
    obs: jax.Array
    actions: jax.Array
    s_grid: np.ndarray | None = None
    a_grid: np.ndarray | None = None


def exact_q_v(viable_pair, states, actions, params=None) -> np.ndarray:
    """Q_V at every pair of ``states`` [n_s, obs] and ``actions`` [n_a, act]
    from an env's closed form ``viable_pair(state, action, params)``: bool
    [n_s, n_a]."""
    pair = jax.vmap(jax.vmap(viable_pair, (None, 0, None)), (0, None, None))
    return np.asarray(pair(jnp.asarray(states), jnp.asarray(actions), params))


def validate_truth_settings(points, horizon) -> None:
    """A ValueError naming ``--truth-points`` or ``--truth-horizon`` unless
    ``points`` is 0 (no ground truth) or an integer >= 5 and ``horizon`` at
    least a second."""
    if isinstance(points, bool) or not isinstance(points, int) or not (points == 0 or points >= 5):
        raise ValueError(f"--truth-points {points!r}: must be 0 (none) or an integer >= 5")
    if not horizon >= 1.0:
        raise ValueError(f"--truth-horizon {horizon!r}: must be >= 1 second")


@functools.partial(jax.jit, static_argnames="truth")
def successor_values(truth, kernel: Kernel, states, actions=None):
    """V at each (state, action)'s one-step successor in the env, -1 where it
    fails: [N, M]. ``states`` [N, d] float32; ``actions`` [M] (or [M, A]),
    by default the truth's own."""
    actions = truth.actions if actions is None else actions

    def one(state):
        nxt, failed = truth.successors(state, actions)
        return jnp.where(failed, -1.0, kernel.value(nxt))

    return jax.vmap(one)(states)


def uniform_rounds(truth, kernel: Kernel, rng, n: int, where: str):
    """Rounds of 100,000 states uniform over ``truth.limits``, each with V at
    them; after 100 rounds, a ValueError saying that fewer than ``n`` states
    lie ``where``."""
    half = np.asarray(truth.limits, np.float32)
    for _ in range(100):
        draws = rng.uniform(-half, half, (100_000, len(half))).astype(np.float32)
        yield draws, np.asarray(kernel.value(jnp.asarray(draws)))
    raise ValueError(f"fewer than {n} of 10,000,000 uniform {truth.name} states lie {where}: "
                     f"is the grid ({kernel.shape}) too coarse?")  # fmt: skip


def kernel_states(truth, kernel: Kernel, rng, n: int, inside: bool) -> np.ndarray:
    """``n`` states uniform over the kernel (``inside``) or over its shell
    just outside it, within ``truth.limits``."""
    found = []
    where = "inside the kernel" if inside else "in its shell"
    for draws, v in uniform_rounds(truth, kernel, rng, n, where):
        found.append(draws[v > 0 if inside else (v <= 0) & (v > -SHELL)])
        if sum(len(f) for f in found) >= n:
            return np.concatenate(found)[:n]


@functools.partial(jax.jit, static_argnames=("truth", "length"))
def random_episodes(truth, keys, length: int):
    """From each of ``keys``, an episode of ``length`` uniformly random
    actions from LSS's random start: its states [length, d] and whether it
    is still alive at each."""

    def episode(key):
        k_start, k_actions = jax.random.split(key)
        actions = jax.random.uniform(k_actions, (length,), minval=-1.0, maxval=1.0)

        def step(carry, action):
            env, alive = carry
            nxt, failed = truth.step(env, action)
            return (nxt, alive & ~failed), (truth.state(env), alive)

        _, (states, alive) = jax.lax.scan(step, (truth.start(k_start), jnp.bool_(True)), actions)
        return states, alive

    return jax.vmap(episode)(keys)


def visited_states(truth, rng, n: int, length: int = 1_000) -> np.ndarray:
    """``n`` states that LSS's first, uniformly random steps visit: episodes of
    random actions from its random starts, each until it fails."""
    episodes = max(n // 20, 1)
    keys = jax.random.split(jax.random.PRNGKey(int(rng.integers(2**31))), episodes)
    states, alive = random_episodes(truth, keys, length)
    pool = np.asarray(states)[np.asarray(alive)]
    return pool[rng.choice(len(pool), size=n, replace=len(pool) < n)]


def sample_ground_truth(truth, points: int, horizon: float) -> GroundTruth:
    """Q_V on a study's fixed sample of pairs: the truth's ``actions`` at each of
    1,000 states inside the kernel, 1,000 in the shell just outside it, where
    Q̂_V's errors lie, and 2,000 that LSS's random first steps visit; seeded,
    so every run scores the same pairs."""
    kernel = truth.kernel(points, horizon)
    rng = np.random.default_rng(0)
    states = np.concatenate([
        kernel_states(truth, kernel, rng, 1_000, True),
        kernel_states(truth, kernel, rng, 1_000, False),
        visited_states(truth, rng, 2_000),
    ])  # fmt: skip
    q_v = np.asarray(successor_values(truth, kernel, jnp.asarray(states, jnp.float32)) > 0)
    obs = jax.vmap(truth.observe)(jnp.asarray(states))
    return GroundTruth(q_v, obs, env_actions(truth))


def env_actions(truth) -> jax.Array:
    """The truth's ``actions`` as the env takes them: [M, A]."""
    return jnp.asarray(truth.actions).reshape(len(truth.actions), truth.action_size)


def slice_kernel(truth, kernel: Kernel, slice_x, theta, theta_dot) -> np.ndarray:
    """S_V on (θ, θ̇) slices, the cart at rest at each of ``slice_x``: bool
    [len(slice_x), θ, θ̇]."""
    th, th_dot = np.meshgrid(theta, theta_dot, indexing="ij")
    out = []
    for x in slice_x:
        states = truth.at_rest(x=np.full_like(th, x), theta=th, theta_dot=th_dot)
        out.append(np.asarray(kernel.value(jnp.asarray(states, jnp.float32))) > 0)
    return np.stack(out)
