"""What software and hardware a run came from: ``results.json`` and every
checkpoint's ``config.json`` record it, since bit-identity holds only on the
same software, CPU and device count (docs/reliability.md)."""

from __future__ import annotations

import importlib.metadata
import platform
import shlex
import subprocess
import sys
from pathlib import Path

import jax

# The packages whose versions decide a run's numbers.
PACKAGES = (
    "safevf-jax", "jax", "jaxlib", "brax", "flax", "optax", "orbax-checkpoint", "mujoco",
    "hj_reachability", "numpy",
)  # fmt: skip
_SOURCE = Path(__file__).resolve().parents[1]


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(_SOURCE), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _cpuinfo(*keys: str) -> str | None:
    """The value of the first ``/proc/cpuinfo`` line that starts with one of
    ``keys``; None off Linux or where there is none."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return None
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith(keys)), None)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform``'s)."""
    model = _cpuinfo("model name")
    return model if model is not None else platform.processor() or platform.machine()


# The vector extensions XLA's CPU backend may compile for: two machines that
# differ in them may round the same program differently.
_ISA_PREFIXES = ("sse", "ssse", "avx", "fma", "f16c", "amx", "asimd", "sve", "neon")


def cpu_isa() -> str:
    """The CPU's vector extensions, sorted and space-separated, from the
    ``flags`` (x86) or ``Features`` (ARM) line of ``/proc/cpuinfo``; "" where
    there is none."""
    flags = (_cpuinfo("flags", "Features") or "").split()
    return " ".join(sorted({f for f in flags if f.startswith(_ISA_PREFIXES)}))


def record() -> dict:
    """The commit of the source this process runs (None outside a git
    checkout, as from an installed wheel) and whether its tracked files had
    changes; the command line; the versions of ``PACKAGES`` (None where not
    installed); the Python version, the CPU and its vector extensions, and the
    XLA devices."""
    # Only a checkout of this source counts: an installed wheel may sit in a
    # venv inside some other repository.
    top = _git("rev-parse", "--show-toplevel")
    commit = _git("rev-parse", "HEAD") if top and Path(top).resolve() == _SOURCE else None
    dirty = None if commit is None else bool(_git("status", "--porcelain", "--untracked-files=no"))
    devices = jax.devices()
    return {
        "commit": commit,
        "dirty": dirty,
        "command": shlex.join(sys.orig_argv),
        "versions": {name: _version(name) for name in PACKAGES},
        "python": platform.python_version(),
        "cpu": cpu_model(),
        "cpu_isa": cpu_isa(),
        "platform": devices[0].platform,
        "device_count": len(devices),
    }
