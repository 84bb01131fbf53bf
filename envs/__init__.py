"""Environments for safe-value-function learning, registered with Brax.

``envs.make(name, **kwargs)`` and ``brax.envs.get_environment(name, **kwargs)``
build the same env. Each env flags failure in ``state.info["failed"]`` and has
``failure_obs(state)``, the observation of the closest failure state.
"""

# First: safevf_jax imports brax without mujoco's warp notices.
import safevf_jax  # noqa: F401

# isort: split
from brax import envs as _brax_envs

from envs.cartpole import CartPole
from envs.hovership import Hovership
from envs.pendulum import SafePendulum, safe_inverted_pendulum
from envs.safe_env import SafeEnv

_REGISTRY = {
    "hovership": Hovership,
    "cartpole": CartPole,
    "safe_inverted_pendulum": safe_inverted_pendulum,
}

for _name, _factory in _REGISTRY.items():
    _brax_envs.register_environment(_name, _factory)


def names() -> list[str]:
    return sorted(_REGISTRY)


def make(name: str, **kwargs):
    """Builds a registered env by name; an unknown name raises ValueError."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; known envs: {', '.join(names())}")
    return _REGISTRY[name](**kwargs)


__all__ = [
    "CartPole",
    "Hovership",
    "SafeEnv",
    "SafePendulum",
    "make",
    "names",
    "safe_inverted_pendulum",
]
