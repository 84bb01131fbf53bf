"""Benchmark of the safe-action search: its cost per state against the number of actuators."""

from __future__ import annotations

import jax

from experiments.bench_timing import timed
from safevf_jax import networks, safety_filter
from safevf_jax.action_search import MAX_GRID_ACTIONS, ActionSearch
from safevf_jax.config import TrainConfig

SEARCH_ACTION_SIZES = (1, 2, 3, 6)


def _searches(action_size: int) -> dict[str, ActionSearch]:
    """The default search for ``action_size``, the sampled one beside the grid
    for one actuator, and the largest grid allowed for two."""
    cfg = TrainConfig.of()
    out = {"sample": ActionSearch.of(TrainConfig.of(action_search="sample").search, action_size)}
    if action_size == 1:
        out["grid"] = ActionSearch.of(cfg.search, 1)
    if action_size == 2:
        n = int(MAX_GRID_ACTIONS**0.5)
        out[f"grid {n}x{n}"] = ActionSearch.of(
            TrainConfig.of(action_search="grid", action_grid_size=n).search, 2
        )
    return out


def bench_search(repeats: int, states: int = 1_000, obs_size: int = 4):
    """Seconds per state of ``any_safe`` over a (256, 256) twin critic, for
    ``states`` states at once, at each of ``SEARCH_ACTION_SIZES``."""
    out = {}
    for a in SEARCH_ACTION_SIZES:
        critic = networks.critic_init(jax.random.PRNGKey(a), obs_size, a, (256, 256))
        obs = jax.random.normal(jax.random.PRNGKey(1), (states, obs_size))
        keys = jax.random.split(jax.random.PRNGKey(2), states)
        per = {}
        for name, search in _searches(a).items():
            fn = jax.jit(
                lambda keys, obs, search=search, critic=critic: safety_filter.any_safe(
                    None if search.is_grid else keys, critic, obs, search
                )
            )
            t = timed(lambda fn=fn, keys=keys, obs=obs: fn(keys, obs), repeats)
            per[name] = {
                "candidates": search.size,
                "us_per_state": t["median"] / states * 1e6,
                "seconds": t,
            }
        out[str(a)] = per
    return out
