"""SAC with an auto-tuned failure penalty: losses and one gradient step.

The critic regresses onto ``backups.make_backup``'s target: by default
R + γ(1 - terminal)(Q_targ(s', ã') - α log π(ã'|s')) with R = r - p·failed;
p is the penalty's current value, applied when the row is sampled, so every
row sees the latest p. Every member regresses onto the same target; Q_targ is
the target members' reduction by ``cfg.critic.quantile`` (``networks.q_hat``:
at 0 their minimum, SAC's min(Q1, Q2)). The actor maximises that Q of the
critics, less α log π, plus the exploration bonus of ``cfg.exploration.kind``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from safevf_jax import backups, exploration, networks, penalty
from safevf_jax.buffer import Transition
from safevf_jax.config import HParams, TrainConfig

# Adam with its learning rate in the optimizer state, so that one transformation
# serves every seed's lr and every period's decayed one (see ``train.period_hparams``);
# the lr given here is a placeholder: the init and every step set their own. Adam's
# other constants stay Python floats, as in ``optax.adam``: injected, they would be
# float32 and 1 - b1 would round differently.
_ADAM = optax.inject_hyperparams(optax.adam, static_args=("b1", "b2", "eps", "eps_root"))(
    learning_rate=0.0
)


def _with_lr(opt_state: optax.OptState, lr) -> optax.OptState:
    """``opt_state`` whose next Adam step uses ``lr``."""
    return opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})


@struct.dataclass
class Learner:
    actor: networks.MLPParams
    critic: networks.MLPParams
    target_critic: networks.MLPParams
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    log_alpha: jax.Array
    alpha_opt: optax.OptState
    penalty: penalty.PenaltyState


def learner_init(key, obs_size, action_size, cfg: TrainConfig, hp: HParams) -> Learner:
    k_actor, k_critic = jax.random.split(key)
    actor = networks.actor_init(k_actor, obs_size, action_size, cfg.sac.hidden)
    critic = networks.critic_init(
        k_critic, obs_size, action_size, cfg.sac.hidden, cfg.critic.ensemble
    )
    log_alpha = jnp.log(hp.alpha)
    return Learner(
        actor=actor,
        critic=critic,
        target_critic=critic,
        actor_opt=_with_lr(_ADAM.init(actor), hp.lr),
        critic_opt=_with_lr(_ADAM.init(critic), hp.lr),
        log_alpha=log_alpha,
        alpha_opt=_with_lr(_ADAM.init(log_alpha), hp.lr),
        penalty=penalty.init(hp.penalty_init, cfg.penalty.optimizer, _penalty_lr(cfg, hp)),
    )


def _penalty_lr(cfg: TrainConfig, hp: HParams):
    # The safety Bellman backup has no penalty, so p stays where it starts.
    tuned = cfg.penalty.tune and cfg.critic.objective == "penalty"
    return hp.penalty_lr if tuned else 0.0


def gradient_update(loss_fn, params, opt_state, lr, **inputs):
    """One Adam step on ``loss_fn(params, **inputs) -> (loss, aux)``."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, **inputs)
    updates, opt_state = _ADAM.update(grads, _with_lr(opt_state, lr), params)
    return optax.apply_updates(params, updates), opt_state, loss, aux


def make_losses(cfg: TrainConfig, margin_fn=None):
    """``(critic_loss, actor_loss, alpha_loss)``, each ``(params, **inputs) ->
    (loss, aux)``; the critics' Q is ``networks.q_hat(cfg)``; ``margin_fn``
    (an observation's failure margin) serves the safety Bellman backup."""
    q_hat = networks.q_hat(cfg)
    with_bonus = cfg.exploration.kind in exploration.BONUSES
    target = backups.make_backup(cfg, q_hat, margin_fn)

    def critic_loss(
        critic, *, target_critic, actor, batch: Transition, penalty_value, alpha, gamma, key
    ):
        """Every member's squared error to the backup, summed over the members;
        aux: the critics' Q at the batch's pairs."""
        backup = target(
            target_critic,
            actor,
            batch,
            penalty_value=penalty_value,
            alpha=alpha,
            gamma=gamma,
            key=key,
        )
        q = q_hat.members(critic, batch.obs, batch.action)
        loss = jnp.sum(jnp.mean((q - jax.lax.stop_gradient(backup)) ** 2, axis=-1))
        return loss, q_hat.reduce(q)

    def actor_loss(actor, *, critic, obs, alpha, penalty_value, key):
        """α log π less the critics' Q (and the exploration bonus); aux: log π."""
        action, logp = networks.actor_sample(actor, obs, key, cfg.dtype)
        q_members = q_hat.members(critic, obs, action)
        objective = q_hat.reduce(q_members)
        if with_bonus:
            objective = objective + exploration.actor_bonus(
                q_members,
                cfg.exploration.kind,
                cfg.exploration.bonus,
                penalty_value,
                cfg.exploration.boundary_scale,
            )
        return jnp.mean(alpha * logp - objective), logp

    def alpha_loss(log_alpha, *, logp, target_entropy):
        return jnp.mean(-log_alpha * jax.lax.stop_gradient(logp + target_entropy)), None

    return critic_loss, actor_loss, alpha_loss


