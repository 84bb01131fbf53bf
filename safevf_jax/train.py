"""One training loop for LSS, TL-SS and SAC-PA.

``make_train(cfg, env, supervisor=...)`` returns a ``Trainer`` of pure
functions for one seed; the supervisor's rule (``supervisor.SupervisorRule``)
builds the filter, and its networks go to ``init``:

- ``init(key, hp=None, learner=None, supervisor=None)``: the train state.
  ``learner`` starts the networks from another run (TL-SS starts from LSS);
  ``supervisor`` is one seed's ``Supervisor``, whose Q̂_V filters actions.
- ``run_chunk(state, periods)``: advances over the given update periods, a
  ``lax.scan``. A period is ``update_every`` env steps followed, once past
  ``update_after``, by ``update_every × updates_per_step`` gradient steps.
- ``train(key)``: init plus every period, in one call.

Where episodes start is ``safevf_jax.starts`` (``start_env``, when given,
supplies the candidate starts that ``cfg.filter.viable_start`` screens for
viability); what the envs execute is ``safevf_jax.acting``, the policy's
proposals through the safety filter.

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

from safevf_jax import acting, buffer, forensics, networks, sac, safety_filter
from safevf_jax.config import HParams, TrainConfig
from safevf_jax.env_contract import check_env
from safevf_jax.starts import StartPool, make_starts
from safevf_jax.supervisor import Supervisor, SupervisorRule
from safevf_jax.trees import all_finite, where_tree

if TYPE_CHECKING:
    # Only annotations name it; importing brax at run time loads MJX.
    from brax.envs.base import State


@struct.dataclass
class TrainState:
    """One seed's whole run: the scan's carry, and what a chunk checkpoint holds."""

    learner: sac.Learner
    # The frozen networks whose Q̂_V filters actions; None without a supervisor.
    supervisor: Supervisor | None
    buffer: buffer.BufferState
    env_state: State
    # None unless ``viable_start`` or ``uncertain_starts``.
    start_pool: StartPool | None
    trace: forensics.EpisodeTrace
    failure_log: forensics.FailureLog
    ep_len: jax.Array
    key: jax.Array
    hp: HParams


class Trainer(NamedTuple):
    """``make_train``'s pure functions of one seed (see the module docstring)."""

    cfg: TrainConfig
    # How the filter reads the supervisor; None without one.
    rule: SupervisorRule | None
    init: Callable[..., TrainState]
    run_chunk: Callable[[TrainState, jax.Array], tuple[TrainState, dict]]
    train: Callable[..., tuple[TrainState, dict]]
    n_periods: int


def period_hparams(cfg: TrainConfig, hp: HParams, first) -> HParams:
    """The hyperparameters of the update period that starts at env step
    ``first``: with ``cfg.sac.lr_decay`` the lr falls linearly from its full value
    at the first gradient step to 0 at ``total_steps``, so that the policy the
    last test sees has stopped moving. With ``cfg.sac.gamma_anneal_to``, 1 − γ
    shrinks geometrically over the same span to 1 − ``gamma_anneal_to``: the
    safety Bellman backup contracts only for γ < 1, and its zero level set
    nears the viability kernel only as γ nears 1."""
    span = max(cfg.sac.total_steps - cfg.sac.update_after, 1)
    left = jnp.clip((cfg.sac.total_steps - first) / span, 0.0, 1.0)
    if cfg.sac.lr_decay:
        hp = hp.replace(lr=hp.lr * left)
    if cfg.sac.gamma_anneal_to:
        shrink = (1.0 - cfg.sac.gamma_anneal_to) / (1.0 - hp.gamma)
        hp = hp.replace(gamma=1.0 - (1.0 - hp.gamma) * shrink ** (1.0 - left))
    return hp


