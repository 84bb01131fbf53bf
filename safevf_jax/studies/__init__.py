"""The built-in studies, a module each: its ``StudySpec`` (presets, task
settings, envs, ground truth). ``experiments.ENV`` is each one's command line."""

from __future__ import annotations

import importlib

STUDIES = ("hovership", "cartpole", "pendulum", "pointmass", "hopper")


def builtin_spec(env_name: str):
    """The ``StudySpec`` of the built-in study of ``env_name``."""
    if env_name not in STUDIES:
        raise ValueError(f"no built-in study of env {env_name!r}: allowed {', '.join(STUDIES)}")
    return importlib.import_module(f"{__name__}.{env_name}").SPEC
