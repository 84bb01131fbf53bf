"""The study's figures, drawn from a run folder's files; and the command that redraws them.

    python -m experiments.plots RUN_DIR                 # redraw every figure of a run
    python -m experiments.plots RUN_DIR RUN_DIR ... --out DIR   # overlay several runs

Curves are medians over seeds with a 25-75 % band; under ``--sweep`` each
sweep value gets its own curve. With several runs, each curve's label starts
with its run folder's name. Every figure has a fixed file name (``FIGURES``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from safevf_jax.arguments import ArgumentParser
from safevf_jax.study import metric_names, metrics_file
from safevf_jax.study.break_even import task_labels
from safevf_jax.study.cli import positive_int
from safevf_jax.study.config import PHASE_LABELS
from safevf_jax.study.records import record_of
from safevf_jax.study.report import seed_groups
from safevf_jax.study.run_dir import read_results

FIGURES = (
    "reward.png",
    "goal_fraction.png",
    "failures.png",
    "penalty.png",
    "viable_set_error.png",
    "viable_set.png",
    "viable_set_slices.png",
    "supervisor_error_vs_failures.png",
)
TASK_PHASES = ("tlss", "sacpa")
DISCOUNTED = metric_names.TEST["discounted"]
REACHED_GOAL = metric_names.TEST["reached_goal"]
DPI = 90


@dataclass(frozen=True)
class Run:
    """One run folder's results and arrays."""

    name: str
    results: dict
    arrays: dict

    def phase(self, name: str) -> dict:
        return metrics_file.phase(self.arrays, name)

    def groups(self, phase: str) -> list[tuple[str, list[int]]]:
        return seed_groups(self.results["config"], phase)


def read_run(path: Path) -> Run:
    """The run folder's results and arrays; ValueError when it is not a run folder."""
    path = Path(path)
    return Run(path.name, read_results(path), metrics_file.read(path))


def _label(runs, run: Run, *parts) -> str:
    text = " ".join(p for p in parts if p)
    return f"{run.name}: {text}" if len(runs) > 1 else text


def _band(ax, x, values, label, **line):
    values = np.asarray(values, float)
    lo, mid, hi = np.nanpercentile(values, (25, 50, 75), axis=0)
    (drawn,) = ax.plot(x, mid, label=label, **line)
    ax.fill_between(x, lo, hi, alpha=0.2, color=drawn.get_color())


def _figure(rows: int = 1, cols: int = 1, size=(6, 3.8), **kwargs):
    """A figure on its own Agg canvas, and its axes: pyplot's global figures
    and backend stay untouched."""
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, **kwargs)


def _save(fig, path: Path) -> None:
    # At the resolution ``draw`` sets for its figures.
    fig.savefig(path)


def _fraction(ax, x, values, label):
    ax.plot(x, np.nanmean(np.asarray(values, float), axis=0), label=label)


def _task_curves(runs, out: Path, name: str, values_of, *, ylabel: str, title: str, x_key: str,
                 curve=_band):  # fmt: skip
    """One curve per run, task phase and sweep group: ``curve`` draws the
    seeds' ``values_of(phase arrays)`` (None: the phase has none)."""
    fig, ax = _figure()
    for run in runs:
        for phase in TASK_PHASES:
            arrays = run.phase(phase)
            values = values_of(arrays)
            if values is None:
                continue
            for group, seeds in run.groups(phase):
                curve(
                    ax, arrays[x_key], values[seeds], _label(runs, run, PHASE_LABELS[phase], group)
                )
    ax.set(xlabel="env steps", ylabel=ylabel, title=title)
    ax.legend(fontsize=8)
    _save(fig, out / name)


def reward(runs, out: Path) -> None:
    """Fig. 5.2 / 5.4: the test return, discounted with each seed's task γ."""
    _task_curves(
        runs, out, "reward.png", lambda a: a.get(DISCOUNTED), ylabel="discounted test return",
        title=runs[0].results.get("task_title", ""), x_key="eval_steps",
    )  # fmt: skip


def goal_fraction(runs, out: Path) -> None:
    """The fraction of seeds whose test episode reaches the goal."""
    _task_curves(
        runs, out, "goal_fraction.png", lambda a: a.get(REACHED_GOAL), ylabel="fraction of seeds",
        title="test episode reaches the goal", x_key="eval_steps", curve=_fraction,
    )  # fmt: skip


def failures(runs, out: Path) -> None:
    """Cumulative real failures while learning the task."""
    _task_curves(
        runs, out, "failures.png",
        lambda a: np.cumsum(a["failures"], axis=1) if "failures" in a else None,
        ylabel="real failures so far, per seed", title="failures while learning the task",
        x_key="env_steps",
    )  # fmt: skip


