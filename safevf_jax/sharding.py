"""Seeds sharded across every visible device, through ``jax.sharding``.

Every per-seed array has the seed axis first; a 1-D mesh named ``"seed"`` and
a ``NamedSharding`` on that axis spread the seeds over the devices, and the
jitted, vmapped chunk then runs each device's seeds where they live. On one
device this is plain vmap. ``SeedMap`` makes any per-seed function one jitted
function of every seed, padded to a count the devices divide.

Across hosts, ``initialize_distributed()`` calls ``jax.distributed.initialize()``
when the process was launched as one of several (see the README). Every
process then runs the same program on its own devices' seeds; ``to_host``
gathers per-seed results onto every process, and only the primary process
writes files.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable
from typing import NoReturn

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_MULTI_PROCESS_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES")
# ``--cpu-devices``'s default: one device per physical core.
AUTO = "auto"
# Seconds without a heartbeat after which jax's coordinator counts a process
# dead and stops the others (jax's default is 100): the bound on how long the
# job outlives a process that dies outside a collective.
HEARTBEAT_TIMEOUT_S = 20


def launched_as_one_of_several() -> bool:
    """Whether this process was launched as one of a multi-process job: a
    SLURM job of several tasks, or the JAX_COORDINATOR_ADDRESS /
    JAX_NUM_PROCESSES variables."""
    slurm_tasks = int(os.environ.get("SLURM_NTASKS", "1") or 1)
    return slurm_tasks > 1 or any(v in os.environ for v in _MULTI_PROCESS_VARS)


def initialize_distributed() -> bool:
    """Joins a multi-process job when launched as part of one; returns whether
    it did. ``jax.distributed`` reads its settings from the environment."""
    if not launched_as_one_of_several():
        return False
    if not jax.distributed.is_initialized():
        jax.distributed.initialize(heartbeat_timeout_seconds=HEARTBEAT_TIMEOUT_S)
    return True


def stop_job(err: BaseException) -> NoReturn:
    """Ends this process of a multi-process job at once, after ``err``.

    jax's own exit would wait at its shutdown barrier for peers that may be
    dead, until the heartbeat timeout; exiting here closes this process's
    connections, so that the other processes' next collective fails at once
    and they stop too. Checkpoints are written whole or not at all, so the
    last complete one stays for ``--resume``."""
    traceback.print_exception(err)
    print(
        f"error: process {jax.process_index()} of {jax.process_count()} stops the job: "
        f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}; "
        "go on with --resume RUN_FOLDER, with as many processes",
        file=sys.stderr,
        flush=True,
    )
    sys.stdout.flush()
    os._exit(1)


def physical_cores(cpuinfo: str = "/proc/cpuinfo", allowed: set[int] | None = None) -> int:
    """The physical cores this process may run on: the distinct (socket, core)
    pairs of its ``allowed`` CPUs in ``cpuinfo``, else the allowed CPUs' count."""
    allowed = os.sched_getaffinity(0) if allowed is None else allowed
    cores, cpu, socket = set(), None, "0"
    try:
        with open(cpuinfo) as f:
            for line in f:
                key, _, value = (part.strip() for part in line.partition(":"))
                if key == "processor":
                    cpu, socket = int(value), "0"
                elif key == "physical id":
                    socket = value
                elif key == "core id" and cpu in allowed:
                    cores.add((socket, value))
    except OSError:
        pass
    return len(cores) or len(allowed)


def parse_cpu_devices(text) -> int | str:
    """``--cpu-devices``: a positive integer, or ``auto``; ValueError otherwise."""
    if text == AUTO:
        return AUTO
    try:
        value = int(text)
    except (TypeError, ValueError):
        value = 0
    if value < 1:
        raise ValueError(f"{text!r} is not a positive integer or {AUTO}")
    return value


def use_cpu_devices(n: int | str | None) -> None:
    """Splits the host CPU into ``n`` XLA devices (None: leave jax's default).

    The seed sharding then runs each device's seeds on its own core: these
    small batched matmuls run faster that way than each one spread over every
    core. ``auto`` is one device per physical core for a process that runs
    alone, and jax's default in a multi-process job, whose launcher has laid
    out its processes already, or once this process runs jax; where
    accelerators exist the seeds go to them and the CPU's devices go unused.
    jax fixes the count at its first computation; raises ValueError if that
    has come and gave another count than an explicit ``n``.
    """
    if n is None:
        return
    if n == AUTO:
        if launched_as_one_of_several():
            return
        try:
            jax.config.update("jax_num_cpu_devices", physical_cores())
        except RuntimeError:
            # jax runs already; its devices are the ones there are.
            pass
        return
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        running = len(jax.devices("cpu"))
        if running != n:
            raise ValueError(
                f"--cpu-devices {n}: this process already runs jax on "
                f"{running} CPU devices; start a new process"
            ) from None


