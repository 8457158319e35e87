"""Public Python functions behind the CLI verbs."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from bitrap.checkpoint import load_model
from bitrap.config import Config, load_config
from bitrap.data import BoxWindows, load_split
from bitrap.evaluate import evaluate_run, sample_futures
from bitrap.metrics import constant_velocity, displacement_errors
from bitrap.models import BiTraPGMM
from bitrap.plot import plot_boxes, plot_density, plot_samples
from bitrap.train import fit

__all__ = ["Config", "evaluate_run", "fit", "load_config", "load_model", "plot_run", "sample_futures"]


def data_stats(name: str, data_root: str | None = None, protocol: str = "honest") -> list[str]:
    """Markdown table rows of window counts per split (ETH-UCY per scene; JAAD/PIE with tracks)."""
    from bitrap.data.eth_ucy import SCENES
    from bitrap.data.eth_ucy import data_root as resolve_root

    root = resolve_root(data_root)
    if name == "eth-ucy":
        from bitrap.config import DataConfig

        rows = ["| scene | train windows (>= 2 observed) | val windows | test windows |", "|---|---|---|---|"]
        for scene in SCENES:
            cfg = DataConfig(root=str(root), scene=scene, protocol=protocol)
            n = [len(load_split(cfg, split)) for split in ("train", "val", "test")]
            rows.append(f"| {scene} | {n[0]} | {n[1]} | {n[2]} |")
        return rows
    if name in ("jaad", "pie"):
        from bitrap.data.jaad import load_jaad
        from bitrap.data.pie import load_pie

        load = load_jaad if name == "jaad" else load_pie
        rows = [f"| {name} split | videos | tracks kept (>= 61 boxes) | windows (15 + 45, stride 7) | "
                "windows spanning a frame hole |", "|---|---|---|---|---|"]
        for split in ("train", "val", "test"):
            w = load(root / name, split)
            m = w.meta
            videos = m.get("videos_present", m.get("videos"))
            rows.append(f"| {split} | {len(videos) if isinstance(videos, list) else videos} | {m.get('tracks_kept')} | "
                        f"{len(w)} | {m.get('windows_spanning_holes')} |")
        return rows
    raise ValueError(f"data set {name!r}: expected eth-ucy, jaad or pie")


def plot_run(run_dir: str | os.PathLike, split: str = "test", out: str | os.PathLike = "plots",
             agents: int = 6, samples: int = 20, seed: int = 0, data_root: str | None = None) -> list[Path]:
    """PNG of past, ground truth and ``samples`` futures for ``agents`` windows spread over the split."""
    model, cfg, _ = load_model(run_dir)
    if data_root:
        cfg.data.root = data_root
    windows = load_split(cfg.data, split, cfg.run.seed)
    if len(windows) == 0:
        raise ValueError(f"{split} split of {run_dir} has no windows")
    if isinstance(windows, BoxWindows):  # first-person boxes: on a blank image-sized canvas
        idx = np.linspace(0, len(windows) - 1, min(agents, len(windows))).astype(int)
        sub = windows.subset(idx)
        pred = sample_futures(model, sub, samples, seed)
        labels = [f"{v} {p} frame {f}" for v, p, f in zip(sub.video, sub.ped_id, sub.frame)]
        return [plot_boxes(sub.obs, sub.fut, pred, Path(out) / f"{Path(run_dir).name}_{split}_boxes.png",
                           f"{cfg.model.variant}, {cfg.data.source} {split}, {samples} samples", labels)]
    # Spread the picks over the split, preferring agents that move (more than 1 m over the future).
    moving = np.flatnonzero(np.linalg.norm(windows.fut[:, -1] - windows.obs[:, -1], axis=-1) > 1.0)
    pool = moving if len(moving) >= agents else np.arange(len(windows))
    idx = pool[np.linspace(0, len(pool) - 1, min(agents, len(pool))).astype(int)]
    sub = windows.subset(idx)
    pred = sample_futures(model, sub, samples, seed)
    ade, fde = displacement_errors(pred, sub.fut)
    labels = [f"{f} agent {a} frame {fr}\nADE {e:.2f} m, FDE {g:.2f} m"
              for f, a, fr, e, g in zip(sub.file, sub.agent_id, sub.frame, ade, fde)]
    goals = None
    if isinstance(model, BiTraPGMM):  # goal mixture per agent, world frame
        b = sub.batch(np.arange(len(sub)))
        with torch.no_grad():
            m = model.mixture(b.x, b.obs_len)
        goals = (m.log_pi.exp().numpy(), (m.goal_mu + b.last_pos[:, None]).numpy(), m.goal_cov[:, :, 0].numpy())
    out = Path(out)
    name = Path(run_dir).name
    paths = [plot_samples(sub.obs, sub.fut, pred, out / f"{name}_{split}_samples.png",
                          f"{cfg.model.variant}, {split} split, {samples} samples", labels,
                          baseline=constant_velocity(sub.obs, sub.t_fut)[:, 0], goal_mixture=goals)]
    if model.stochastic:
        dense = sample_futures(model, sub, 2000, seed)
        paths.append(plot_density(sub.obs, sub.fut, dense, out / f"{name}_{split}_kde.png",
                                  f"{cfg.model.variant}: KDE of 2000 samples (all future steps)", labels))
    return paths
