"""The SAC networks as pure functions over parameter pytrees.

An MLP's parameters are a list of ``{"w", "b"}`` layers. The critics (SAC's
twin pair, or an ensemble of E members) are one MLP whose parameters carry a
leading axis of E, so all run as one batched matmul, and under a vmap over
seeds as one matmul for all seeds and members.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

# An MLP's parameters: one {"w", "b"} dict per layer (the critics' with a
# leading axis of E, the members).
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


def critic_init(key, obs_size, action_size, hidden, members: int = 2):
    """``members`` critics (2: SAC's twins), stacked on a leading axis."""
    return jax.vmap(lambda k: mlp_init(k, (obs_size + action_size, *hidden, 1)))(
        jax.random.split(key, members)
    )


def critic_members(params) -> int:
    """How many critics ``critic_init`` stacked in ``params`` (its leading axis)."""
    return int(params[0]["b"].shape[-2])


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


def tanh_gaussian_log_prob(action, mu, log_std):
    """The log-density of ``action`` [..., A] under the tanh-squashed Gaussian,
    finite at ±1: the action is pulled just inside the box first."""
    u = jnp.arctanh(jnp.clip(action, -1.0 + 1e-6, 1.0 - 1e-6))
    return _gaussian_log_prob(u, mu, log_std) - jnp.sum(_tanh_log_det(u), axis=-1)


def actor_sample(params, obs, key, compute_dtype=jnp.float32):
    mu, log_std = actor_dist(params, obs, compute_dtype)
    return tanh_gaussian_sample(mu, log_std, key)


def actor_deterministic(params, obs, compute_dtype=jnp.float32):
    mu, _ = actor_dist(params, obs, compute_dtype)
    return jnp.tanh(mu)


def critic_apply(params, obs, action, compute_dtype=jnp.float32):
    """Every member's Q value: [E, ...]."""
    x = jnp.concatenate([obs, action], axis=-1)
    return jax.vmap(lambda p: mlp_apply(p, x, compute_dtype)[..., 0])(params)


def reduce_members(q, quantile: float = 0.0):
    """The members' Q values [E, ...] as one: their minimum at ``quantile`` 0
    (SAC's twin rule, and Q̂_V's), else that quantile of them. The minimum is
    taken as such, not as a 0-quantile, so that the twin rule is SAC's plain
    minimum to the bit."""
    return q.min(0) if quantile == 0.0 else jnp.quantile(q, quantile, axis=0)


@dataclasses.dataclass(frozen=True)
class QHat:
    """The critics' one Q value, the Q that the backup, the actor and Q̂_V read:
    every member's Q (``critic_apply``) in ``compute_dtype``, reduced by
    ``quantile`` (``reduce_members``). The critics read each observation
    component less ``obs_shift``, over ``obs_scale`` (each () for none); the
    normaliser lives here, not in the env, so that every reader of Q̂_V gets
    it and the actor, the buffer and the env keep the raw observation. Frozen
    and hashable, so that a jitted function may close over it or take it as a
    static argument."""

    compute_dtype: Any = jnp.float32
    quantile: float = 0.0
    obs_shift: tuple[float, ...] = ()
    obs_scale: tuple[float, ...] = ()

    def normalise(self, obs):
        """``obs`` [..., obs] as the critics read it."""
        if self.obs_shift:
            obs = obs - jnp.asarray(self.obs_shift, obs.dtype)
        if self.obs_scale:
            obs = obs / jnp.asarray(self.obs_scale, obs.dtype)
        return obs

    def members(self, params, obs, action):
        """Every member's Q value: [E, ...]."""
        return critic_apply(params, self.normalise(obs), action, self.compute_dtype)

    def reduce(self, q):
        """The members' Q values [E, ...] as one: [...]."""
        return reduce_members(q, self.quantile)

    def __call__(self, params, obs, action):
        """The critics' one Q value: [...]."""
        return self.reduce(self.members(params, obs, action))


# SAC's twin rule in float32: the members' minimum.
MIN_Q = QHat()


def q_hat(cfg) -> QHat:
    """The Q of a ``TrainConfig``: its ``dtype``, its ``critic_quantile`` and
    its critics' observation normaliser."""
    return QHat(cfg.dtype, cfg.critic.quantile, cfg.normaliser.shift, cfg.normaliser.scale)
