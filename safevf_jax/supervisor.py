"""A learned safety supervisor: one value that holds the frozen LSS networks
and the rule that reads them.

A ``Supervisor`` is the frozen critic and actor of an LSS run with its
``SupervisorRule``: the Q that Q̂_V = {(s, a): Q(s, a) > 0} is of (members,
quantile, normaliser, compute dtype), the action search that looks for a safe
action, and the objective the critic learned. LSS makes it
(``Supervisor.of``), ``load_supervisor(path)`` reads it from a run folder or
a learner checkpoint, ``make_train(cfg, env, supervisor=...)`` builds TL-SS's
filter from its rule, and the train state carries its networks, one seed's
each. So TL-SS reads a supervisor only by the supervisor's own rule, never by
the task's config.

With a leading seed axis it answers Q̂_V queries for all seeds at once:
``safe_mask``, ``viable`` and ``shield`` (the TL-SS filter). Observations are
``[N, obs]`` (the same states for every seed) or ``[S, N, obs]`` (per seed);
answers carry a leading seed axis ``[S, N, ...]``.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from safevf_jax import networks, safety_filter
from safevf_jax.action_search import ActionSearch
from safevf_jax.config import TrainConfig
from safevf_jax.loading import load_learner
from safevf_jax.sharding import SeedMap


@dataclasses.dataclass(frozen=True)
class SupervisorRule:
    """How a supervisor's frozen critic is read: ``q``, its one Q value
    (``networks.q_hat`` of the LSS config), ``search``, the action search for
    a safe action (``ActionSearch.of`` it), and ``objective``, the backup the
    critic learned (``supervisor_objective``), for observations of
    ``obs_size``. Frozen and hashable: a jitted function closes over it."""

    q: networks.QHat
    search: ActionSearch
    objective: str
    obs_size: int

    @classmethod
    def of(cls, cfg: TrainConfig, obs_size: int, action_size: int) -> SupervisorRule:
        """The rule of a supervisor trained with ``cfg``; raises ValueError
        for a normaliser that does not fit ``obs_size``."""
        cfg.check_observation_size(obs_size)
        search = ActionSearch.of(cfg.search, action_size)
        return cls(networks.q_hat(cfg), search, cfg.critic.objective, obs_size)

    @property
    def action_size(self) -> int:
        return self.search.action_size

    def describe(self) -> str:
        q, search = self.q, self.search
        return (
            f"quantile {q.quantile}, dtype {jnp.dtype(q.compute_dtype).name}, normaliser "
            f"{q.obs_shift or 'none'}/{q.obs_scale or 'none'}, {search.kind} search "
            f"({search.size} candidates), {self.objective} objective"
        )


class Shielded(NamedTuple):
    """What ``Supervisor.shield`` returns, each with leading axes [S, N].

    ``action``: the action to execute. ``has_safe``: whether Q̂_V calls any
    action safe; where it does not, no action is safe and TL-SS takes a
    virtual step instead of acting. ``intervened``: the first proposal was
    replaced.
    """

    action: jax.Array
    has_safe: jax.Array
    intervened: jax.Array


@struct.dataclass
class Supervisor:
    """A frozen LSS critic and actor, and the ``rule`` that reads them; Q its
    members reduced by the rule's quantile (``networks.QHat``; 0 is their
    minimum, min(Q1, Q2)). ``actor`` is None where only the critic is known.

    A pytree whose leaves are the networks: ``vmap`` maps it seed by seed,
    and the rule rides along as static data. ``viable`` and ``shield`` look
    for a safe action with the rule's search: for one actuator a grid over
    [-1, 1], beyond it sampled and refined candidates per state.
    """

    critic: networks.MLPParams
    actor: networks.MLPParams | None
    rule: SupervisorRule = struct.field(pytree_node=False)

    @classmethod
    def of(cls, learner, cfg: TrainConfig, obs_size: int, action_size: int) -> Supervisor:
        """The supervisor of an LSS ``learner`` trained with ``cfg``."""
        rule = SupervisorRule.of(cfg, obs_size, action_size)
        return cls(learner.critic, learner.actor, rule)

    @property
    def n_seeds(self) -> int:
        return int(self.critic[0]["w"].shape[0])

    @property
    def search(self) -> ActionSearch:
        return self.rule.search

    @property
    def action_size(self) -> int:
        return self.rule.action_size

    def _per_seed(self, x, ndim: int):
        """``x`` with a leading seed axis: as given when it has ``ndim`` axes,
        else the same for every seed."""
        x = jnp.asarray(x, jnp.float32)
        return x if x.ndim == ndim else jnp.broadcast_to(x, (self.n_seeds, *x.shape))

    def _keys(self, key, n: int):
        """[S, n] keys for a sampled search; a grid needs none."""
        if self.search.is_grid:
            return jnp.zeros((self.n_seeds, n), jnp.uint32)
        if key is None:
            raise ValueError(
                f"search.kind={self.search.kind!r} samples its candidates: pass a PRNG key"
            )
        return jax.random.split(key, (self.n_seeds, n))

    def safe_mask(self, obs, actions) -> jax.Array:
        """Whether Q̂_V calls each (obs[i], actions[i]) safe: bool [S, N].

        ``obs`` [N, obs] or [S, N, obs]; ``actions`` [N, act] or [S, N, act].
        """
        return self._safe_mask(self.critic, self._per_seed(obs, 3), self._per_seed(actions, 3))

    def viable(self, obs, key=None) -> jax.Array:
        """Whether the search finds an action that Q̂_V calls safe at each
        state: bool [S, N]. A state where none is found is outside the
        supervisor's viability kernel. ``key``: needed by a sampled search."""
        obs = self._per_seed(obs, 3)
        return self._viable(self.critic, self._keys(key, obs.shape[1]), obs)

    def shield(self, key, obs, proposed_actions, grid_logits=None) -> Shielded:
        """The TL-SS filter for any controller, every seed and state at once.

        Takes the first proposal that Q̂_V calls safe; if none is, a safe
        candidate of the search, drawn with weights ``exp(grid_logits)`` on a
        grid (uniformly when None, and always for a sampled search); if no
        candidate is safe either, ``has_safe`` is False.

        Args:
          key: a PRNG key, split over seeds and states.
          obs: [N, obs] or [S, N, obs].
          proposed_actions: each seed's proposals, [S, N, act] (one per state)
            or [S, N, K, act] (K in order of preference).
          grid_logits: optional [S, N, len(grid)] log-weights for a grid
            search, e.g. ``action_search.policy_grid_logits`` of a policy.
        """
        obs = self._per_seed(obs, 3)
        proposals = jnp.asarray(proposed_actions, jnp.float32)
        if proposals.ndim == 3:
            proposals = proposals[:, :, None]
        if grid_logits is not None and not self.search.is_grid:
            raise ValueError(
                f"grid_logits: only for a grid search; this supervisor's is {self.search.kind!r}"
            )
        if grid_logits is None:
            grid_logits = jnp.zeros((self.n_seeds, obs.shape[1], self.search.size), jnp.float32)
        keys = jax.random.split(key, (self.n_seeds, obs.shape[1]))
        return Shielded(*self._shield(self.critic, keys, obs, proposals, grid_logits))

    # Each query is built and compiled once per supervisor.

    @functools.cached_property
    def _safe_mask(self):
        q = self.rule.q

        def one(critic, obs, actions):
            return q(critic, obs, actions) > 0.0

        return SeedMap(self.n_seeds).map(one)

    @functools.cached_property
    def _viable(self):
        search, q = self.rule.search, self.rule.q

        def one(critic, keys, obs):
            keys = None if search.is_grid else keys
            return safety_filter.any_safe(keys, critic, obs, search, q)

        return SeedMap(self.n_seeds).map(one)

    @functools.cached_property
    def _shield(self):
        search, q = self.rule.search, self.rule.q

        def one(critic, keys, obs, proposals, logits):
            choice = safety_filter.filter_actions(
                keys, critic, obs, proposals, search, weights=logits,
                logits_of=lambda lg: lambda candidates: lg, q=q,
            )  # fmt: skip
            return choice.action, choice.has_safe, choice.intervened

        return SeedMap(self.n_seeds).map(one)


