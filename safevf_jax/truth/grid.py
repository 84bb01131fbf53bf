"""Brute-force viable sets on a grid, in the discrete scheme of vibly.

The state-action space is a grid. Each grid pair is mapped to the state it
reaches; the viable set Q_V is the largest set of non-failing pairs whose next
state lands in a bin all of whose bracketing grid points lie in the viability
kernel S_V = {s : some a with (s, a) in Q_V}. The rule is vibly's
``compute_QV`` and ``is_outside``: conservative, since a next state counts as
inside only when every grid point of its bin does.

Everything is generic over the number of state and action dimensions; an env
supplies only its per-sample step (the hovership study's ``grid_step`` is one).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def _mesh(grids):
    """All grid points, flattened: [prod(sizes), len(grids)]."""
    axes = jnp.meshgrid(*grids, indexing="ij")
    return jnp.stack([a.reshape(-1) for a in axes], axis=-1)


def transition_map(step_fn, s_grids, a_grids):
    """Next state and failure flag of every (s, a) grid pair.

    Args:
      step_fn: per-sample ``(s[ds], a[da]) -> (s_next[ds], failed)``.
      s_grids, a_grids: sequences of 1-D grids, one per dimension.

    Returns:
      ``(s_next[n_s..., n_a..., ds], failed[n_s..., n_a...])``.
    """
    s_grids = [jnp.asarray(g, jnp.float32) for g in s_grids]
    a_grids = [jnp.asarray(g, jnp.float32) for g in a_grids]
    states, actions = _mesh(s_grids), _mesh(a_grids)
    per_state = jax.vmap(step_fn, in_axes=(None, 0))
    s_next, failed = jax.vmap(per_state, in_axes=(0, None))(states, actions)
    shape = tuple(g.size for g in s_grids) + tuple(g.size for g in a_grids)
    return s_next.reshape(shape + (len(s_grids),)), failed.reshape(shape)


def _bins(s_next, s_grids):
    """The bin of each next state, per dimension: ``np.digitize(x, grid)``,
    the number of grid points <= x. Bin b is bracketed by grid points b - 1
    and b, of which those off the grid do not count."""
    return [jnp.searchsorted(g, s_next[..., d], side="right") for d, g in enumerate(s_grids)]


def _ravel(indices, sizes):
    flat = jnp.zeros_like(indices[0])
    for i, n in zip(indices, sizes, strict=True):
        flat = flat * n + i
    return flat


def _bin_inside(s_v):
    """For every bin, whether all its bracketing grid points are in S_V.

    S_V is padded with True on every side, since off-grid points do not
    count, and then reduced with a window of 2 along each dimension: entry b
    of the result covers grid points b - 1 and b.
    """
    padded = jnp.pad(s_v, 1, constant_values=True)
    for axis in range(s_v.ndim):
        n = padded.shape[axis]
        lo = jax.lax.slice_in_dim(padded, 0, n - 1, axis=axis)
        hi = jax.lax.slice_in_dim(padded, 1, n, axis=axis)
        padded = lo & hi
    return padded


@functools.partial(jax.jit, static_argnames=("n_action_dims",))
def viability_kernel_fixed_point(s_next, failed, s_grids, n_action_dims: int):
    """Iterates vibly's ``compute_QV`` to its fixed point.

    Args:
      s_next, failed: the transition map, from ``transition_map``.
      s_grids: the state grids the map was computed on.
      n_action_dims: how many trailing axes of ``failed`` are actions.

    Returns:
      ``(Q_V, S_V)``: bool arrays of shape [n_s..., n_a...] and [n_s...].
    """
    s_shape = failed.shape[: failed.ndim - n_action_dims]
    bins = _bins(s_next, s_grids)
    bin_flat = _ravel(bins, [n + 1 for n in s_shape])
    # vibly's Q_map holds the raveled bin, 0 for failures, and Q_V starts as
    # Q_map != 0: a pair whose raveled bin is 0 starts non-viable too.
    q0 = ~failed & (bin_flat != 0)
    action_axes = tuple(range(len(s_shape), failed.ndim))

    # Q only shrinks, so the pass after S_k is Q_{k+1} = Q_0 & inside(S_k):
    # the loop needs to carry S alone.
    def viable_pairs(s_v):
        return q0 & _bin_inside(s_v).reshape(-1)[bin_flat]

    def body(carry):
        s_v, _ = carry
        return viable_pairs(s_v).any(axis=action_axes), s_v

    def changed(carry):
        s_v, s_old = carry
        return jnp.any(s_v != s_old)

    s0 = q0.any(axis=action_axes)
    s_v, _ = jax.lax.while_loop(changed, body, body((s0, s0)))
    return viable_pairs(s_v), s_v


def compute_viable_set(step_fn, s_grids, a_grids):
    """Transition map plus fixed point: ``(Q_V, S_V)`` on the given grids."""
    s_next, failed = transition_map(step_fn, s_grids, a_grids)
    grids = tuple(jnp.asarray(g, jnp.float32) for g in s_grids)
    return viability_kernel_fixed_point(s_next, failed, grids, n_action_dims=len(a_grids))
