"""Headless (Agg) plots of observed past, ground truth and sampled futures."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _grid(n: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows), squeeze=False)
    return plt, fig, axes


def _panels(n: int):
    """A grid with one axis per item (extra cells switched off): (pyplot, figure, list of n axes)."""
    plt, fig, axes = _grid(n)
    for ax in axes.flat[n:]:
        ax.axis("off")
    return plt, fig, list(axes.flat[:n])


def _save(plt, fig, path: str | Path, title: str) -> Path:
    if title:
        fig.suptitle(title, fontsize=10 if len(fig.axes) > 1 else 8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _ellipse(ax, mean: np.ndarray, cov: np.ndarray, alpha: float, color: str) -> None:
    from matplotlib.patches import Ellipse

    vals, vecs = np.linalg.eigh(cov)
    angle = np.degrees(np.arctan2(vecs[1, -1], vecs[0, -1]))
    w, h = 2 * 2.0 * np.sqrt(np.maximum(vals[::-1], 1e-12))  # 2-sigma ellipse
    ax.add_patch(Ellipse(mean, w, h, angle=angle, facecolor=color, edgecolor=color, alpha=alpha, lw=1))


def plot_samples(obs: np.ndarray, gt: np.ndarray | None, pred: np.ndarray, path: str | Path, title: str = "",
                 labels: list[str] | None = None, baseline: np.ndarray | None = None,
                 goal_mixture: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Path:
    """One panel per agent: obs (N, T_obs, 2), gt (N, T, 2), pred (N, K, T, 2), optional baseline
    (N, T, 2) and goal mixture (weights (N, C), means (N, C, 2), covariances (N, C, 2, 2)) drawn as
    2-sigma ellipses whose opacity follows the weight."""
    n = len(obs)
    plt, fig, panels = _panels(n)
    for i, ax in enumerate(panels):
        if goal_mixture is not None:
            w, mu, cov = (a[i] for a in goal_mixture)
            for c in np.argsort(w):
                _ellipse(ax, mu[c], cov[c], alpha=float(0.05 + 0.6 * w[c] / w.max()), color="tab:purple")
        for k in range(pred.shape[1]):
            p = np.concatenate([obs[i, -1:], pred[i, k]])
            ax.plot(p[:, 0], p[:, 1], color="tab:orange", alpha=0.35, lw=1,
                    label="sampled futures" if k == 0 else None)
            ax.scatter(p[-1, 0], p[-1, 1], color="tab:orange", s=6, alpha=0.6)
        if baseline is not None:
            b = np.concatenate([obs[i, -1:], baseline[i]])
            ax.plot(b[:, 0], b[:, 1], "--", color="tab:gray", lw=1.5, label="constant velocity")
        ax.plot(obs[i, :, 0], obs[i, :, 1], "o-", color="tab:blue", ms=3, lw=2, label="observed")
        if gt is not None:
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
    return _save(plt, fig, path, title)


def plot_density(obs: np.ndarray, gt: np.ndarray, pred: np.ndarray, path: str | Path, title: str = "",
                 labels: list[str] | None = None, grid: int = 120) -> Path:
    """KDE heat-map of many samples (all future steps pooled) per agent, with past and truth."""
    from scipy.stats import gaussian_kde

    n = len(obs)
    plt, fig, panels = _panels(n)
    for i, ax in enumerate(panels):
        pts = pred[i].reshape(-1, 2)
        lo = np.minimum(pts.min(0), np.minimum(obs[i].min(0), gt[i].min(0))) - 0.5
        hi = np.maximum(pts.max(0), np.maximum(obs[i].max(0), gt[i].max(0))) + 0.5
        xs, ys = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
        sub = pts[np.random.default_rng(0).choice(len(pts), min(len(pts), 6000), replace=False)]
        dens = gaussian_kde(sub.T)(np.stack([xs.ravel(), ys.ravel()])).reshape(grid, grid)
        ax.pcolormesh(xs, ys, dens, cmap="magma", shading="auto")
        ax.plot(obs[i, :, 0], obs[i, :, 1], "o-", color="tab:cyan", ms=3, lw=2, label="observed")
        g = np.concatenate([obs[i, -1:], gt[i]])
        ax.plot(g[:, 0], g[:, 1], "o-", color="lime", ms=3, lw=2, label="ground truth")
        ax.set_aspect("equal", adjustable="datalim")
        if labels:
            ax.set_title(labels[i], fontsize=9)
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    return _save(plt, fig, path, title)


def plot_nll_curves(curves: dict[str, list[float]], path: str | Path, title: str = "", dt: float = 0.4) -> Path:
    """KDE-NLL per future step for several models: {label: per-step NLL (T,)} -> one line plot."""
    plt, fig, axes = _grid(1)
    ax = axes[0, 0]
    for label, values in curves.items():
        t = dt * np.arange(1, len(values) + 1)
        ax.plot(t, values, "o-", ms=3, label=label)
    ax.set_xlabel("prediction horizon (s)")
    ax.set_ylabel("KDE NLL (nats)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, path, title)


def plot_navsim_curves(result: dict, out: str | Path) -> list[Path]:
    """ROC and precision-recall curves of the first repeat of a navsim result (navsim.json)."""
    c = result["per_repeat"][0]["curves"]
    paths = []
    for name, (x, y, xl, yl, metric) in {
        "roc": ("fpr", "tpr", "false positive rate", "true positive rate", "auc"),
        "pr": ("recall", "precision", "recall", "precision", "ap40"),
    }.items():
        plt, fig, axes = _grid(1)
        ax = axes[0, 0]
        ax.plot(c[x], c[y], "-", lw=2)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        m = result[metric]
        paths.append(_save(plt, fig, Path(out) / f"navsim_{name}.png",
                           f"{result['model']} on {result['scene']} ({result['protocol']}): "
                           f"{metric.upper()} {m['mean']:.3f} ± {m['std']:.3f}"))
    return paths


def plot_navsim_scene(robot_obs: np.ndarray, paths: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                      neighbour_obs: np.ndarray, neighbour_samples: np.ndarray, path: str | Path,
                      title: str = "", grid: int = 100) -> Path:
    """Candidate paths (coloured by collision score, collided ones dashed, the safest thick) over
    the neighbours' predicted density, with the neighbours' observed tracks and walking directions."""
    from scipy.stats import gaussian_kde

    plt, fig, axes = _grid(1)
    ax = axes[0, 0]
    pts = neighbour_samples.reshape(-1, 2)
    allp = np.concatenate([pts, paths.reshape(-1, 2), robot_obs, neighbour_obs.reshape(-1, 2)])
    lo, hi = np.percentile(allp, 1, axis=0) - 1.0, np.percentile(allp, 99, axis=0) + 1.0
    xs, ys = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
    sub = pts[np.random.default_rng(0).choice(len(pts), min(len(pts), 8000), replace=False)]
    dens = gaussian_kde(sub.T)(np.stack([xs.ravel(), ys.ravel()])).reshape(grid, grid)
    ax.pcolormesh(xs, ys, dens, cmap="Greys", shading="auto")
    norm = plt.Normalize(scores.min(), max(scores.max(), scores.min() + 1e-6))
    cmap = plt.get_cmap("viridis")
    start = robot_obs[-1]
    for p, s, lab in zip(paths, scores, labels):
        q = np.concatenate([start[None], p])
        ax.plot(q[:, 0], q[:, 1], "--" if lab else "-", color=cmap(norm(s)), lw=0.8, alpha=0.8)
    best = np.argmin(scores)
    q = np.concatenate([start[None], paths[best]])
    ax.plot(q[:, 0], q[:, 1], "-", color="tab:red", lw=2.5, label="safest path")
    for o in neighbour_obs:
        ax.plot(o[:, 0], o[:, 1], "-", color="tab:orange", lw=1.5)
        ax.annotate("", xy=o[-1], xytext=o[-2], arrowprops={"arrowstyle": "->", "color": "tab:orange"})
    ax.plot(robot_obs[:, 0], robot_obs[:, 1], "o-", color="tab:blue", ms=3, label="robot (observed)")
    ax.scatter(*paths[0, -1], marker="*", s=120, color="tab:red", label="goal", zorder=5)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="best")
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="collision score (max log-density)")
    return _save(plt, fig, path, title)


def plot_boxes(obs: np.ndarray, gt: np.ndarray, pred: np.ndarray, path: str | Path, title: str = "",
               labels: list[str] | None = None, image_size: tuple[int, int] = (1920, 1080)) -> Path:
    """First-person boxes on a blank image-sized canvas, one panel per window: observed boxes' centres
    and last box, the true future centres and final box, sampled future centres and final boxes.
    obs (N, T_obs, 4), gt (N, T, 4), pred (N, K, T, 4) pixel boxes x1, y1, x2, y2."""
    from matplotlib.patches import Rectangle

    def centre(b):
        return (b[..., :2] + b[..., 2:]) / 2

    n = len(obs)
    plt, fig, panels = _panels(n)
    for i, ax in enumerate(panels):
        ax.set_facecolor("white")
        for k in range(pred.shape[1]):
            c = centre(pred[i, k])
            ax.plot(c[:, 0], c[:, 1], color="tab:orange", alpha=0.3, lw=0.8,
                    label="sampled centres" if k == 0 else None)
            b = pred[i, k, -1]
            ax.add_patch(Rectangle(b[:2], *(b[2:] - b[:2]), fill=False, ec="tab:orange", alpha=0.3, lw=0.6))
        c = centre(obs[i])
        ax.plot(c[:, 0], c[:, 1], "o-", color="tab:blue", ms=2, lw=1.5, label="observed centres")
        b = obs[i, -1]
        ax.add_patch(Rectangle(b[:2], *(b[2:] - b[:2]), fill=False, ec="tab:blue", lw=1.5))
        c = centre(gt[i])
        ax.plot(c[:, 0], c[:, 1], "o-", color="tab:green", ms=2, lw=1.5, label="true centres")
        b = gt[i, -1]
        ax.add_patch(Rectangle(b[:2], *(b[2:] - b[:2]), fill=False, ec="tab:green", lw=1.5))
        ax.set_xlim(0, image_size[0])
        ax.set_ylim(image_size[1], 0)  # image coordinates: y down
        ax.set_aspect("equal")
        if labels:
            ax.set_title(labels[i], fontsize=8)
        if i == 0:
            ax.legend(fontsize=6, loc="lower left")
    return _save(plt, fig, path, title)
