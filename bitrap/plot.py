"""Headless (Agg) plots of observed past, ground truth and sampled futures."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_samples(obs: np.ndarray, gt: np.ndarray, pred: np.ndarray, path: str | Path, title: str = "",
                 labels: list[str] | None = None, baseline: np.ndarray | None = None) -> Path:
    """One panel per agent: obs (N, T_obs, 2), gt (N, T, 2), pred (N, K, T, 2), optional baseline (N, T, 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(obs)
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        for k in range(pred.shape[1]):
            p = np.concatenate([obs[i, -1:], pred[i, k]])
            ax.plot(p[:, 0], p[:, 1], color="tab:orange", alpha=0.35, lw=1,
                    label="sampled futures" if k == 0 else None)
            ax.scatter(p[-1, 0], p[-1, 1], color="tab:orange", s=6, alpha=0.6)
        if baseline is not None:
            b = np.concatenate([obs[i, -1:], baseline[i]])
            ax.plot(b[:, 0], b[:, 1], "--", color="tab:gray", lw=1.5, label="constant velocity")
        ax.plot(obs[i, :, 0], obs[i, :, 1], "o-", color="tab:blue", ms=3, lw=2, label="observed")
        g = np.concatenate([obs[i, -1:], gt[i]])
        ax.plot(g[:, 0], g[:, 1], "o-", color="tab:green", ms=3, lw=2, label="ground truth")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if labels:
            ax.set_title(labels[i], fontsize=9)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
