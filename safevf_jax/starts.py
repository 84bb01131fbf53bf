"""Where a training episode starts: the env's own start, or a weighted draw from
a pool of candidate starts.

With ``cfg.filter.viable_start`` the supervisor weights each candidate by its Q̂_V (1
where the action search finds a safe action, else 0); with ``uncertain_starts`` exploration
the run's own critics weight it by their dispute over it
(``exploration.start_dispute``). Without either there is no pool.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from safevf_jax import exploration, networks, safety_filter
from safevf_jax.action_search import ActionSearch
from safevf_jax.config import TrainConfig
from safevf_jax.trees import where_tree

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


class Starts(NamedTuple):
    """``make_starts``' pure functions.

    ``pool(key, critic, supervisor) -> StartPool``: fresh candidates, scored
    by the ``supervisor``'s frozen critic or by the run's own ``critic``; None
    when the config draws no pool. ``reset(key, pool) -> State``: one fresh episode.
    """

    pool: Callable[..., StartPool] | None
    reset: Callable[..., State]


def make_starts(cfg: TrainConfig, env, start_env=None, rule=None) -> Starts:
    """The starts of ``cfg``'s episodes in ``env``; the pool's candidates are
    ``start_env``'s resets (``env``'s when None). ``viable_start`` reads the
    supervisor by its ``rule`` (a ``supervisor.SupervisorRule``), the run's
    own critics by ``cfg``."""
    start_env = env if start_env is None else start_env
    uncertain_starts = cfg.exploration.kind == "uncertain_starts"
    if uncertain_starts or not cfg.filter.viable_start:
        search, q = ActionSearch.of(cfg.search, env.action_size), networks.q_hat(cfg)
    else:
        search, q = rule.search, rule.q

    def pool(key, critic, supervisor) -> StartPool:
        """Candidate starts, weighted by the supervisor's Q̂_V (``viable_start``)
        or by the dispute of the run's own critics (``uncertain_starts``).
        Drawn once per update period, since scoring costs a search of critic
        calls per candidate."""
        tries = cfg.filter.viable_start_tries
        key, k_search = search.split(key)
        candidates = jax.vmap(start_env.reset)(jax.random.split(key, tries))
        if uncertain_starts:
            probes = search.draws(k_search)
            weight = exploration.start_dispute(critic, candidates.obs, probes, q)
        else:
            keys = None if search.is_grid else jax.random.split(k_search, tries)
            safe = safety_filter.any_safe(keys, supervisor, candidates.obs, search, q)
            weight = safe.astype(jnp.float32)
        return StartPool(candidates, weight)

    def reset(key, pool: StartPool | None) -> State:
        """A fresh episode. With ``viable_start``, a random viable candidate of
        the pool; with ``uncertain_starts``, in a share of the episodes, a
        candidate drawn by its dispute. Otherwise, or when every weight is 0,
        the env's own start."""
        if pool is None:
            return env.reset(key)
        if uncertain_starts:
            k_default, k_pick, k_share = jax.random.split(key, 3)
        else:
            k_default, k_pick = jax.random.split(key)
        weight = pool.weight
        usable = (weight > 0).any()
        if uncertain_starts:
            usable &= jax.random.uniform(k_share) < cfg.exploration.uncertain_start_share
        pick = jax.random.categorical(k_pick, jnp.log(weight))
        chosen = jax.tree.map(lambda x: x[jnp.where(usable, pick, 0)], pool.states)
        return where_tree(usable, chosen, env.reset(k_default))

    pooled = cfg.filter.viable_start or uncertain_starts
    return Starts(pool if pooled else None, reset)
