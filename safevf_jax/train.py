"""One training loop for LSS, TL-SS and SAC-PA.

``make_train(cfg, env)`` returns a ``Trainer`` of pure functions for one seed:

- ``init(key, hp=None, learner=None, supervisor=None)``: the train state.
  ``learner`` starts the networks from another run (TL-SS starts from LSS);
  ``supervisor`` is the frozen critic whose Q̂_V filters actions.
- ``run_chunk(state, periods)``: advances over the given update periods, a
  ``lax.scan``. A period is ``update_every`` env steps followed, once past
  ``update_after``, by ``update_every × updates_per_step`` gradient steps.
- ``train(key)``: init plus every period, in one call.

``start_env``, when given with ``cfg.viable_start``, supplies the candidate
start states that the supervisor screens for viability.

For S seeds, ``jax.jit(jax.vmap(run_chunk, in_axes=(0, None)))``. The period
indices are not batched, so the update schedule stays a real ``lax.cond``
under the vmap rather than a select that would run the updates every step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from safevf_jax import buffer, exploration, networks, sac, safety_filter
from safevf_jax.config import HParams, TrainConfig
from safevf_jax.trees import all_finite, where_tree

if TYPE_CHECKING:
    # Only annotations name it; importing brax at run time loads MJX.
    from brax.envs.base import State


@struct.dataclass
class StartPool:
    """Candidate starts and each one's weight in the draw of a start: for
    ``viable_start`` 1 where the supervisor calls it viable, else 0; for
    ``uncertain_starts`` the critics' dispute over it."""

    states: State
    weight: jax.Array


@struct.dataclass
class TrainState:
    """One seed's whole run: the scan's carry, and what a chunk checkpoint holds."""

    learner: sac.Learner
    # The frozen critic whose Q̂_V filters actions; None without a supervisor.
    supervisor: networks.MLPParams | None
    buffer: buffer.BufferState
    env_state: State
    # None unless ``viable_start`` or ``uncertain_starts``.
    start_pool: StartPool | None
    ep_len: jax.Array
    key: jax.Array
    hp: HParams


class Trainer(NamedTuple):
    """``make_train``'s pure functions of one seed (see the module docstring)."""

    cfg: TrainConfig
    init: Callable[..., TrainState]
    run_chunk: Callable[[TrainState, jax.Array], tuple[TrainState, dict]]
    train: Callable[..., tuple[TrainState, dict]]
    n_periods: int


def period_hparams(cfg: TrainConfig, hp: HParams, first) -> HParams:
    """The hyperparameters of the update period that starts at env step
    ``first``: with ``cfg.lr_decay`` the lr falls linearly from its full value
    at the first gradient step to 0 at ``total_steps``, so that the policy the
    last test sees has stopped moving."""
    if not cfg.lr_decay:
        return hp
    span = max(cfg.total_steps - cfg.update_after, 1)
    left = jnp.clip((cfg.total_steps - first) / span, 0.0, 1.0)
    return hp.replace(lr=hp.lr * left)


