"""The TL-SS safety supervisor: the safe-action filter and the virtual step.

The supervisor is a frozen LSS critic; it calls (s, a) safe when its one Q
value there is above 0, its estimate of the viable set Q̂_V. That Q is ``q``
(a ``networks.QHat``): its members reduced by a quantile, 0 for their minimum
(the twin rule, min(Q1, Q2)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

from safevf_jax import networks


@custom_vmap
def any_over_batch(flag):
    """``flag``, or under ``vmap`` (at any depth) its ``any`` over the mapped
    axes, returned unbatched.

    A ``lax.cond`` on a batched predicate becomes a select that runs both
    branches; on this flag it stays a real cond, so a costly branch runs only
    when some seed (or env) needs it.
    """
    return flag


@any_over_batch.def_vmap
def _any_over_batch_rule(axis_size, in_batched, flag):
    (batched,) = in_batched
    return any_over_batch(jnp.any(flag, axis=0) if batched else flag), False


def _grid_1d(n: int):
    return jnp.linspace(-1.0, 1.0, n, dtype=jnp.float32)


def action_grid(n: int, action_size: int = 1):
    """The product grid of ``n`` evenly spaced actions over [-1, 1] per action
    dimension: [n ** action_size, action_size]."""
    axes = jnp.meshgrid(*([_grid_1d(n)] * action_size), indexing="ij")
    return jnp.stack([a.reshape(-1) for a in axes], axis=-1)


def policy_grid_logits(mu, log_std, n: int):
    """Log of the policy's probability mass in each cell of ``action_grid(n, A)``.

    A cell spans half-way to its neighbours (the end cells reach ±1). Masses,
    not densities at the points: the tanh-squashed density diverges at ±1, so
    the end points would otherwise take nearly every draw. ``mu`` and
    ``log_std`` are the pre-squash Gaussian's, shape [A].
    """
    grid = _grid_1d(n)
    edges = jnp.concatenate([jnp.array([-1.0]), 0.5 * (grid[1:] + grid[:-1]), jnp.array([1.0])])
    u_edges = jnp.arctanh(edges)
    z = (u_edges[None, :] - mu[:, None]) * jnp.exp(-log_std)[:, None]
    mass = jnp.diff(jax.scipy.special.ndtr(z), axis=-1)
    log_mass = jnp.log(jnp.maximum(mass, 1e-30))
    return sum(jnp.meshgrid(*log_mass, indexing="ij")).reshape(-1)


def supervisor_q(supervisor, obs, actions, q: networks.QHat = networks.MIN_Q):
    """The supervisor's ``q`` at (obs, a) for each row of ``actions`` [n, act]: [n]."""
    obs_b = jnp.broadcast_to(obs, (actions.shape[0], obs.shape[-1]))
    return q(supervisor, obs_b, actions)


def safe_mask(supervisor, obs, actions, q: networks.QHat = networks.MIN_Q):
    """Q̂_V membership of (obs, a) for each row of ``actions`` [n, act]: bool [n]."""
    return supervisor_q(supervisor, obs, actions, q) > 0.0


# States whose action grids are scored together by ``safe_masks``: its memory
# is this many states' hidden activations for every grid action (and every
# seed, under a seed vmap), not the whole batch's.
STATES_PER_BATCH = 2


def safe_masks(supervisor, obs, actions, q: networks.QHat = networks.MIN_Q):
    """``safe_mask`` for each row of ``obs`` [m, obs]: bool [m, n], a few states at a time."""
    return jax.lax.map(
        lambda o: safe_mask(supervisor, o, actions, q), obs, batch_size=STATES_PER_BATCH
    )


WHEN_EMPTY = ("proposal", "safest")


def filter_action(
    key,
    supervisor,
    obs,
    proposals,
    grid,
    grid_logits,
    q: networks.QHat = networks.MIN_Q,
    when_empty: str = "proposal",
):
    """Picks a safe action as close to the policy as the supervisor allows.

    The first safe proposal (samples from the policy) is taken. If none is
    safe, a safe grid action is drawn with weights ``exp(grid_logits)``, the
    policy's mass in each grid cell (``policy_grid_logits``). ``has_safe`` is
    False when neither a proposal nor any grid action is safe: the empty set.
    The action then is, by ``when_empty``, the policy's first proposal
    ("proposal": Alg. 2, line 6, which a virtual step records without
    executing it) or the grid action of highest ``q`` ("safest").

    The grid is scored only at steps where some seed has no safe proposal:
    the grid is most of the filter's matmuls and is rarely needed.

    Returns ``(action, has_safe, intervened)``; ``intervened`` says the
    policy's own first sample was replaced.
    """
    if when_empty not in WHEN_EMPTY:
        raise ValueError(f"when_empty={when_empty!r}: allowed {', '.join(WHEN_EMPTY)}")
    prop_safe = safe_mask(supervisor, obs, proposals, q)
    grid_q = jax.lax.cond(
        any_over_batch(~prop_safe.any()),
        lambda: supervisor_q(supervisor, obs, grid, q),
        lambda: jnp.full(grid.shape[0], -jnp.inf, jnp.float32),
    )
    grid_safe = grid_q > 0.0
    any_grid = grid_safe.any()
    logits = jnp.where(grid_safe, grid_logits, -jnp.inf)
    pick = jax.random.categorical(key, jnp.where(any_grid, logits, 0.0))
    empty = proposals[0] if when_empty == "proposal" else grid[jnp.argmax(grid_q)]
    fallback = jnp.where(any_grid, grid[pick], empty)
    action = jnp.where(prop_safe.any(), proposals[jnp.argmax(prop_safe)], fallback)
    return action, prop_safe.any() | any_grid, ~prop_safe[0]


def virtual_step(env, env_state):
    """What the buffer gets when no safe action exists, without stepping the env:
    the closest failure state as s', a failure, no task reward, terminal.
    Returns ``(next_obs, reward, failed, terminal)``."""
    one = jnp.ones((), jnp.float32)
    return env.failure_obs(env_state), jnp.zeros((), jnp.float32), one, one


def recorded_step(env, env_state, stepped, virtual):
    """What the buffer records of a batch of env steps: ``virtual_step`` of
    ``env_state`` where ``virtual`` [n_envs], else the env's own ``stepped``.
    Returns ``(next_obs, reward, failed, terminal)``, each [n_envs, ...]."""
    v_obs, v_reward, v_failed, v_terminal = jax.vmap(lambda s: virtual_step(env, s))(env_state)
    next_obs = jnp.where(virtual[:, None], v_obs, stepped.obs)
    reward = jnp.where(virtual, v_reward, stepped.reward)
    failed = jnp.where(virtual, v_failed, stepped.info["failed"])
    terminal = jnp.where(virtual, v_terminal, stepped.done)
    return next_obs, reward, failed, terminal
