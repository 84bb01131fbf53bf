"""The behaviour policy of a training step: the actions that the envs execute.

The actor proposes (or, during ``cfg.sac.start_steps``, a uniform draw does);
with ``cfg.filter.enabled`` the supervisor's filter then picks a safe action
for each env (``safety_filter.filter_action``), searching the candidates of
the supervisor's own rule (``supervisor.SupervisorRule``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from safevf_jax import action_search, forensics, networks, safety_filter
from safevf_jax.config import TrainConfig


def filter_q(cfg: TrainConfig, rule) -> networks.QHat:
    """The supervisor's Q as the filter reads it: its ``rule``'s, the members
    reduced by the task's ``cfg.filter.quantile`` where that is set (>= 0)."""
    q = rule.q
    if cfg.filter.quantile >= 0:
        q = dataclasses.replace(q, quantile=cfg.filter.quantile)
    return q


def make_choose_actions(cfg: TrainConfig, action_size: int, rule=None, q=None):
    """``choose(key, actor, critic, obs, random_phase, *, fallback_actor=None)
    -> (safety_filter.Choice, proposal)`` for a batch of envs' ``obs``
    [n_envs, obs], each [n_envs, ...]: ``cfg.filter.samples`` proposals per
    env from ``actor`` (or uniform, while ``random_phase``), filtered by the
    supervisor's frozen ``critic``, read by its ``rule``, when
    ``cfg.filter.enabled`` is on, and the first proposal. ``q(critic, obs,
    actions)`` is the supervisor's Q (``filter_q(cfg, rule)`` when None);
    ``fallback_actor``'s mean action is the filter's fallback
    (``cfg.filter.fallback``). Without the filter every action is the first
    proposal, ``has_safe`` all True, ``intervened`` all False and ``q`` NaN."""
    n_envs = cfg.sac.num_envs
    k = cfg.filter.samples if cfg.filter.enabled else 1
    search = rule.search if cfg.filter.enabled else None
    if cfg.filter.enabled and q is None:
        q = filter_q(cfg, rule)
    when_empty = "proposal" if cfg.filter.virtual_step else "safest"

    def policy_weights(mu, log_std, random_phase):
        """What the draw among safe candidates weighs them by, per env: the
        policy's mass in each grid cell, or its (mu, log_std), whose density
        weighs each sampled candidate; uniform in the random phase."""
        if search.is_grid:
            logits = jax.vmap(
                lambda m, s: action_search.policy_grid_logits(m, s, search.grid_size)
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

    def choose(key, actor, critic, obs, random_phase, *, fallback_actor=None):
        k_prop, k_filter = jax.random.split(key)
        k_pol, k_uni = jax.random.split(k_prop)
        mu, log_std = networks.actor_dist(actor, obs, cfg.dtype)
        mu_k = jnp.broadcast_to(mu[:, None], (n_envs, k, action_size))
        ls_k = jnp.broadcast_to(log_std[:, None], (n_envs, k, action_size))
        policy, _ = networks.tanh_gaussian_sample(mu_k, ls_k, k_pol)
        uniform = jax.random.uniform(k_uni, policy.shape, minval=-1.0, maxval=1.0)
        proposals = jnp.where(random_phase, uniform, policy)
        proposed_by = jnp.where(random_phase, forensics.RANDOM, forensics.POLICY)
        if not cfg.filter.enabled:
            no = jnp.zeros((n_envs,), bool)
            source = jnp.full((n_envs,), proposed_by, jnp.int32)
            nan = jnp.full((n_envs,), jnp.nan, jnp.float32)
            choice = safety_filter.Choice(proposals[:, 0], ~no, no, source, nan)
            return choice, proposals[:, 0]
        weights = policy_weights(mu, log_std, random_phase)
        keys = jax.random.split(k_filter, n_envs)
        fallback = None
        if fallback_actor is not None:
            fallback = networks.actor_deterministic(fallback_actor, obs, cfg.dtype)

        choice = safety_filter.filter_actions(
            keys, critic, obs, proposals, search, weights=weights,
            logits_of=lambda w: logits_of(w, random_phase), fallback=fallback, q=q,
            when_empty=when_empty, margin=cfg.filter.margin,
        )  # fmt: skip
        source = jnp.where(choice.source == forensics.POLICY, proposed_by, choice.source)
        return choice._replace(source=source), proposals[:, 0]

    return choose
