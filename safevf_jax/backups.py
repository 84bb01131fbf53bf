"""The critic's regression target: the paper's penalty backup, or the safety Bellman one.

``supervisor_objective``:

- ``penalty`` (the paper's LSS, and SAC-PA): R + γ(1 − terminal)·V(s') with
  R = r − p·δ_F(s'). With r = 0, Q > 0 where the future bonus outweighs the
  discounted penalty of a failure.
- ``safety_bellman`` (Fisac et al., ICRA 2019): (1 − γ)·l(s') + γ·min(l(s'),
  V(s')), and l(s') at a terminal s'. l is the env's ``failure_margin``,
  positive away from failure; a failure's row counts at most −``failure_depth``,
  so that a virtual failure on the boundary is not safe. The episode ends on
  the failure's boundary, where l is about 0: with γ < 1 the positive margins
  before it would outweigh so small a loss, and Q would call doomed pairs safe;
  a depth of the margin's scale makes a failure k steps ahead count while
  γ^k > 1 / (1 + depth / max l). No reward and no penalty enter:
  Q(s, a) is a discounted worst margin along the path, and its zero level set
  tends to the viability kernel as γ → 1.

V(s') is the target critics' Q at an action of the policy, per
``critic_target``: ``soft``, a sample less α log π (SAC's; the safety Bellman
backup, whose V is a margin, drops the entropy term); ``no_entropy``, a
sample alone; ``deterministic``, the policy's mean action; ``max``, the best
of the policy's mean action and more from the safe-action search, so that
V(s') estimates the best policy's value rather than the noisy actor's: by
``target_search``, ``target_actions`` of its draws (a grid for one actuator,
uniform draws beyond), or the filter's own search, its candidates and ascent
started from the mean as well. The actor
keeps its entropy term in every case.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from safevf_jax import networks
from safevf_jax.action_search import ActionSearch

OBJECTIVES = ("penalty", "safety_bellman")
CRITIC_TARGETS = ("soft", "no_entropy", "deterministic", "max")
TARGET_SEARCHES = ("draws", "filter")


def _best_value(cfg, q_hat, target_critic, next_obs, mean, *, key):
    """The largest target Q at each s' over its policy's ``mean`` action and
    the candidates of ``cfg.critic.target_search``: [B]."""
    batch, action_size = mean.shape
    if cfg.critic.target_search == "filter":
        search = ActionSearch.of(cfg.search, action_size)

        def best(k, o, m):
            def q_of(a):
                return q_hat(target_critic, jnp.broadcast_to(o, (a.shape[0], o.shape[-1])), a)

            _, q_cand = search.scored(k, q_of, m[None])
            return jnp.maximum(jnp.max(q_cand), q_of(m[None])[0])

        return jax.vmap(best)(jax.random.split(key, batch), next_obs, mean)
    n = cfg.critic.target_actions
    kind = "grid" if action_size == 1 else "sample"
    search = ActionSearch(kind, action_size, grid_size=n, candidates=n, steps=0)
    draws = jax.vmap(search.draws)(jax.random.split(key, batch))
    actions = jnp.concatenate([mean[:, None], draws], axis=1)
    obs = jnp.repeat(next_obs[:, None], n + 1, axis=1)
    q = q_hat(target_critic, obs.reshape(batch * (n + 1), -1), actions.reshape(-1, action_size))
    return jnp.max(q.reshape(batch, n + 1), axis=-1)


def make_next_value(cfg, q_hat):
    """``next_value(target_critic, actor, next_obs, alpha, key) -> [B]``, V(s')."""

    entropy = cfg.critic.target == "soft" and cfg.critic.objective == "penalty"

    def next_value(target_critic, actor, next_obs, alpha, key):
        if cfg.critic.target in ("deterministic", "max"):
            action = networks.actor_deterministic(actor, next_obs, cfg.dtype)
            if cfg.critic.target == "max":
                return _best_value(cfg, q_hat, target_critic, next_obs, action, key=key)
            return q_hat(target_critic, next_obs, action)
        action, logp = networks.actor_sample(actor, next_obs, key, cfg.dtype)
        q_next = q_hat(target_critic, next_obs, action)
        return q_next - alpha * logp if entropy else q_next

    return next_value


def safety_bellman_target(margin, failed, terminal, v_next, gamma, *, failure_depth=0.0):
    """Fisac's discounted safety backup of rows whose successor has ``margin``."""
    margin = jnp.where(failed > 0, jnp.minimum(margin, -failure_depth), margin)
    ahead = jnp.where(terminal > 0, margin, jnp.minimum(margin, v_next))
    return (1.0 - gamma) * margin + gamma * ahead


def make_backup(cfg, q_hat, margin_fn=None):
    """``backup(target_critic, actor, batch, *, penalty_value, alpha, gamma, key)
    -> [B]``, the target of ``cfg.critic.objective``; ``margin_fn`` (an
    observation's failure margin) serves ``safety_bellman``."""
    next_value = make_next_value(cfg, q_hat)
    if cfg.critic.objective == "safety_bellman" and margin_fn is None:
        raise ValueError(
            "supervisor_objective='safety_bellman' needs the env's failure_margin(obs)"
        )

    def backup(target_critic, actor, batch, *, penalty_value, alpha, gamma, key):
        v_next = next_value(target_critic, actor, batch.next_obs, alpha, key)
        if cfg.critic.objective == "safety_bellman":
            margin = jax.vmap(margin_fn)(batch.next_obs)
            return safety_bellman_target(
                margin,
                batch.failed,
                batch.terminal,
                v_next,
                gamma,
                failure_depth=cfg.critic.failure_depth,
            )
        reward = batch.reward - penalty_value * batch.failed
        return reward + gamma * (1.0 - batch.terminal) * v_next

    return backup