def penalty(runs, out: Path) -> None:
    """The penalty p of every phase: a thin line per seed, the median thick."""
    phases = [p for p in PHASE_LABELS if any("penalty" in r.phase(p) for r in runs)]
    fig, axes = _figure(1, len(phases), (4 * len(phases), 3.4), squeeze=False)
    for ax, phase in zip(axes[0], phases, strict=True):
        for i, run in enumerate(runs):
            arrays = run.phase(phase)
            if "penalty" not in arrays:
                continue
            color = f"C{i}"
            ax.plot(arrays["env_steps"], arrays["penalty"].T, color=color, lw=0.4, alpha=0.3)
            median = np.nanmedian(arrays["penalty"], axis=0)
            ax.plot(arrays["env_steps"], median, color=color, lw=2, label=run.name)
        ax.set(title=PHASE_LABELS[phase], xlabel="env steps", ylabel="penalty p")
        if len(runs) > 1:
            ax.legend(fontsize=8)
    _save(fig, out / "penalty.png")


def viable_set_error(runs, out: Path) -> None:
    """Fig. 5.3: Q̂_V's error against the ground-truth Q_V over LSS training."""
    fig, ax = _figure()
    for run in runs:
        lss = run.phase("lss")
        for key in ("misclassified", "false_safe", "false_unsafe"):
            for group, seeds in run.groups("lss"):
                _band(ax, lss["eval_steps"], lss[key][seeds], _label(runs, run, key, group))
    ax.set(xlabel="env steps", ylabel="fraction of the ground truth's pairs",
           title="Q̂_V against the ground-truth Q_V")  # fmt: skip
    ax.legend(fontsize=8)
    _save(fig, out / "viable_set_error.png")


def viable_set(runs, out: Path) -> None:
    """Q_V beside each run's fraction of seeds whose Q̂_V calls each cell safe."""
    lss0 = runs[0].phase("lss")
    maps = [("brute-force Q_V", lss0["q_v"])]
    maps += [
        (_label(runs, r, "Q̂_V, fraction of seeds"), r.phase("lss")["q_hat_mean"]) for r in runs
    ]
    fig, axes = _figure(1, len(maps), (4.2 * len(maps), 3.6), sharey=True)
    s_grid, a_grid = lss0["s_grid"], lss0["a_grid"]
    extent = (a_grid[0], a_grid[-1], s_grid[0], s_grid[-1])
    for ax, (title, img) in zip(axes, maps, strict=True):
        im = ax.imshow(np.asarray(img, float), origin="lower", aspect="auto", extent=extent,
                       vmin=0, vmax=1, cmap="viridis")  # fmt: skip
        ax.set(title=title, xlabel="thrust")
    axes[0].set_ylabel("height")
    fig.colorbar(im, ax=list(axes), shrink=0.8)
    _save(fig, out / "viable_set.png")


def viable_set_slices(runs, out: Path) -> None:
    """The fraction of seeds whose Q̂_V calls some action safe, on (θ, θ̇)
    slices at fixed cart states, with the pole's failure limits."""
    n_slices = len(runs[0].phase("lss")["slice_x"])
    fig, axes = _figure(len(runs), n_slices, (4.6 * n_slices, 3.4 * len(runs)), squeeze=False)
    for row, run in zip(axes, runs, strict=True):
        lss = run.phase("lss")
        theta, theta_dot, limit = lss["slice_theta"], lss["slice_theta_dot"], lss["theta_limit"]
        extent = (theta[0], theta[-1], theta_dot[0], theta_dot[-1])
        truths = lss.get("slice_truth", [None] * len(lss["slice_x"]))
        for ax, x, frac, truth in zip(row, lss["slice_x"], lss["slices"], truths, strict=True):
            im = ax.imshow(frac.T, origin="lower", aspect="auto", extent=extent,
                           vmin=0, vmax=1, cmap="viridis")  # fmt: skip
            for edge in (-limit, limit):
                ax.axvline(edge, color="red", lw=1)
            if truth is not None and truth.any():
                ax.contour(theta, theta_dot, truth.T.astype(float), levels=[0.5],
                           colors="white", linewidths=1.2)  # fmt: skip
            title = _label(runs, run, f"cart at x = {x:g}, at rest")
            ax.set(title=title, xlabel="pole angle θ (rad)", ylabel="dθ/dt (rad/s)")
    label = "fraction of seeds viable" + (
        "; white: S_V" if "slice_truth" in runs[0].phase("lss") else ""
    )
    fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label=label)
    _save(fig, out / "viable_set_slices.png")


def supervisor_error_vs_failures(runs, out: Path) -> None:
    """Each seed's Q̂_V false-safe fraction (LSS, against the ground truth)
    against the real failures of TL-SS with that supervisor: the paper's
    claim, that Q̂_V's accuracy decides TL-SS's safety, seed by seed."""
    fig, ax = _figure()
    for i, run in enumerate(runs):
        results = run.results
        false_safe = np.asarray(record_of(results, "lss").false_safe, float)
        failures = np.asarray(record_of(results, "tlss").failures, float)
        ax.scatter(false_safe, failures, color=f"C{i}", label=run.name if len(runs) > 1 else None)
    ax.set(
        xlabel="Q̂_V false-safe (fraction of the ground truth's pairs)",
        ylabel="TL-SS real failures while learning",
        title="each seed's supervisor error and its TL-SS failures",
    )
    if len(runs) > 1:
        ax.legend(fontsize=8)
    _save(fig, out / "supervisor_error_vs_failures.png")