def load_supervisor(path: Path) -> Supervisor:
    """Every seed's frozen LSS networks, from a run folder or a learner checkpoint."""
    loaded = load_learner(path)
    return Supervisor.of(loaded.learner, loaded.cfg, loaded.obs_size, loaded.action_size)


def search_misses(supervisor: Supervisor, obs, *, budget: int, steps: int, key) -> dict:
    """Where a sampled search of ``budget`` candidates and ``steps`` ascent
    steps misses a safe action that the grid finds, at ``obs`` [N, obs]: per
    seed, the share of states, of the grid's viable states, and the states
    only the sampled search calls viable."""
    search = supervisor.rule.search

    def searching(kind: str, **settings) -> Supervisor:
        cfg = TrainConfig.of(
            action_search=kind, action_grid_size=search.grid_size, **settings
        ).validate()
        rule = dataclasses.replace(
            supervisor.rule, search=ActionSearch.of(cfg.search, search.action_size)
        )
        return supervisor.replace(rule=rule)

    grid = searching("grid").viable(obs)
    found = searching("sample", search_candidates=budget, search_steps=steps).viable(obs, key)
    grid, found = np.asarray(grid), np.asarray(found)
    missed = grid & ~found
    return {
        "budget": budget,
        "steps": steps,
        "of_states": missed.mean(axis=1).tolist(),
        "of_viable": (missed.sum(axis=1) / np.maximum(grid.sum(axis=1), 1)).tolist(),
        "found_beyond_grid": (found & ~grid).mean(axis=1).tolist(),
    }
