"""The multi-seed runner: every per-seed function vmapped over a leading seed
axis, the seeds sharded over the devices, jitted.

``SeedRunner(n).train(trainer, keys)`` initialises and trains every seed in
chunks of a fixed number of update periods, so every chunk has the same shape
and the chunk function compiles once. After each chunk and its ``on_chunk``
evaluation, the callbacks of ``safevf_jax.chunk_callbacks`` record it, save
checkpoints, honour Ctrl-C and show progress; given checkpoints from an
earlier, interrupted call, it goes on from the latest. Its vmap, shard and jit
are ``sharding.SeedMap``'s, which maps any other per-seed function (evaluations).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from safevf_jax import sharding
from safevf_jax.checkpoint import ChunkCheckpoints
from safevf_jax.chunk_callbacks import (
    CheckpointSchedule,
    Chunk,
    DivergenceCount,
    ProgressBar,
    Recorder,
    StopRequest,
)
from safevf_jax.config import HParams
from safevf_jax.train import Trainer, TrainState


def chunk_size(n_periods: int, wanted: int) -> int:
    """The largest divisor of ``n_periods`` that is at most ``wanted``, so that
    all chunks share one shape."""
    wanted = max(1, min(wanted, n_periods))
    return max(d for d in range(1, wanted + 1) if n_periods % d == 0)


@dataclasses.dataclass(frozen=True)
class SeedRun:
    """A finished multi-seed training run.

    ``metrics`` maps each name to an array [seed, period]; ``evals`` maps
    ``step`` to the env steps done at each chunk's end [chunk] and each of
    ``on_chunk``'s names to [chunk, seed, ...].
    """

    states: TrainState
    metrics: dict[str, np.ndarray]
    evals: dict[str, np.ndarray]
    wall_s: float


class SeedRunner(sharding.SeedMap):
    """Trains ``n_seeds`` seeds at once: ``sharding.SeedMap``'s vmap, shard
    and jit applied to a ``Trainer``'s init and chunks."""

    def init(self, trainer: Trainer, keys, hp: HParams | None = None, **starts) -> TrainState:
        """Every seed's train state. ``hp`` has a leading seed axis
        (``cfg.seed_hparams``; the config's own values when None); ``starts``
        are per-seed ``learner`` and ``supervisor`` pytrees (TL-SS)."""
        if hp is None:
            hp = trainer.cfg.seed_hparams(self.n_seeds)
        init = self.map(lambda k, h, s: trainer.init(k, h, **s), padded_out=True)
        return init(keys, hp, starts)

    def train(
        self,
        trainer: Trainer,
        keys,
        *,
        hp: HParams | None = None,
        learner=None,
        supervisor=None,
        chunk_periods: int = 10,
        on_chunk: Callable | None = None,
        on_log: Callable | None = None,
        checkpoints: ChunkCheckpoints | None = None,
        progress: bool = True,
        desc: str = "",
    ) -> SeedRun:
        """Initialises every seed (see ``init``) and trains it to the end.

        ``on_chunk(states, env_steps_done)`` runs after each chunk of
        ``chunk_periods`` update periods (rounded down to a divisor of the
        run's periods) and returns None or a dict of per-seed arrays (seed
        axis first; ``states`` may hold padded seeds, which are dropped from
        them), the same shapes every chunk; they come back stacked. Then
        ``on_log(env_steps_done, metrics, evals)`` gets that chunk's metrics
        [seed, period] and ``on_chunk``'s output, on the host (live logging).

        With ``checkpoints``, the run starts from their latest checkpoint if
        there is one, and saves one every ``checkpoints.every_steps`` env steps,
        after the last chunk, and on Ctrl-C, which it then raises as
        KeyboardInterrupt.
        """
        starts = {
            k: v for k, v in (("learner", learner), ("supervisor", supervisor)) if v is not None
        }
        states = self.init(trainer, keys, hp, **starts)
        cfg = trainer.cfg
        per = chunk_size(trainer.n_periods, chunk_periods)
        restored = None if checkpoints is None else checkpoints.restore(states)
        saved_at, record = 0, None
        if restored is not None:
            saved_at, states, record = restored
        recorder = Recorder(record)
        divergence = DivergenceCount(recorder)
        callbacks = [recorder, divergence]
        if on_log is not None:
            callbacks.append(lambda chunk: on_log(chunk.steps_done, chunk.metrics, chunk.evals))
        step = self._chunk_step(trainer, per, on_chunk)
        start = time.perf_counter()
        with StopRequest(enabled=checkpoints is not None) as stop:
            if checkpoints is not None:
                callbacks += [CheckpointSchedule(checkpoints, recorder, stop, saved_at), stop]
            bar = ProgressBar(
                total=cfg.sac.total_steps, done=saved_at, n_seeds=self.n_seeds, recorder=recorder,
                divergence=divergence, enabled=progress and sharding.is_primary(), desc=desc,
            )  # fmt: skip
            callbacks.append(bar)
            try:
                first = saved_at // cfg.sac.update_every
                states = self._run_chunks(
                    step, states, range(first, trainer.n_periods, per), callbacks
                )
            finally:
                bar.close()
        jax.block_until_ready(states)
        wall = time.perf_counter() - start
        out = recorder.record()
        return SeedRun(self.unpad(states), out["metrics"], out.get("evals", {}), wall)

    def _chunk_step(self, trainer: Trainer, per: int, on_chunk: Callable | None) -> Callable:
        """``step(states, first_period) -> (states, Chunk)``: one jitted chunk of
        ``per`` periods, then ``on_chunk``'s evaluation, both brought to the host."""
        # Donated: a chunk's new states take its old ones' memory.
        run = self.map(trainer.run_chunk, in_axes=(0, None), padded_out=True, donate_first=True)
        cfg = trainer.cfg

        def step(states, first: int):
            states, metrics = run(states, jnp.arange(first, first + per))
            done = (first + per) * cfg.sac.update_every
            evals = None if on_chunk is None else on_chunk(states, done)
            evals = {} if evals is None else self.unpad(sharding.to_host(evals))
            metrics = self.unpad(sharding.to_host(metrics))
            return states, Chunk(states, done, metrics, evals, first + per == trainer.n_periods)

        return step

    @staticmethod
    def _run_chunks(step: Callable, states, firsts, callbacks) -> TrainState:
        """Steps every chunk and hands each to every callback, in order."""
        for first in firsts:
            states, chunk = step(states, first)
            for callback in callbacks:
                callback(chunk)
        return states
