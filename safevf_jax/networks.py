"""The SAC networks as pure functions over parameter pytrees.

An MLP's parameters are a list of ``{"w", "b"}`` layers. The twin critics are
one MLP whose parameters carry a leading axis of 2, so both run as one batched
matmul, and under a vmap over seeds as one matmul for all seeds and twins.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# An MLP's parameters: one {"w", "b"} dict per layer (the twin critics' with a
# leading axis of 2).
MLPParams = list[dict[str, jax.Array]]

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
_LOG2 = 0.6931471805599453


def mlp_init(key, sizes):
    """PyTorch's default Linear init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), as the
    original code used."""
    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for k, n_in, n_out in zip(keys, sizes[:-1], sizes[1:], strict=True):
        kw, kb = jax.random.split(k)
        bound = 1.0 / jnp.sqrt(n_in)
        layers.append(
            {
                "w": jax.random.uniform(kw, (n_in, n_out), minval=-bound, maxval=bound),
                "b": jax.random.uniform(kb, (n_out,), minval=-bound, maxval=bound),
            }
        )
    return layers


def mlp_apply(layers, x, compute_dtype=jnp.float32):
    """ReLU MLP with a linear last layer. Matmuls run in ``compute_dtype`` and
    accumulate in float32, so bf16 compute keeps float32 params and sums."""
    for i, layer in enumerate(layers):
        x = (
            jnp.dot(
                x.astype(compute_dtype),
                layer["w"].astype(compute_dtype),
                preferred_element_type=jnp.float32,
            )
            + layer["b"]
        )
        if i < len(layers) - 1:
            x = jax.nn.relu(x)
    return x


def actor_init(key, obs_size, action_size, hidden):
    return mlp_init(key, (obs_size, *hidden, 2 * action_size))


def critic_init(key, obs_size, action_size, hidden):
    """Twin critics, stacked on a leading axis of 2."""
    return jax.vmap(lambda k: mlp_init(k, (obs_size + action_size, *hidden, 1)))(
        jax.random.split(key, 2)
    )


def actor_dist(params, obs, compute_dtype=jnp.float32):
    out = mlp_apply(params, obs, compute_dtype)
    mu, log_std = jnp.split(out, 2, axis=-1)
    return mu, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def _tanh_log_det(u):
    """log |d tanh(u)/du|, written to stay finite for large |u|."""
    return 2.0 * (_LOG2 - u - jax.nn.softplus(-2.0 * u))


def _gaussian_log_prob(u, mu, log_std):
    z = (u - mu) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def tanh_gaussian_sample(mu, log_std, key):
    """A tanh-squashed Gaussian sample in [-1, 1] and its log-density."""
    u = mu + jnp.exp(log_std) * jax.random.normal(key, mu.shape)
    log_prob = _gaussian_log_prob(u, mu, log_std) - jnp.sum(_tanh_log_det(u), axis=-1)
    return jnp.tanh(u), log_prob


def actor_sample(params, obs, key, compute_dtype=jnp.float32):
    mu, log_std = actor_dist(params, obs, compute_dtype)
    return tanh_gaussian_sample(mu, log_std, key)


def actor_deterministic(params, obs, compute_dtype=jnp.float32):
    mu, _ = actor_dist(params, obs, compute_dtype)
    return jnp.tanh(mu)


def critic_apply(params, obs, action, compute_dtype=jnp.float32):
    """Both twins' Q values: [2, ...]."""
    x = jnp.concatenate([obs, action], axis=-1)
    return jax.vmap(lambda p: mlp_apply(p, x, compute_dtype)[..., 0])(params)
