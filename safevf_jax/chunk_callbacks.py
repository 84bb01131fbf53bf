"""What a training run does between chunks, one small callback per job.

``SeedRunner.train`` hands every finished ``Chunk`` to a list of callbacks,
in order: ``Recorder`` keeps the metrics and evaluations, ``DivergenceCount``
the seeds that went non-finite, ``CheckpointSchedule`` saves on its schedule,
``StopRequest`` turns a Ctrl-C into a stop after that save, and
``ProgressBar`` shows it all.
"""

from __future__ import annotations

import dataclasses
import signal
import threading
import time

import numpy as np
from tqdm.auto import tqdm

from safevf_jax.checkpoint import ChunkCheckpoints
from safevf_jax.trees import diverged


@dataclasses.dataclass(frozen=True)
class Chunk:
    """A chunk just done: the states after it (padded seeds included), the env
    steps done so far, its metrics [seed, period] and its evaluations (seed
    axis first; empty without any), on the host; ``last``: the run's end."""

    states: object
    steps_done: int
    metrics: dict
    evals: dict
    last: bool


class Recorder:
    """Keeps every chunk's metrics and evaluations; ``record()`` is the run so
    far, as a checkpoint stores it and ``SeedRun`` returns it."""

    def __init__(self, record: dict | None = None):
        self.metrics, self.evals = [], []
        if record is not None:
            self.metrics = [{k: np.asarray(v) for k, v in record["metrics"].items()}]
            stacked = record.get("evals", {})
            n = len(next(iter(stacked.values()))) if stacked else 0
            self.evals = [{k: np.asarray(v[i]) for k, v in stacked.items()} for i in range(n)]

    def __call__(self, chunk: Chunk) -> None:
        self.metrics.append(chunk.metrics)
        if chunk.evals:
            self.evals.append({"step": np.int64(chunk.steps_done)} | chunk.evals)

    def record(self) -> dict:
        """Metrics [seed, period] and evaluations [chunk, ...]."""
        out = {
            "metrics": {k: np.concatenate([m[k] for m in self.metrics], 1) for k in self.metrics[0]}
        }
        if self.evals:
            out["evals"] = {k: np.stack([e[k] for e in self.evals]) for k in self.evals[0]}
        return out


class DivergenceCount:
    """Which seeds' parameters, Q values or penalty have been non-finite so far."""

    def __init__(self, recorder: Recorder):
        self.seeds = None
        for metrics in recorder.metrics:
            self._add(metrics)

    def _add(self, metrics) -> None:
        now = diverged(metrics)
        self.seeds = now if self.seeds is None else self.seeds | now

    def __call__(self, chunk: Chunk) -> None:
        self._add(chunk.metrics)

    @property
    def count(self) -> int:
        return 0 if self.seeds is None else int(self.seeds.sum())


class StopRequest:
    """Turns a first Ctrl-C into a request honoured between chunks, so that the
    state saved is a whole chunk's; a second Ctrl-C stops at once. (A Ctrl-C
    during a jitted chunk is only seen when the chunk returns anyway.) As a
    callback, it raises KeyboardInterrupt once a request is in."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.requested = False

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        tqdm.write("Ctrl-C: saving a checkpoint after this chunk (Ctrl-C again to stop now)")

    def __enter__(self):
        if self.enabled:
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        if self.enabled:
            signal.signal(signal.SIGINT, self._previous)
        return False

    def __call__(self, chunk: Chunk) -> None:
        if self.requested:
            raise KeyboardInterrupt


class CheckpointSchedule:
    """Saves the states and the record every ``checkpoints.every_steps`` env
    steps, after the last chunk, and when a stop is requested."""

    def __init__(
        self, checkpoints: ChunkCheckpoints, recorder: Recorder, stop: StopRequest, saved_at: int
    ):
        self.checkpoints, self.recorder, self.stop = checkpoints, recorder, stop
        self.saved_at = saved_at

    def __call__(self, chunk: Chunk) -> None:
        due = chunk.steps_done - self.saved_at >= self.checkpoints.every_steps
        if due or chunk.last or self.stop.requested:
            self.checkpoints.save(chunk.steps_done, chunk.states, self.recorder.record())
            self.saved_at = chunk.steps_done


class ProgressBar:
    """A tqdm bar over env steps with the seeds' rate, mean penalty, failures
    so far and diverged seeds."""

    def __init__(self, *, total: int, done: int, n_seeds: int, recorder: Recorder,
                 divergence: DivergenceCount, enabled: bool, desc: str):  # fmt: skip
        self.n_seeds, self.divergence = n_seeds, divergence
        self.first, self.last = done, done
        self.failures = sum(float(np.sum(m["failures"])) for m in recorder.metrics)
        self.started = time.perf_counter()
        self.bar = tqdm(total=total, initial=done, desc=desc, unit="step",
                        disable=not enabled, dynamic_ncols=True)  # fmt: skip

    def __call__(self, chunk: Chunk) -> None:
        self.failures += float(np.sum(chunk.metrics["failures"]))
        rate = (chunk.steps_done - self.first) * self.n_seeds / (time.perf_counter() - self.started)
        self.bar.set_postfix(
            seeds=self.n_seeds,
            steps_s=f"{rate:,.0f}",
            p=f"{float(np.nanmean(chunk.metrics['penalty'][:, -1])):.2f}",
            failures=int(self.failures),
            diverged=self.divergence.count,
            refresh=False,
        )
        self.bar.update(chunk.steps_done - self.last)
        self.last = chunk.steps_done

    def close(self) -> None:
        self.bar.close()
