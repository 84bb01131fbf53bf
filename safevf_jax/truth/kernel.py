"""A solved viability kernel as data: V on a grid, and V interpolated anywhere.

A ``Kernel`` is a pytree whose arrays are its leaves, so a jitted function
takes it as an argument and compiles once for every kernel of one grid shape.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Kernel:
    """A solved avoid problem on a grid over the box [lo, hi]: ``values``
    [shape] is V at the horizon; ``times`` [k] are the horizons solved for
    (0, -step, ...) and ``volumes`` [k] the kernel's volume {V > 0} at each;
    ``change`` [k] the largest change of V over the second before each,
    where either value is viable (NaN for the first second); ``wall_s`` the
    solve's wall time. Every field is a leaf: the grid's shape, the only
    static property, is the leaves' own."""

    lo: np.ndarray
    hi: np.ndarray
    values: np.ndarray
    times: np.ndarray
    volumes: np.ndarray
    change: np.ndarray
    wall_s: float

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.values.shape)

    def value(self, states) -> jax.Array:
        """V interpolated (multilinearly) at each of ``states`` [..., d]; -1
        outside the grid, where nothing is viable by construction."""
        lo, hi = jnp.asarray(self.lo), jnp.asarray(self.hi)
        sizes = jnp.asarray(self.shape)
        values = jnp.asarray(self.values)
        flat = jnp.reshape(jnp.asarray(states, jnp.float32), (-1, len(self.lo)))
        position = (flat - lo) / (hi - lo) * (sizes - 1)
        base = jnp.clip(jnp.floor(position).astype(jnp.int32), 0, sizes - 2)
        frac = position - base
        v = jnp.zeros(len(flat), jnp.float32)
        for corner in itertools.product((0, 1), repeat=len(self.lo)):
            offset = jnp.asarray(corner)
            weight = jnp.prod(jnp.where(offset == 1, frac, 1.0 - frac), axis=-1)
            v = v + weight * values[tuple((base + offset).T)]
        inside = jnp.all((flat >= lo) & (flat <= hi), axis=-1)
        return jnp.reshape(jnp.where(inside, v, -1.0), jnp.shape(states)[:-1])

    def shrink_per_second(self) -> float:
        """The kernel's relative loss of volume over the last second solved."""
        per_second = round(1.0 / abs(self.times[1] - self.times[0]))
        before, last = self.volumes[-1 - per_second], self.volumes[-1]
        return float((before - last) / before) if before > 0 else 0.0
