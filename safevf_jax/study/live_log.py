"""Live logging between chunks: TensorBoard events and ``progress.csv``.

After every chunk, each metric is reduced per seed over the chunk's update
periods (as ``metric_names.PERIOD`` says: the last, the mean or the sum), and
the seeds are summarised by their mean and 5 / 50 / 95 % quantiles:

- TensorBoard scalars ``<metric>/<mean|q05|q50|q95>`` under ``RUN_DIR/tb/<phase>/``,
  at the env step the chunk ends on (``tensorboard --logdir runs/``);
- one row per chunk in ``RUN_DIR/progress.csv``, for every phase.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
from tensorboardX import SummaryWriter

from safevf_jax import sharding
from safevf_jax.study import metric_names

STATS = ("mean", "q05", "q50", "q95")
CSV_FILE = "progress.csv"
CSV_COLUMNS = ["phase", "env_steps", "wall_s"] + [
    f"{name}_{stat}" for name in (*metric_names.PERIOD, *metric_names.EVALUATIONS) for stat in STATS
]


def summary(per_seed) -> dict[str, float] | None:
    """Mean and 5 / 50 / 95 % quantiles over seeds, leaving out NaN (a critic
    loss before the first update); None when nothing is left."""
    v = np.asarray(per_seed, np.float64)
    v = v[np.isfinite(v)]
    if not v.size:
        return None
    q05, q50, q95 = np.percentile(v, (5, 50, 95))
    return {"mean": float(v.mean()), "q05": float(q05), "q50": float(q50), "q95": float(q95)}


def chunk_values(metrics: dict, evals: dict) -> dict[str, np.ndarray]:
    """Each logged metric of one chunk, one value per seed."""
    reduce = {"last": lambda x: x[:, -1], "mean": lambda x: np.nanmean(x, axis=1)}
    reduce["sum"] = lambda x: x.sum(axis=1)
    out = {}
    for name, how in metric_names.PERIOD.items():
        values = np.asarray(metrics[name], np.float64)
        if how == "mean" and np.isnan(values).all():
            continue
        out[name] = reduce[how](values)
    for name in metric_names.EVALUATIONS:
        if name in evals:
            out[name] = np.asarray(evals[name], np.float64)
    return out


class LiveLog:
    """``on_log`` for one phase: writes TensorBoard events (unless
    ``tensorboard`` is False) and ``progress.csv`` rows. ``first_step`` is
    where a resumed phase goes on from: what an earlier session logged past it
    is dropped, since the phase runs it again."""

    def __init__(self, run_dir: Path, phase: str, *, tensorboard: bool, first_step: int = 0):
        self.phase, self.started = phase, time.perf_counter()
        self.primary = sharding.is_primary()
        self.csv_path = Path(run_dir) / CSV_FILE
        self.writer = None
        if not self.primary:
            return
        self._drop_rows_after(first_step)
        if tensorboard:
            self.writer = SummaryWriter(
                str(Path(run_dir) / "tb" / phase), purge_step=first_step or None
            )

    def _drop_rows_after(self, first_step: int) -> None:
        if not self.csv_path.is_file():
            with self.csv_path.open("w", newline="") as f:
                csv.writer(f).writerow(CSV_COLUMNS)
            return
        with self.csv_path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        kept = [r for r in rows if r["phase"] != self.phase or int(r["env_steps"]) <= first_step]
        if len(kept) != len(rows):
            with self.csv_path.open("w", newline="") as f:
                writer = csv.DictWriter(f, CSV_COLUMNS)
                writer.writeheader()
                writer.writerows(kept)

    def __call__(self, env_steps: int, metrics: dict, evals: dict) -> None:
        if not self.primary:
            return
        row = {"phase": self.phase, "env_steps": env_steps}
        row["wall_s"] = f"{time.perf_counter() - self.started:.2f}"
        for name, values in chunk_values(metrics, evals).items():
            stats = summary(values)
            if stats is None:
                continue
            for stat, value in stats.items():
                row[f"{name}_{stat}"] = f"{value:.6g}"
                if self.writer is not None:
                    self.writer.add_scalar(f"{name}/{stat}", value, env_steps)
        with self.csv_path.open("a", newline="") as f:
            csv.DictWriter(f, CSV_COLUMNS).writerow(row)
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
