"""Environments for safe-value-function learning, registered with Brax.

``envs.make(name, **kwargs)`` and ``brax.envs.get_environment(name, **kwargs)``
build the same env. Each env flags failure in ``state.info["failed"]`` and has
``failure_obs(state)``, the observation of the closest failure state.
"""

import contextlib
import io
import sys


@contextlib.contextmanager
def _without_warp_notice():
    """mujoco's MJX prints two notices at import when the optional NVIDIA
    Warp backend is absent; they say nothing about these envs' use of it.
    Drops exactly those lines and passes on anything else printed."""
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        yield
    notices = ("Failed to import warp:", "Failed to import mujoco_warp:")
    for line in captured.getvalue().splitlines(keepends=True):
        if not line.startswith(notices):
            sys.stdout.write(line)


# Before any env module: brax's first import loads MJX, and only it prints the notices.
with _without_warp_notice():
    from brax import envs as _brax_envs

from envs.cartpole import CartPole  # noqa: E402
from envs.hopper import SafeHopper, safe_hopper  # noqa: E402
from envs.hovership import Hovership  # noqa: E402
from envs.pendulum import SafePendulum, safe_inverted_pendulum  # noqa: E402
from envs.pointmass import PointMass  # noqa: E402
from envs.safe_env import SafeEnv  # noqa: E402

_REGISTRY = {
    "hovership": Hovership,
    "cartpole": CartPole,
    "safe_inverted_pendulum": safe_inverted_pendulum,
    "pointmass": PointMass,
    "safe_hopper": safe_hopper,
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
    "PointMass",
    "SafeEnv",
    "SafeHopper",
    "SafePendulum",
    "make",
    "names",
    "safe_hopper",
    "safe_inverted_pendulum",
]
