"""``safevf_jax.__version__``: the installed distribution's version, whose one
source is pyproject.toml's ``version``; ``0+unknown`` in a source tree that
was never installed."""

from importlib import metadata

try:
    __version__ = metadata.version("safevf-jax")
except metadata.PackageNotFoundError:
    __version__ = "0+unknown"
