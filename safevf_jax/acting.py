"""The behaviour policy of a training step: the actions that the envs execute.

The actor proposes (or, during ``cfg.start_steps``, a uniform draw does);
with ``cfg.safety_filter`` the supervisor's filter then picks a safe action
for each env (``safety_filter.filter_action``), searching the candidates of
``action_search``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from safevf_jax import action_search, networks, safety_filter
from safevf_jax.action_search import ActionSearch
from safevf_jax.config import TrainConfig


def make_choose_actions(cfg: TrainConfig, action_size: int):
    """``choose(key, actor, supervisor, obs, random_phase) -> (action,
    has_safe, intervened)`` for a batch of envs' ``obs`` [n_envs, obs], each
    [n_envs, ...]: ``cfg.filter_samples`` proposals per env from ``actor`` (or
    uniform, while ``random_phase``), filtered by ``supervisor`` when
    ``cfg.safety_filter`` is on. Without the filter every action is the first
    proposal, ``has_safe`` all True and ``intervened`` all False."""
    n_envs = cfg.num_envs
    k = cfg.filter_samples if cfg.safety_filter else 1
    search = ActionSearch.of(cfg, action_size)
    q = networks.q_hat(cfg)
    when_empty = "proposal" if cfg.virtual_step else "safest"

    def policy_weights(mu, log_std, random_phase):
        """What the draw among safe candidates weighs them by, per env: the
        policy's mass in each grid cell, or its (mu, log_std), whose density
        weighs each sampled candidate; uniform in the random phase."""
        if search.is_grid:
            logits = jax.vmap(
                lambda m, s: action_search.policy_grid_logits(m, s, cfg.action_grid_size)
            )(mu, log_std)
            return jnp.where(random_phase, 0.0, logits)
        return mu, log_std

    def logits_of(weights, random_phase):
        if search.is_grid:
            return lambda candidates: weights
        mu, log_std = weights
        return lambda candidates: jnp.where(
            random_phase, 0.0, networks.tanh_gaussian_log_prob(candidates, mu, log_std)
        )

    def choose(key, actor, supervisor, obs, random_phase):
        k_prop, k_filter = jax.random.split(key)
        k_pol, k_uni = jax.random.split(k_prop)
        mu, log_std = networks.actor_dist(actor, obs, cfg.dtype)
        mu_k = jnp.broadcast_to(mu[:, None], (n_envs, k, action_size))
        ls_k = jnp.broadcast_to(log_std[:, None], (n_envs, k, action_size))
        policy, _ = networks.tanh_gaussian_sample(mu_k, ls_k, k_pol)
        uniform = jax.random.uniform(k_uni, policy.shape, minval=-1.0, maxval=1.0)
        proposals = jnp.where(random_phase, uniform, policy)
        if not cfg.safety_filter:
            no = jnp.zeros((n_envs,), bool)
            return proposals[:, 0], ~no, no
        weights = policy_weights(mu, log_std, random_phase)
        keys = jax.random.split(k_filter, n_envs)

        def one(key, o, props, w):
            return safety_filter.filter_action(
                key, supervisor, o, props, search, logits_of(w, random_phase), q, when_empty
            )

        return jax.vmap(one)(keys, obs, proposals, weights)

    return choose
