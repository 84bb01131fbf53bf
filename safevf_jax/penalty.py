"""The failure penalty p as a dual variable (paper eqs. 4.6-4.7).

The learner's reward is R = r - p·δ_F(s'). The dual loss
L(p) = mean_batch(-p·δ_F(s')) has gradient -mean(δ_F), so a plain gradient
step raises p by ``lr × (fraction of failures in the batch)``; Adam instead
moves it by about ±lr whatever that fraction is.

``criterion`` picks what counts as a violation (end of paper §4.1: update p
"only if the current p is not sufficient"):
- ``"failure"``: every sampled failure, the paper's L(p).
- ``"false_safe"``: a sampled failure the critic still calls safe,
  Q(s, a) > 0. Eq. 4.9's p* is the entropy bonus a doomed pair
  collects before it fails; while p is below it, such pairs look safe.
- ``"bonus"``: a sampled pair whose value exceeds p, Q(s, a) > p,
  failure or not. With r = 0 a viable pair's value is the entropy bonus itself,
  so p rises until it is above every value the critic holds, which puts it
  above eq. 4.9's p*: a doomed pair collects less bonus before it fails.

Q is the critics' one value, the members reduced by ``critic_quantile``
(``networks.q_hat``; at 0 their minimum, min(Q1, Q2)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

CRITERIA = ("failure", "false_safe", "bonus")
OPTIMIZERS = ("sgd", "adam")


@struct.dataclass
class PenaltyState:
    value: jax.Array
    opt_state: optax.OptState


def optimizer(kind: str, lr) -> optax.GradientTransformation:
    if kind == "adam":
        return optax.adam(lr)
    if kind == "sgd":
        return optax.sgd(lr)
    raise ValueError(f"unknown penalty optimizer {kind!r}; allowed: {', '.join(OPTIMIZERS)}")


def init(p0, kind: str, lr) -> PenaltyState:
    value = jnp.asarray(p0, jnp.float32)
    return PenaltyState(value=value, opt_state=optimizer(kind, lr).init(value))


def violation(failed, q, p, criterion: str):
    """Per-row constraint violation, the δ_F(s') that L(p) multiplies; ``q`` is
    the critics' one Q at each row's pair."""
    if criterion == "failure":
        return failed
    if criterion == "false_safe":
        return failed * (q > 0.0)
    if criterion == "bonus":
        return (q > p).astype(failed.dtype)
    raise ValueError(f"unknown penalty criterion {criterion!r}; allowed: {', '.join(CRITERIA)}")


def dual_loss(p, violations):
    """L(p) = mean(-p · violation), Brax ``alpha_loss`` style: the violation is
    a constant to the dual step."""
    return jnp.mean(-p * jax.lax.stop_gradient(violations))


def update(state: PenaltyState, violations, kind: str, lr, p_max) -> PenaltyState:
    """One dual step, then projection onto [0, p_max]."""
    grad = jax.grad(dual_loss)(state.value, violations)
    updates, opt_state = optimizer(kind, lr).update(grad, state.opt_state, state.value)
    value = jnp.clip(optax.apply_updates(state.value, updates), 0.0, p_max)
    return PenaltyState(value=value, opt_state=opt_state)