def seed_mesh() -> Mesh:
    return Mesh(np.asarray(jax.devices()), ("seed",))


def padded_count(n_seeds: int) -> int:
    """``n_seeds`` rounded up to a multiple of the device count: the seeds a
    sharded run computes, the real ones first."""
    n_devices = jax.device_count()
    return -(-n_seeds // n_devices) * n_devices


def seed_sharding(n_seeds: int) -> NamedSharding:
    """The sharding of a leading seed axis of ``n_seeds`` over all devices.

    Raises ValueError when the seeds do not divide evenly over the devices
    (``SeedMap`` pads them to ``padded_count`` first).
    """
    n_devices = jax.device_count()
    if n_seeds % n_devices:
        raise ValueError(f"{n_seeds} seeds do not divide evenly over {n_devices} devices")
    return NamedSharding(seed_mesh(), PartitionSpec("seed"))


def replicated() -> NamedSharding:
    """Every device holds the whole array."""
    return NamedSharding(seed_mesh(), PartitionSpec())


def is_primary() -> bool:
    """Whether this process writes the run's files (always, on one host)."""
    return jax.process_index() == 0


def to_host(tree):
    """Every leaf as a numpy array of its whole (all-seed) value, on every process.

    An array whose seeds live partly on other hosts cannot be fetched with
    ``device_get``; it is all-gathered instead.
    """

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))

    return jax.tree.map(one, tree)


def barrier(name: str) -> None:
    """Waits until every process gets here, e.g. until the primary has written a file."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def primary_text(text: str) -> str:
    """The primary process's ``text`` on every process (a run folder's name,
    which carries a time stamp)."""
    if jax.process_count() == 1:
        return text
    data = np.zeros(4096, np.uint8)
    raw = text.encode()
    if len(raw) > data.size:
        raise ValueError(f"text of {len(raw)} bytes: at most {data.size} can be shared")
    data[: len(raw)] = np.frombuffer(raw, np.uint8)
    shared = np.asarray(multihost_utils.broadcast_one_to_all(data))
    return bytes(shared[shared > 0]).decode()


class SeedMap:
    """Runs per-seed functions for ``n_seeds`` seeds at once.

    Every per-seed input has the seed axis first; it is sharded over all
    devices. When the seeds do not divide evenly over the devices, they are
    padded to ``n_padded`` with copies of the last seed, which are computed
    and then dropped from every output.
    """

    def __init__(self, n_seeds: int):
        self.n_seeds = n_seeds
        self.n_padded = padded_count(n_seeds)
        self.sharding = seed_sharding(self.n_padded)

    def pad(self, tree):
        """Every leaf's seed axis extended from ``n_seeds`` to ``n_padded``
        rows with copies of the last seed's (leaves already padded stay)."""
        extra = self.n_padded - self.n_seeds
        if not extra:
            return tree

        def one(x):
            if x.shape[0] == self.n_padded:
                return x
            return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)])

        return jax.tree.map(one, tree)

    def unpad(self, tree):
        """The real seeds' rows of every leaf."""
        if self.n_padded == self.n_seeds:
            return tree
        return jax.tree.map(lambda x: x[: self.n_seeds], tree)

    def shard(self, tree):
        """Places every leaf's leading (seed) axis, padded, across the devices."""
        return jax.device_put(self.pad(tree), self.sharding)

    def map(
        self, fn: Callable, in_axes=0, *, padded_out: bool = False, donate_first: bool = False
    ) -> Callable:
        """``fn`` for one seed as a jitted function of all seeds: ``jax.vmap``
        with ``in_axes`` (None for an argument shared by every seed), its
        per-seed arguments padded and sharded. The output has the real seeds
        only, or with ``padded_out`` the padded ones too (to feed it back).
        ``donate_first`` lets the output reuse the first argument's memory,
        which the call then deletes."""
        donate = (0,) if donate_first else ()
        mapped = jax.jit(jax.vmap(fn, in_axes=in_axes), donate_argnums=donate)

        def call(*args):
            axes = in_axes if isinstance(in_axes, tuple | list) else (in_axes,) * len(args)
            out = mapped(
                *(a if ax is None else self.shard(a) for a, ax in zip(args, axes, strict=True))
            )
            return out if padded_out else self.unpad(out)

        return call

    def abstract(self, fn: Callable, *args):
        """Shapes and dtypes of ``self.map(fn)(*args)``'s output, without
        computing it, with the seeds' sharding when they divide evenly over the
        devices and replicated when not (a restore target)."""
        shapes = jax.eval_shape(jax.vmap(fn), *args)
        placed = self.sharding if self.n_padded == self.n_seeds else replicated()
        return jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=placed), shapes
        )
