"""Small pytree helpers shared by the training loop and the evaluations, and
which seeds of a run diverged."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def where_tree(cond, a, b):
    """``jnp.where(cond, a, b)`` leaf by leaf, ``cond`` broadcast over each
    leaf's trailing axes (one flag per env picks whole env states)."""

    def pick(x, y):
        c = jnp.reshape(cond, cond.shape + (1,) * (x.ndim - cond.ndim))
        return jnp.where(c, x, y)

    return jax.tree.map(pick, a, b)


def all_finite(tree):
    """Whether every floating-point leaf of ``tree`` is finite everywhere."""
    leaves = [
        jnp.isfinite(x).all()
        for x in jax.tree.leaves(tree)
        if jnp.issubdtype(x.dtype, jnp.floating)
    ]
    return jnp.stack(leaves).all()


def diverged(metrics) -> np.ndarray:
    """Per seed: whether its parameters, Q values or penalty ever became
    non-finite, from training's ``nonfinite`` flags [seed, period]."""
    return np.asarray(metrics["nonfinite"]).any(axis=1)
