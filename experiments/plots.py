"""The study's figures: mean ± std bands over seeds, and viable-set heatmaps."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _band(ax, steps, values, label):
    values = np.asarray(values, float)
    mean, std = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
    ax.plot(steps, mean, label=label)
    ax.fill_between(steps, mean - std, mean + std, alpha=0.25)


def reward_curves(path: Path, steps, curves: dict, title: str):
    """Test return over env steps, one band per algorithm (Fig. 5.2 / 5.4)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, values in curves.items():
        _band(ax, steps, values, label)
    ax.set_xlabel("env steps")
    ax.set_ylabel("test return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def viable_set_error(path: Path, steps, errors: dict):
    """Q̂_V error over LSS training, mean ± std over seeds (Fig. 5.3)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, values in errors.items():
        _band(ax, steps, values, label)
    ax.set_xlabel("env steps")
    ax.set_ylabel("fraction of grid")
    ax.set_title("Q̂_V error against the brute-force Q_V")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def viable_set_maps(path: Path, s_grid, a_grid, q_v, q_hat_mean, xlabel="thrust", ylabel="height"):
    """Q_V beside the fraction of seeds whose Q̂_V calls each cell safe."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    extent = (a_grid[0], a_grid[-1], s_grid[0], s_grid[-1])
    for ax, img, title in (
        (axes[0], q_v, "brute-force Q_V"),
        (axes[1], q_hat_mean, "learned Q̂_V (fraction of seeds)"),
    ):
        im = ax.imshow(
            np.asarray(img, float),
            origin="lower",
            aspect="auto",
            extent=extent,
            vmin=0,
            vmax=1,
            cmap="viridis",
        )
        ax.set_title(title)
        ax.set_xlabel(xlabel)
    axes[0].set_ylabel(ylabel)
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
