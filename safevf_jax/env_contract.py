"""What an env must offer to be trained on, checked on its reset by shape, before any compile.

The contract (docs/own-env.md):
- ``observation_size`` and ``action_size``: positive integers; the learner
  acts in [-1, 1] ** action_size, so the env maps that box onto its controls;
- flat observations: ``reset(key).obs`` of shape ``(observation_size,)``;
- ``state.info["failed"]``, a scalar, set by ``reset`` (to 0) and by ``step``;
- ``failure_obs(state)``: the observation of the failure state closest to
  ``state``, shaped like an observation;
- ``state.info["goal"]``, a scalar set the same way, where a task ends its
  episodes at a goal;
- ``failure_margin(obs)``, a scalar, positive away from failure and at most 0
  on it, where ``supervisor_objective`` is ``safety_bellman``;
- optionally ``viable_pair(obs, action)``, the exact Q_V as a bool, where the
  env knows it: the forensics then trace each failure to the pair that left it;
- optionally ``snapshot(state)``, a flat array, and ``restore(state, snapshot)``:
  the failure log keeps snapshots, and ``truth.certify`` judges them.

``SafeEnv`` gives any Brax env all but the first two.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _size(env, name: str) -> int:
    value = getattr(env, name, None)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"env.{name}={value!r}: must be a positive integer")
    return value


def _scalar_info(state, key: str, where: str, hint: str) -> None:
    info = getattr(state, "info", None)
    if not isinstance(info, dict) or key not in info:
        raise ValueError(f"{where}.info has no {key!r}: {hint}")
    if jnp.shape(info[key]) != ():
        raise ValueError(
            f"{where}.info[{key!r}] has shape {jnp.shape(info[key])}: must be a scalar"
        )


def _margin(env, obs) -> None:
    if not callable(getattr(env, "failure_margin", None)):
        raise ValueError(
            f"{type(env).__name__} has no failure_margin(obs): "
            "supervisor_objective='safety_bellman' backs it up"
        )
    margin = jax.eval_shape(env.failure_margin, obs)
    if getattr(margin, "shape", None) != ():
        raise ValueError(
            f"env.failure_margin(obs) has shape {getattr(margin, 'shape', None)}: must be a scalar"
        )


def check_env(env, needs_goal: bool = False, needs_margin: bool = False) -> None:
    """Raises ValueError, one line naming what is wrong, for an env outside the contract."""
    obs_size = _size(env, "observation_size")
    _size(env, "action_size")
    if not callable(getattr(env, "failure_obs", None)):
        raise ValueError(
            f"{type(env).__name__} has no failure_obs(state): wrap it in "
            "envs.SafeEnv(env, failure_fn, failure_obs_fn)"
        )
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(env.reset, key)
    if state.obs.shape != (obs_size,):
        raise ValueError(
            f"env.reset(key).obs has shape {state.obs.shape}: observations must be flat, "
            f"shape (observation_size,) = ({obs_size},)"
        )
    # The reset alone is traced: tracing an MJX step costs half a minute the
    # first time. A step must keep the reset's info keys anyway, or the scan
    # over steps cannot carry its state.
    hint = "wrap the env in envs.SafeEnv(env, failure_fn), or set it (1.0 on failure, else 0.0)"
    _scalar_info(state, "failed", "env.reset(key)", hint)
    if needs_goal:
        _scalar_info(
            state, "goal", "env.reset(key)",
            "the task's tests read it (1.0 where the episode ends at its goal, else 0.0)",
        )  # fmt: skip
    if needs_margin:
        _margin(env, state.obs)
    failure = jax.eval_shape(env.failure_obs, state)
    if getattr(failure, "shape", None) != (obs_size,):
        raise ValueError(
            f"env.failure_obs(state) has shape {getattr(failure, 'shape', None)}: must be an "
            f"observation, shape ({obs_size},)"
        )