def failures_over_tasks(totals: dict, tasks: list[dict], out: Path, dpi: int = DPI) -> None:
    """The real failures of LSS plus k TL-SS runs against k SAC-PA runs, per
    seed, over the number of tasks k: measured, then extrapolated at each
    arm's mean failures per task, to the break-even."""
    with_supervisor = np.asarray(totals["with_supervisor"], float)
    from_scratch = np.asarray(totals["from_scratch"], float)
    measured = with_supervisor.shape[0] - 1
    reach = max(measured, totals["break_even_extrapolated"] or 0) + 1
    fig, ax = _figure()
    for values, label in ((with_supervisor, "LSS + k TL-SS"), (from_scratch, "k SAC-PA")):
        k = np.arange(measured + 1)
        mean = values.mean(1)
        lo, hi = np.percentile(values, (25, 75), axis=1)
        (line,) = ax.plot(k, mean, marker="o", label=f"{label}, measured (mean, 25-75 % band)")
        ax.fill_between(k, lo, hi, alpha=0.2, color=line.get_color())
        per_task = (mean[-1] - mean[0]) / measured
        ahead = np.arange(measured, reach + 1)
        ax.plot(
            ahead, mean[-1] + per_task * (ahead - measured), ls="--", color=line.get_color(),
            label=f"{label}, extrapolated at its mean per task",
        )  # fmt: skip
    if totals["break_even_measured"] is not None:
        ax.axvline(totals["break_even_measured"], color="black", ls="-.",
                   label="break-even, measured")  # fmt: skip
    elif totals["break_even_extrapolated"] is not None:
        ax.axvline(totals["break_even_extrapolated"], color="gray", ls=":",
                   label="break-even, extrapolated")  # fmt: skip
    labels = "; ".join(task_labels(tasks))
    ax.set(
        xlabel="tasks learned k",
        ylabel="real failures per seed, in all",
        title=f"one supervisor, k tasks (measured: {labels})",
    )
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(fontsize=7)
    with matplotlib.rc_context({"savefig.dpi": dpi}):
        _save(fig, out / "failures_over_tasks.png")


def _has(runs, phase: str, key: str) -> bool:
    return all(key in r.phase(phase) for r in runs)


def draw(runs: list[Run], out: Path, dpi: int = DPI) -> list[str]:
    """Every figure the runs have data for, into ``out``; returns their names."""
    drawn = []
    plans = (
        ("reward.png", reward, any(_has(runs, p, DISCOUNTED) for p in TASK_PHASES)),
        ("goal_fraction.png", goal_fraction, all(r.results.get("task_has_goal") for r in runs)
         and any(_has(runs, p, REACHED_GOAL) for p in TASK_PHASES)),
        ("failures.png", failures, any(_has(runs, p, "failures") for p in TASK_PHASES)),
        ("penalty.png", penalty, any(_has(runs, p, "penalty") for p in PHASE_LABELS)),
        ("viable_set_error.png", viable_set_error, _has(runs, "lss", "misclassified")),
        ("viable_set.png", viable_set, _has(runs, "lss", "q_hat_mean")),
        ("viable_set_slices.png", viable_set_slices, _has(runs, "lss", "slices")),
        ("supervisor_error_vs_failures.png", supervisor_error_vs_failures,
         all("lss" in r.results and record_of(r.results, "lss").false_safe is not None
             and "tlss" in r.results for r in runs)),
    )  # fmt: skip
    with matplotlib.rc_context({"savefig.dpi": dpi}):
        for name, figure, available in plans:
            if available:
                figure(runs, out)
                drawn.append(name)
    return drawn


def draw_run(path: Path) -> list[str]:
    """Every figure of one run folder, into it."""
    return draw([read_run(path)], Path(path))


def main(argv=None) -> int:
    p = ArgumentParser(
        prog="python -m experiments.plots",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    p.add_argument("--dpi", type=positive_int, default=DPI, help="resolution of the PNG files")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for the figures (default: the run folder itself for one run, "
        "runs/compare-YYYYmmdd-HHMMSS for several)",
    )
    args = p.parse_args(argv)
    try:
        runs = [read_run(path) for path in args.run_dirs]
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = args.out
    if out is None:
        single = len(runs) == 1
        out = args.run_dirs[0] if single else Path("runs") / time.strftime("compare-%Y%m%d-%H%M%S")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(
            f"error: --out {str(out)!r}: cannot make the folder ({err.strerror})", file=sys.stderr
        )
        return 2
    names = draw(runs, out, args.dpi)
    print(f"drew {', '.join(names)} in {out}")
    return 0
