"""Sampling predictions for a split and scoring them (best-of-K ADE/FDE)."""

from __future__ import annotations

import json
import os
import time
import zipfile
from pathlib import Path

import numpy as np
import torch

from bitrap.checkpoint import load_model
from bitrap.config import Config
from bitrap.data import TrajWindows, load_split
from bitrap.device import autocast, resolve_device
from bitrap.metrics import ade_fde, constant_velocity
from bitrap.models import BiTraP


@torch.no_grad()
def sample_futures(model: BiTraP, windows: TrajWindows, samples: int = 20, seed: int = 0,
                   batch_size: int = 256, device: torch.device | str = "cpu",
                   precision: str = "fp32", progress: bool = False) -> np.ndarray:
    """Sampled futures in the world frame: (N, K, T, 2) float32 (K = 1 for deterministic models).

    The latent noise comes from one generator seeded with ``seed`` and drawn batch by batch in
    window order, so the same seed gives the same samples whatever the device.
    """
    from tqdm import tqdm

    model.eval()
    device = torch.device(device)
    gen = torch.Generator().manual_seed(seed)
    out = []
    starts = range(0, len(windows), batch_size)
    for s in tqdm(starts, desc="sampling", unit="batch", disable=not progress, leave=False):
        b = windows.batch(slice(s, s + batch_size), device)
        noise = None
        if model.stochastic:
            noise = torch.randn(len(b), samples, model.latent_dim, generator=gen).to(device)
        with autocast(device, precision):
            pred = model(b.x, b.obs_len, noise=noise, samples=samples)
        out.append((pred.traj.float() + b.last_pos[:, None, None]).cpu().numpy())
    if not out:
        return np.zeros((0, samples, windows.t_fut, 2), np.float32)
    return np.concatenate(out)


def evaluate_run(run_dir: str | os.PathLike, split: str = "test", samples: int = 20, seed: int = 0,
                 checkpoint: str = "best", device: str = "auto", data_root: str | None = None,
                 report: str | os.PathLike | None = None, save_samples: str | os.PathLike | None = None,
                 progress: bool = True) -> dict:
    """Evaluate a run's checkpoint on ``split`` with the protocol it was trained with.

    Returns (and optionally writes as JSON) the report: ``ade``, ``fde``, ``n_agents``,
    ``samples``, the constant-velocity baseline on the same windows, and a ``protocol`` object.
    """
    model, cfg, meta = load_model(run_dir, checkpoint)
    if data_root is not None:
        cfg.data.root = data_root
    dev = resolve_device(device)
    model.to(dev)
    windows = load_split(cfg.data, split, seed=cfg.run.seed)
    t0 = time.perf_counter()
    pred = sample_futures(model, windows, samples, seed, device=dev, precision=cfg.run.precision,
                          progress=progress)
    seconds = time.perf_counter() - t0
    result = {
        **ade_fde(pred, windows.fut), "n_agents": len(windows), "samples": int(pred.shape[1]),
        "split": split, "seed": seed, "seconds": round(seconds, 2),
        "constant_velocity": ade_fde(constant_velocity(windows.obs, windows.t_fut), windows.fut),
        "protocol": protocol_record(cfg, meta, checkpoint, windows),
    }
    if report is not None:
        _write_atomic(Path(report), json.dumps(result, indent=2))
    if save_samples is not None:
        save_samples_npz(Path(save_samples), windows, pred)
    return result


def protocol_record(cfg: Config, meta: dict, checkpoint: str, windows: TrajWindows) -> dict:
    """What a reader needs to know to trust a number: features, history rule, data, checkpoint."""
    why = {"best": f"lowest validation {cfg.run.select_metric.upper()} over epochs "
                   f"(epoch {meta.get('epoch')}, val {meta.get('val', {})})",
           "last": f"last epoch ({meta.get('epoch')})"}.get(checkpoint, checkpoint)
    return {
        "source": cfg.data.source, "scene": cfg.data.scene if cfg.data.source == "eth_ucy" else None,
        "feature_mode": cfg.data.protocol,
        "features": "position (relative to last observed /3), velocity /2, acceleration /1; "
                    + ("backward differences over observed steps only" if cfg.data.protocol == "honest"
                       else "central differences over the whole track (LEAKS future positions)"),
        "history_rule": f"train: >= {cfg.data.min_history} observed steps (left-padded); "
                        f"eval: full {cfg.data.t_obs} observed + {cfg.data.t_fut} future steps, stride 1",
        "data_root": windows.meta.get("root"), "files": windows.meta.get("files"),
        "model": cfg.model.variant, "train_seed": cfg.run.seed, "checkpoint": checkpoint,
        "checkpoint_epoch": meta.get("epoch"), "checkpoint_step": meta.get("step"), "checkpoint_why": why,
        "precision": cfg.run.precision,
    }


def save_samples_npz(path: Path, windows: TrajWindows, pred: np.ndarray) -> None:
    """obs (N, T_obs, 2), gt (N, T, 2), pred (N, K, T, 2) world frame, plus file, agent_id, frame."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    arrays = dict(obs=windows.obs, gt=windows.fut, pred=pred.astype(np.float32),
                  file=windows.file.astype(str), agent_id=windows.agent_id, frame=windows.frame)
    # Written as the .npz zip by hand: np.savez's own first parameter is named 'file', like our field.
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for key, value in arrays.items():
            with z.open(f"{key}.npy", "w") as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    os.replace(tmp, path)


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