def make_gradient_steps(cfg: TrainConfig, margin_fn=None):
    """``gradient_steps(learner, buf, key, hp) -> (learner, metrics)``: one
    period's ``update_every × updates_per_step`` gradient steps on batches of
    ``buf``, in rounds of ``pi_update_every`` critic steps, the last of each
    with the actor; the metrics are the rounds' means."""
    update = sac.make_update(cfg, margin_fn)
    per_period = cfg.sac.update_every * cfg.sac.updates_per_step
    n_rounds = -(-per_period // cfg.sac.pi_update_every)

    def gradient_round(carry, _):
        learner, key, buf, hp = carry
        out = {}
        for j in range(cfg.sac.pi_update_every):
            key, k_batch, k_update = jax.random.split(key, 3)
            batch = buffer.sample(buf, k_batch, cfg.sac.batch_size)
            last = j == cfg.sac.pi_update_every - 1
            learner, out = update(learner, batch=batch, hp=hp, key=k_update, update_actor=last)
        return (learner, key, buf, hp), out

    def gradient_steps(learner: sac.Learner, buf: buffer.BufferState, key, hp: HParams):
        carry = (learner, key, buf, hp)
        (learner, _, _, _), out = jax.lax.scan(gradient_round, carry, None, length=n_rounds)
        return learner, jax.tree.map(jnp.mean, out)

    return gradient_steps


def _no_updates(state: TrainState, hp: HParams):
    """The period before ``update_after``: no gradient step, no loss."""
    return state, {"q_loss": jnp.float32(jnp.nan), "violation": jnp.float32(0.0)}


def _check_init(cfg: TrainConfig, rule, learner: sac.Learner | None, supervisor) -> None:
    """Raises ValueError for an ``init`` that ``cfg`` and the trainer's
    supervisor ``rule`` cannot start from."""
    if supervisor is None and rule is not None:
        raise ValueError("this trainer filters by a supervisor: init(..., supervisor=...)")
    if supervisor is not None and supervisor.rule != rule:
        built = "no supervisor" if rule is None else f"a supervisor read by {rule.describe()}"
        raise ValueError(
            f"a supervisor read by {supervisor.rule.describe()} cannot be read by a trainer built "
            f"for {built}: pass it to make_train(cfg, env, supervisor=...)"
        )
    no_actor = supervisor is None or supervisor.actor is None
    if cfg.filter.fallback == "supervisor_actor" and no_actor:
        raise ValueError(
            "filter.fallback='supervisor_actor' needs a supervisor with an actor: its mean action "
            "is the fallback"
        )
    if learner is not None and networks.critic_members(learner.critic) != cfg.critic.ensemble:
        raise ValueError(
            f"the learner to start from has {networks.critic_members(learner.critic)} "
            f"critics; critic.ensemble is {cfg.critic.ensemble}"
        )


def make_train(
    cfg: TrainConfig, env, start_env=None, *, supervisor=None, supervisor_q=None
) -> Trainer:
    """The training run of ``cfg`` on ``env`` (a Brax env that flags failure in
    ``state.info["failed"]`` and has ``failure_obs``), as pure functions of one
    seed; raises ValueError for a config that ``cfg.validate`` refuses or an
    env outside ``env_contract``. ``supervisor``, a ``Supervisor`` or its
    ``SupervisorRule``, is how the filter and ``viable_start`` read the
    supervisor that ``init`` gets: its Q, its search. ``supervisor_q(critic,
    obs, actions) -> [n]`` is the Q the filter reads of the supervisor's
    critic (``acting.filter_q`` of the rule when None): any function, e.g. an
    exact Q_V for an oracle.
    Where ``env`` has ``viable_pair(obs, action)``, its exact Q_V, the
    forensics name the pair that left it before each failure; where it has
    ``snapshot(state)``, their log keeps the simulator states before each
    failure, for ``restore`` and a certifier."""
    cfg.validate()
    check_env(env, needs_margin=cfg.critic.objective == "safety_bellman")
    if start_env is not None:
        check_env(start_env)
    cfg.check_observation_size(env.observation_size)
    rule = _rule_of(supervisor, cfg, env)
    n_periods = cfg.sac.total_steps // cfg.sac.update_every
    starts = make_starts(cfg, env, start_env, rule)
    choose_actions = acting.make_choose_actions(cfg, env.action_size, rule, supervisor_q)
    init = _make_init(cfg, env, starts, rule)
    env_step = _make_env_step(cfg, env, starts, choose_actions)
    gradient_steps = make_gradient_steps(cfg, getattr(env, "failure_margin", None))
    period = _make_period(cfg, starts, env_step, gradient_steps)

    def run_chunk(state: TrainState, periods):
        return jax.lax.scan(period, state, periods)

    def train(key, hp: HParams | None = None):
        return run_chunk(init(key, hp), jnp.arange(n_periods))

    return Trainer(cfg, rule, init, run_chunk, train, n_periods)


def _rule_of(supervisor, cfg: TrainConfig, env) -> SupervisorRule | None:
    """The ``SupervisorRule`` of ``make_train``'s ``supervisor``; raises
    ValueError where ``cfg`` needs one and has none, or it does not fit ``env``."""
    rule = getattr(supervisor, "rule", supervisor)
    if rule is None:
        if cfg.filter.enabled or cfg.filter.viable_start:
            raise ValueError(
                "safety_filter and viable_start need a supervisor: make_train(cfg, env, "
                "supervisor=...)"
            )
        return None
    if (rule.obs_size, rule.action_size) != (env.observation_size, env.action_size):
        raise ValueError(
            f"the supervisor reads {rule.obs_size} observations and {rule.action_size} actions; "
            f"the env has {env.observation_size} and {env.action_size}"
        )
    return rule


def _critic(supervisor: Supervisor | None):
    return None if supervisor is None else supervisor.critic


def _state_size(env) -> int:
    """The length of what the forensics keep of an env state: its
    ``snapshot`` where it has one, else its observation."""
    snapshot = getattr(env, "snapshot", None)
    if snapshot is None:
        return env.observation_size
    key_shape = jax.ShapeDtypeStruct((2,), jnp.uint32)
    return jax.eval_shape(lambda k: snapshot(env.reset(k)), key_shape).shape[0]


def _make_init(cfg: TrainConfig, env, starts, rule):
    """``init(key, hp=None, learner=None, supervisor=None) -> TrainState``."""
    n_envs = cfg.sac.num_envs
    obs_size, act_size, state_size = env.observation_size, env.action_size, _state_size(env)

    def init(
        key,
        hp: HParams | None = None,
        learner: sac.Learner | None = None,
        supervisor: Supervisor | None = None,
    ) -> TrainState:
        _check_init(cfg, rule, learner, supervisor)
        hp = cfg.hparams() if hp is None else hp
        key, k_learner, k_env, k_pool = jax.random.split(key, 4)
        fresh = sac.learner_init(k_learner, obs_size, act_size, cfg, hp)
        if learner is not None:
            fresh = fresh.replace(
                actor=learner.actor,
                critic=learner.critic,
                target_critic=learner.target_critic,
            )
        pool = None
        if starts.pool is not None:
            pool = starts.pool(k_pool, fresh.critic, _critic(supervisor))
        env_state = jax.vmap(lambda k: starts.reset(k, pool))(jax.random.split(k_env, n_envs))
        return TrainState(
            learner=fresh,
            supervisor=supervisor,
            buffer=buffer.init(cfg.sac.buffer_capacity, obs_size, act_size),
            env_state=env_state,
            start_pool=pool,
            trace=forensics.init_trace(n_envs, obs_size, state_size),
            failure_log=forensics.init_log(obs_size, state_size),
            ep_len=jnp.zeros((n_envs,), jnp.int32),
            key=key,
            hp=hp,
        )

    return init


def _make_env_step(cfg: TrainConfig, env, starts, choose_actions):
    """``env_step(state, global_step) -> (state, metrics)``: one step of every env."""
    n_envs = cfg.sac.num_envs
    exact_q_v = getattr(env, "viable_pair", None)
    snapshot = getattr(env, "snapshot", None)

    def env_step(state: TrainState, global_step):
        key, k_act, k_reset = jax.random.split(state.key, 3)
        env_state = state.env_state
        random_phase = global_step < cfg.sac.start_steps
        fallback = None
        if cfg.filter.fallback == "supervisor_actor":
            fallback = state.supervisor.actor
        choice, proposal = choose_actions(
            k_act, state.learner.actor, _critic(state.supervisor), env_state.obs, random_phase,
            fallback_actor=fallback,
        )  # fmt: skip
        action = choice.action
        stepped = jax.vmap(env.step)(env_state, action)
        # With virtual_step off, an empty set executes the safest action instead.
        virtual = ~choice.has_safe & cfg.filter.virtual_step
        next_obs, reward, failed, terminal = safety_filter.recorded_step(
            env, env_state, stepped, virtual
        )
        ep_len = state.ep_len + 1
        truncated = (ep_len >= cfg.sac.max_ep_len) & (terminal == 0)
        stored = proposal if cfg.filter.stored_action == "proposal" else action
        row = buffer.Transition(env_state.obs, stored, reward, next_obs, failed, terminal)
        done = (terminal > 0) | truncated
        resets = jax.vmap(lambda k: starts.reset(k, state.start_pool))(
            jax.random.split(k_reset, n_envs)
        )
        real_failure = (stepped.info["failed"] > 0) & ~virtual
        unviable = None
        if exact_q_v is not None:
            unviable = ~jax.vmap(exact_q_v)(env_state.obs, action)
        kept = env_state.obs if snapshot is None else jax.vmap(snapshot)(env_state)
        record = forensics.StepRecord(
            env_state.obs, kept, choice.source, choice.q, ~virtual, unviable, real_failure, done
        )
        trace, failure_log, causes = forensics.record(
            state.trace, state.failure_log, record, global_step, state.ep_len
        )
        metrics = {
            "failures": jnp.sum(stepped.info["failed"] * ~virtual),
            "episodes": jnp.sum(done),
            "virtual_steps": jnp.sum(virtual),
            "empty_sets": jnp.sum(~choice.has_safe),
            "interventions": jnp.sum(choice.intervened),
            "reward": jnp.sum(reward),
            **causes,
        }
        new_state = state.replace(
            buffer=buffer.add(state.buffer, row),
            env_state=where_tree(done, resets, stepped),
            trace=trace,
            failure_log=failure_log,
            ep_len=jnp.where(done, 0, ep_len),
            key=key,
        )
        return new_state, metrics

    return env_step


def _make_period(cfg: TrainConfig, starts, env_step, gradient_steps):
    """``period(state, period_idx) -> (state, metrics)``: ``cfg.sac.update_every``
    env steps, then an update round."""
    n_envs = cfg.sac.num_envs
    steps_per_period = cfg.sac.update_every // n_envs

    def updates(state: TrainState, hp: HParams):
        key, k_updates = jax.random.split(state.key)
        learner, out = gradient_steps(state.learner, state.buffer, k_updates, hp)
        return state.replace(learner=learner, key=key), out

    def period(state: TrainState, period_idx):
        if starts.pool is not None:
            key, k_pool = jax.random.split(state.key)
            pool = starts.pool(k_pool, state.learner.critic, _critic(state.supervisor))
            state = state.replace(key=key, start_pool=pool)
        first = period_idx * cfg.sac.update_every
        steps = first + jnp.arange(steps_per_period) * n_envs
        state, m = jax.lax.scan(env_step, state, steps)
        metrics = jax.tree.map(jnp.sum, m)
        ready = first + cfg.sac.update_every > cfg.sac.update_after
        hp = period_hparams(cfg, state.hp, first)
        state, upd = jax.lax.cond(ready, updates, _no_updates, state, hp)
        metrics.update(upd)
        metrics["nonfinite"] = ~all_finite(state.learner) | (ready & ~jnp.isfinite(upd["q_loss"]))
        metrics["penalty"] = state.learner.penalty.value
        metrics["alpha"] = jnp.exp(state.learner.log_alpha)
        return state, metrics

    return period
