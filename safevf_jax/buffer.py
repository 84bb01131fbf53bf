"""A replay buffer as pure ``init/add/sample`` functions over a dataclass.

Rows are explicit transitions: ``obs, action, reward, next_obs, failed,
terminal``. ``failed`` is δ_F(s'), which the penalty multiplies; ``terminal``
stops bootstrapping (failure, or a goal that ends the episode). A time-limit
truncation is neither: it bootstraps from the stored true ``next_obs``.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    failed: jax.Array
    terminal: jax.Array


@struct.dataclass
class BufferState:
    data: Transition
    ptr: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return self.data.reward.shape[0]


def init(capacity: int, obs_size: int, action_size: int) -> BufferState:
    def zeros(*shape):
        return jnp.zeros((capacity, *shape), jnp.float32)

    data = Transition(
        obs=zeros(obs_size),
        action=zeros(action_size),
        reward=zeros(),
        next_obs=zeros(obs_size),
        failed=zeros(),
        terminal=zeros(),
    )
    return BufferState(data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(state: BufferState, batch: Transition) -> BufferState:
    """Adds a batch of rows [n, ...], overwriting the oldest when full."""
    n = batch.reward.shape[0]
    chex.assert_equal_shape_suffix([state.data.obs, batch.obs], 1)
    chex.assert_equal_shape_suffix([state.data.action, batch.action], 1)
    chex.assert_shape([batch.reward, batch.failed, batch.terminal], (n,))
    idx = (state.ptr + jnp.arange(n)) % state.capacity
    data = jax.tree.map(lambda buf, x: buf.at[idx].set(x.astype(buf.dtype)), state.data, batch)
    return BufferState(
        data=data,
        ptr=(state.ptr + n) % state.capacity,
        size=jnp.minimum(state.size + n, state.capacity),
    )


def sample(state: BufferState, key: jax.Array, batch_size: int) -> Transition:
    """Uniform rows among those filled so far."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return jax.tree.map(lambda buf: buf[idx], state.data)