def make_train(cfg: TrainConfig, env, start_env=None) -> Trainer:
    """The training run of ``cfg`` on ``env`` (a Brax env that flags failure in
    ``state.info["failed"]`` and has ``failure_obs``), as pure functions of one
    seed; raises ValueError for a config that ``cfg.validate`` refuses."""
    cfg.validate()
    n_envs = cfg.num_envs
    obs_size, act_size = env.observation_size, env.action_size
    steps_per_period = cfg.update_every // n_envs
    n_periods = cfg.total_steps // cfg.update_every
    gradient_steps = cfg.update_every * cfg.updates_per_step
    n_rounds = -(-gradient_steps // cfg.pi_update_every)
    grid = safety_filter.action_grid(cfg.action_grid_size, act_size)
    update = sac.make_update(cfg)
    dtype, q = cfg.dtype, networks.q_hat(cfg)
    start_env = env if start_env is None else start_env
    uncertain_starts = cfg.exploration == "uncertain_starts"
    pooled = cfg.viable_start or uncertain_starts

    def start_pool(key, state_critic, supervisor) -> StartPool:
        """Candidate starts, weighted by the supervisor's Q̂_V (``viable_start``)
        or by the dispute of the run's own critics (``uncertain_starts``).
        Drawn once per update period, since scoring costs a grid of critic
        calls per candidate."""
        candidates = jax.vmap(start_env.reset)(jax.random.split(key, cfg.viable_start_tries))
        if uncertain_starts:
            weight = exploration.start_dispute(state_critic, candidates.obs, grid, q)
        else:
            safe = safety_filter.safe_masks(supervisor, candidates.obs, grid, q)
            weight = safe.any(axis=-1).astype(jnp.float32)
        return StartPool(candidates, weight)

    def reset(key, pool: StartPool | None):
        """A fresh episode. With ``viable_start``, a random viable candidate of
        the pool; with ``uncertain_starts``, in a share of the episodes, a
        candidate drawn by its dispute. Otherwise, or when every weight is 0,
        the env's own start."""
        if not pooled:
            return env.reset(key)
        if uncertain_starts:
            k_default, k_pick, k_share = jax.random.split(key, 3)
        else:
            k_default, k_pick = jax.random.split(key)
        weight = pool.weight
        usable = (weight > 0).any()
        if uncertain_starts:
            usable &= jax.random.uniform(k_share) < cfg.uncertain_start_share
        pick = jax.random.categorical(k_pick, jnp.log(weight))
        chosen = jax.tree.map(lambda x: x[jnp.where(usable, pick, 0)], pool.states)
        return where_tree(usable, chosen, env.reset(k_default))

    def init(
        key, hp: HParams | None = None, learner: sac.Learner | None = None, supervisor=None
    ) -> TrainState:
        if supervisor is None and (cfg.safety_filter or cfg.viable_start):
            raise ValueError("safety_filter and viable_start need a supervisor critic")
        if learner is not None and networks.critic_members(learner.critic) != cfg.critic_ensemble:
            raise ValueError(
                f"the learner to start from has {networks.critic_members(learner.critic)} "
                f"critics; critic_ensemble is {cfg.critic_ensemble}"
            )
        hp = cfg.hparams() if hp is None else hp
        key, k_learner, k_env, k_pool = jax.random.split(key, 4)
        fresh = sac.learner_init(k_learner, obs_size, act_size, cfg, hp)
        if learner is not None:
            fresh = fresh.replace(
                actor=learner.actor,
                critic=learner.critic,
                target_critic=learner.target_critic,
            )
        pool = start_pool(k_pool, fresh.critic, supervisor) if pooled else None
        env_state = jax.vmap(lambda k: reset(k, pool))(jax.random.split(k_env, n_envs))
        return TrainState(
            learner=fresh,
            supervisor=supervisor,
            buffer=buffer.init(cfg.buffer_capacity, obs_size, act_size),
            env_state=env_state,
            start_pool=pool,
            ep_len=jnp.zeros((n_envs,), jnp.int32),
            key=key,
            hp=hp,
        )

    def choose_actions(state: TrainState, key, random_phase):
        """Proposals from the policy (or uniform, while ``random_phase``), then
        the filter when it is on."""
        k_prop, k_filter = jax.random.split(key)
        obs = state.env_state.obs
        mu, log_std = networks.actor_dist(state.learner.actor, obs, dtype)
        k = cfg.filter_samples if cfg.safety_filter else 1
        mu_k = jnp.broadcast_to(mu[:, None], (n_envs, k, act_size))
        ls_k = jnp.broadcast_to(log_std[:, None], (n_envs, k, act_size))
        k_pol, k_uni = jax.random.split(k_prop)
        policy, _ = networks.tanh_gaussian_sample(mu_k, ls_k, k_pol)
        uniform = jax.random.uniform(k_uni, policy.shape, minval=-1.0, maxval=1.0)
        proposals = jnp.where(random_phase, uniform, policy)
        if not cfg.safety_filter:
            no = jnp.zeros((n_envs,), bool)
            return proposals[:, 0], ~no, no
        logits = jax.vmap(
            lambda m, s: safety_filter.policy_grid_logits(m, s, cfg.action_grid_size)
        )(mu, log_std)
        logits = jnp.where(random_phase, 0.0, logits)
        keys = jax.random.split(k_filter, n_envs)
        when_empty = "proposal" if cfg.virtual_step else "safest"

        def one(key, o, props, lg):
            return safety_filter.filter_action(
                key, state.supervisor, o, props, grid, lg, q, when_empty
            )

        return jax.vmap(one)(keys, obs, proposals, logits)

    def env_step(state: TrainState, global_step):
        key, k_act, k_reset = jax.random.split(state.key, 3)
        env_state = state.env_state
        action, has_safe, intervened = choose_actions(state, k_act, global_step < cfg.start_steps)
        stepped = jax.vmap(env.step)(env_state, action)
        # With virtual_step off, an empty set executes the safest action instead.
        virtual = ~has_safe & cfg.virtual_step
        v_obs, v_reward, v_failed, v_terminal = jax.vmap(
            lambda s: safety_filter.virtual_step(env, s)
        )(env_state)
        next_obs = jnp.where(virtual[:, None], v_obs, stepped.obs)
        reward = jnp.where(virtual, v_reward, stepped.reward)
        failed = jnp.where(virtual, v_failed, stepped.info["failed"])
        terminal = jnp.where(virtual, v_terminal, stepped.done)
        ep_len = state.ep_len + 1
        truncated = (ep_len >= cfg.max_ep_len) & (terminal == 0)
        row = buffer.Transition(env_state.obs, action, reward, next_obs, failed, terminal)
        done = (terminal > 0) | truncated
        resets = jax.vmap(lambda k: reset(k, state.start_pool))(jax.random.split(k_reset, n_envs))
        metrics = {
            "failures": jnp.sum(stepped.info["failed"] * ~virtual),
            "episodes": jnp.sum(done),
            "virtual_steps": jnp.sum(virtual),
            "empty_sets": jnp.sum(~has_safe),
            "interventions": jnp.sum(intervened),
            "reward": jnp.sum(reward),
        }
        new_state = state.replace(
            buffer=buffer.add(state.buffer, row),
            env_state=where_tree(done, resets, stepped),
            ep_len=jnp.where(done, 0, ep_len),
            key=key,
        )
        return new_state, metrics

    def gradient_round(carry, _):
        """``pi_update_every`` critic steps, the last of them with the actor."""
        learner, key, buf, hp = carry
        out = {}
        for j in range(cfg.pi_update_every):
            key, k_batch, k_update = jax.random.split(key, 3)
            batch = buffer.sample(buf, k_batch, cfg.batch_size)
            last = j == cfg.pi_update_every - 1
            learner, out = update(learner, batch=batch, hp=hp, key=k_update, update_actor=last)
        return (learner, key, buf, hp), out

    def updates(state: TrainState, hp: HParams):
        key, k_updates = jax.random.split(state.key)
        (learner, _, _, _), out = jax.lax.scan(
            gradient_round,
            (state.learner, k_updates, state.buffer, hp),
            None,
            length=n_rounds,
        )
        return state.replace(learner=learner, key=key), jax.tree.map(jnp.mean, out)

    def no_updates(state: TrainState, hp: HParams):
        return state, {"q_loss": jnp.float32(jnp.nan), "violation": jnp.float32(0.0)}

    def period(state: TrainState, period_idx):
        if pooled:
            key, k_pool = jax.random.split(state.key)
            pool = start_pool(k_pool, state.learner.critic, state.supervisor)
            state = state.replace(key=key, start_pool=pool)
        first = period_idx * cfg.update_every
        steps = first + jnp.arange(steps_per_period) * n_envs
        state, m = jax.lax.scan(env_step, state, steps)
        metrics = jax.tree.map(jnp.sum, m)
        ready = first + cfg.update_every > cfg.update_after
        hp = period_hparams(cfg, state.hp, first)
        state, upd = jax.lax.cond(ready, updates, no_updates, state, hp)
        metrics.update(upd)
        metrics["nonfinite"] = ~all_finite(state.learner) | (ready & ~jnp.isfinite(upd["q_loss"]))
        metrics["penalty"] = state.learner.penalty.value
        metrics["alpha"] = jnp.exp(state.learner.log_alpha)
        return state, metrics

    def run_chunk(state: TrainState, periods):
        return jax.lax.scan(period, state, periods)

    def train(key, hp: HParams | None = None):
        return run_chunk(init(key, hp), jnp.arange(n_periods))

    return Trainer(cfg, init, run_chunk, train, n_periods)