def make_update(cfg: TrainConfig, margin_fn=None):
    """``update(learner, *, batch, hp, key, update_actor) -> (learner, metrics)``;
    ``update_actor`` is static, so the delayed actor needs no cond."""
    critic_loss, actor_loss, alpha_loss = make_losses(cfg, margin_fn)

    def update(learner: Learner, *, batch: Transition, hp: HParams, key, update_actor: bool):
        k_critic, k_actor = jax.random.split(key)
        alpha = jnp.exp(learner.log_alpha)
        critic, critic_opt, q_loss, q_batch = gradient_update(
            critic_loss,
            learner.critic,
            learner.critic_opt,
            hp.lr,
            target_critic=learner.target_critic,
            actor=learner.actor,
            batch=batch,
            penalty_value=learner.penalty.value,
            alpha=alpha,
            gamma=hp.gamma,
            key=k_critic,
        )
        violations = penalty.violation(
            batch.failed, q_batch, learner.penalty.value, cfg.penalty.criterion
        )
        new_penalty = penalty.update(
            learner.penalty, violations, cfg.penalty.optimizer, _penalty_lr(cfg, hp), hp.penalty_max
        )
        target = jax.tree.map(
            lambda t, c: hp.polyak * t + (1.0 - hp.polyak) * c, learner.target_critic, critic
        )
        learner = learner.replace(
            critic=critic, critic_opt=critic_opt, target_critic=target, penalty=new_penalty
        )
        if update_actor:
            actor, actor_opt, _, logp = gradient_update(
                actor_loss,
                learner.actor,
                learner.actor_opt,
                hp.lr,
                critic=critic,
                obs=batch.obs,
                alpha=alpha,
                penalty_value=learner.penalty.value,
                key=k_actor,
            )
            learner = learner.replace(actor=actor, actor_opt=actor_opt)
            if cfg.sac.auto_alpha:
                log_alpha, alpha_opt, _, _ = gradient_update(
                    alpha_loss,
                    learner.log_alpha,
                    learner.alpha_opt,
                    hp.lr,
                    logp=logp,
                    target_entropy=hp.target_entropy,
                )
                learner = learner.replace(log_alpha=log_alpha, alpha_opt=alpha_opt)
        return learner, {"q_loss": q_loss, "violation": jnp.mean(violations)}

    return update


def update_flops(cfg, obs_size: int, action_size: int) -> float:
    """FLOPs of one SAC gradient step: forward and backward of the three MLPs.

    A dense layer costs 2·B·in·out FLOPs forward; its backward costs twice
    that when the weights need gradients and once when only its input does.
    Per step: actor forward on s' (for the target), both target critics
    forward on s', both critics forward and backward on (s, a); and every
    ``pi_update_every`` steps the actor forward and backward plus both critics
    forward and input-backward on (s, π(s)).
    """
    b = cfg.sac.batch_size

    def mlp(sizes):
        return sum(2 * b * i * o for i, o in zip(sizes[:-1], sizes[1:], strict=True))

    actor = mlp((obs_size, *cfg.sac.hidden, 2 * action_size))
    critic = mlp((obs_size + action_size, *cfg.sac.hidden, 1))
    critic_step = actor + 2 * critic + 2 * 3 * critic
    actor_step = 3 * actor + 2 * 2 * critic
    return critic_step + actor_step / cfg.sac.pi_update_every
