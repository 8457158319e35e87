"""Sampling predictions for a split and scoring them (best-of-K ADE/FDE)."""

from __future__ import annotations

import json
import os
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from bitrap.atomic import atomic_path, write_text_atomic
from bitrap.checkpoint import load_model
from bitrap.config import Config
from bitrap.data import BoxWindows, TrajWindows, load_split
from bitrap.device import autocast, resolve_device
from bitrap.kde import kde_nll_per_agent, nll_summary
from bitrap.metrics import ade_fde, box_errors, constant_velocity, kalman_constant_velocity
from bitrap.models import BiTraP, BiTraPGMM


@torch.inference_mode()  # cheaper than no_grad for the many small ops of a live update
def iter_samples(model: BiTraP | BiTraPGMM, windows: TrajWindows, samples: int = 20, seed: int = 0,
                 batch_size: int = 256, device: torch.device | str = "cpu", precision: str = "fp32",
                 progress: bool = False, desc: str = "sampling", start: int = 0,
                 generator: torch.Generator | None = None) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield (window slice, sampled futures (b, K, T, 2) in the world frame) batch by batch.

    All draws come from one CPU generator seeded with ``seed`` and consumed in window order, so
    the same seed gives the same samples whatever the device or batch split of the caller. To go on
    from window ``start``, pass the ``generator`` as it was after the windows before it.
    """
    from tqdm import tqdm

    model.eval()
    device = torch.device(device)
    gen = generator if generator is not None else torch.Generator().manual_seed(seed)
    starts = range(start, len(windows), batch_size)
    for s in tqdm(starts, desc=desc, unit="batch", disable=not progress, leave=False):
        sl = slice(s, s + batch_size)
        b = windows.batch(sl, device)
        with autocast(device, precision):
            pred = model(b.x, b.obs_len, samples=samples, generator=gen)
        yield sl, windows.to_world((pred.traj.float() + b.last_pos[:, None, None]).cpu().numpy())


def sample_futures(model: BiTraP | BiTraPGMM, windows: TrajWindows, samples: int = 20, seed: int = 0,
                   batch_size: int = 256, device: torch.device | str = "cpu",
                   precision: str = "fp32", progress: bool = False) -> np.ndarray:
    """Sampled futures in the world frame: (N, K, T, 2) float32 (K = 1 for deterministic models)."""
    out = [p for _, p in iter_samples(model, windows, samples, seed, batch_size, device, precision, progress)]
    if not out:
        return np.zeros((0, samples, windows.t_fut, 2), np.float32)
    return np.concatenate(out)


def kde_nll_of_model(model: BiTraP | BiTraPGMM, windows: TrajWindows, samples: int = 2000, seed: int = 0,
                     device: torch.device | str = "cpu", precision: str = "fp32", batch_size: int = 16,
                     progress: bool = False, resume_file: Path | None = None, resume_key: str = "",
                     save_seconds: float = 60.0) -> dict:
    """KDE-NLL of the ground truth under ``samples`` sampled futures per agent, streamed in batches.

    Returns ``anll``, ``fnll``, ``nll_per_step``, ``nll_clipped`` (see :func:`bitrap.kde.kde_nll`) plus the seconds
    spent sampling and fitting the KDEs. With ``resume_file``, the rows scored so far and the
    generator's state are saved there every ``save_seconds``, and a call with the same ``resume_key``
    (which should name the weights and the windows) and settings goes on from them, with the same
    result as one uninterrupted call; the file is removed at the end.
    """
    per_agent, t_sample, t_kde = [], 0.0, 0.0
    gen = torch.Generator().manual_seed(seed)
    key = f"{resume_key}|{samples}|{seed}|{precision}|{batch_size}|{len(windows)}"
    if resume_file is not None and resume_file.exists():
        with np.load(resume_file) as saved:
            if str(saved["key"]) == key:
                per_agent = [saved["nll"]]
                gen.set_state(torch.from_numpy(saved["generator"].copy()))
                t_sample, t_kde = float(saved["seconds"][0]), float(saved["seconds"][1])
    done = sum(len(a) for a in per_agent)
    saved_at = time.perf_counter()
    it = iter_samples(model, windows, samples, seed, batch_size, device, precision, progress, desc="KDE-NLL",
                      start=done, generator=gen)
    while True:
        t0 = time.perf_counter()
        nxt = next(it, None)
        t_sample += time.perf_counter() - t0
        if nxt is None:
            break
        sl, pred = nxt
        t0 = time.perf_counter()
        per_agent.append(kde_nll_per_agent(pred, windows.fut[sl]))
        t_kde += time.perf_counter() - t0
        if resume_file is not None and time.perf_counter() - saved_at >= save_seconds:
            per_agent = [np.concatenate(per_agent)]
            with atomic_path(resume_file) as tmp, open(tmp, "wb") as f:
                np.savez(f, key=np.array(key), nll=per_agent[0], generator=gen.get_state().numpy(),
                         seconds=np.array([t_sample, t_kde]))
            saved_at = time.perf_counter()
    if resume_file is not None:
        resume_file.unlink(missing_ok=True)
    nll = np.concatenate(per_agent)  # (N, T)
    return {**nll_summary(nll), "nll_samples": samples, "nll_seconds_sampling": round(t_sample, 1),
            "nll_seconds_kde": round(t_kde, 1)}


def every_nth(windows: TrajWindows | BoxWindows, at_most: int | None) -> tuple[int, TrajWindows | BoxWindows]:
    """(stride, windows[::stride]) for the smallest stride keeping at most ``at_most`` windows
    (None or 0: all windows, stride 1)."""
    stride = 1 if not at_most else max(1, -(-len(windows) // at_most))
    return stride, (windows if stride == 1 else windows.subset(np.arange(0, len(windows), stride)))


def ordinal(n: int) -> str:
    """2 -> '2nd', 3 -> '3rd', 5 -> '5th', 11 -> '11th', 22 -> '22nd'."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def evaluate_run(run_dir: str | os.PathLike, split: str = "test", samples: int = 20, seed: int = 0,
                 checkpoint: str = "best", device: str = "auto", data_root: str | None = None,
                 report: str | os.PathLike | None = None, save_samples: str | os.PathLike | None = None,
                 progress: bool = True, nll: bool = False, nll_samples: int = 2000,
                 nll_max_agents: int | None = None, precision: str | None = None) -> dict:
    """Evaluate a run's checkpoint on ``split`` with the protocol it was trained with.

    Returns (and optionally writes as JSON) the report: ``ade``, ``fde``, ``n_agents``,
    ``samples``, the constant-velocity baseline on the same windows, and a ``protocol`` object;
    with ``nll`` also ``anll``, ``fnll`` and ``nll_per_step`` from ``nll_samples`` samples; for the
    GMM also ``fde_ml`` / ``ade_ml`` of the most-likely path (highest-weight component's mean).
    ``nll_max_agents`` scores the NLL on every n-th window only (n the smallest stride that keeps at
    most that many; ``nll_stride`` and ``nll_agents`` in the report). ``precision`` overrides the
    run's (fp32 | bf16) for sampling.
    """
    model, cfg, meta, dev, windows = _load_for_eval(run_dir, split, checkpoint, device, data_root, precision)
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
    if isinstance(windows, BoxWindows):  # first-person boxes: squared-pixel metrics as the paper
        result["box"] = box_errors(pred, windows.fut)
        result["constant_velocity"]["box"] = box_errors(constant_velocity(windows.obs, windows.t_fut), windows.fut)
        result["kalman"] = {"box": box_errors(kalman_constant_velocity(windows.obs, windows.t_fut), windows.fut)}
    if isinstance(model, BiTraPGMM):
        result.update({f"{k}_ml": v for k, v in ade_fde(most_likely_paths(model, windows, dev), windows.fut).items()})
    if nll:
        result.update(_nll_keys(model, cfg, windows, seed, dev, nll_samples, nll_max_agents, progress))
    if report is not None:
        write_text_atomic(Path(report), json.dumps(result, indent=2))
    if save_samples is not None:
        save_samples_npz(Path(save_samples), windows, pred)
    return result


def nll_of_run(run_dir: str | os.PathLike, split: str = "test", seed: int = 0, checkpoint: str = "best",
               device: str = "auto", progress: bool = True, nll_samples: int = 2000,
               nll_max_agents: int | None = None, precision: str | None = None) -> dict:
    """KDE-NLL alone: the keys ``evaluate_run(..., nll=True)`` adds (``anll``, ``fnll``,
    ``nll_per_step``, ``nll_stride``, ``nll_agents``, timings), from the same draws, without the
    best-of-K pass. For scoring the NLL after a report was written (``bitrap reproduce``).

    Resumable: the windows scored so far are kept in ``<run_dir>/nll_<split>.partial.npz`` (see
    :func:`kde_nll_of_model`), so a call stopped part-way goes on from there when repeated.
    """
    model, cfg, meta, dev, windows = _load_for_eval(run_dir, split, checkpoint, device, None, precision)
    resume = (Path(run_dir) / f"nll_{split}.partial.npz", f"{checkpoint}:{meta.get('save_stamp')}")
    return _nll_keys(model, cfg, windows, seed, dev, nll_samples, nll_max_agents, progress, resume)


def _load_for_eval(run_dir: str | os.PathLike, split: str, checkpoint: str, device: str, data_root: str | None,
                   precision: str | None) -> tuple:
    """The run's model (on its device), config, checkpoint meta, device and ``split`` windows."""
    model, cfg, meta = load_model(run_dir, checkpoint)
    if precision is not None:
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"precision={precision!r}: expected fp32 or bf16")
        cfg.run.precision = precision
    if data_root is not None:
        cfg.data.root = data_root
    dev = resolve_device(device)
    model.to(dev)
    return model, cfg, meta, dev, load_split(cfg.data, split, seed=cfg.run.seed)


def _nll_keys(model: BiTraP | BiTraPGMM, cfg: Config, windows: TrajWindows | BoxWindows, seed: int,
              dev: torch.device, nll_samples: int, nll_max_agents: int | None, progress: bool,
              resume: tuple[Path, str] | None = None) -> dict:
    stride, scored = every_nth(windows, nll_max_agents)
    file, key = resume if resume is not None else (None, "")
    out = kde_nll_of_model(model, scored, nll_samples, seed, dev, cfg.run.precision, progress=progress,
                           resume_file=file, resume_key=f"{key}|stride {stride}")
    return {**out, "nll_stride": stride, "nll_agents": len(scored)}


@torch.no_grad()
def most_likely_paths(model: BiTraPGMM, windows: TrajWindows, device: torch.device | str = "cpu",
                      batch_size: int = 256) -> np.ndarray:
    """GMM most-likely futures (highest-weight component, means): (N, 1, T, D) world frame
    (metres, or pixel boxes for first-person data)."""
    model.eval()
    out = []
    for s in range(0, len(windows), batch_size):
        b = windows.batch(slice(s, s + batch_size), device)
        out.append(windows.to_world((model.most_likely(b.x, b.obs_len) + b.last_pos[:, None]).cpu().numpy()[:, None]))
    return np.concatenate(out)


def protocol_record(cfg: Config, meta: dict, checkpoint: str, windows: TrajWindows | BoxWindows) -> dict:
    """What a reader needs to know to trust a number: features, history rule, data, checkpoint."""
    why = {"best": f"lowest validation {cfg.run.select_metric.upper()} over epochs "
                   f"(epoch {meta.get('epoch')}, val {meta.get('val', {})})",
           "last": f"last epoch ({meta.get('epoch')})"}.get(
        checkpoint, f"epoch {meta.get('epoch')}, kept by run.keep_epochs (a fixed epoch, not a selection)")
    if isinstance(windows, BoxWindows):
        features = "boxes as centre/size divided by the image size (1920 x 1080); outputs back to pixels"
        history = (f"{cfg.data.t_obs} observed + {cfg.data.t_fut} future frames, windows "
                   f"{windows.meta.get('stride')} frames apart, tracks >= {windows.meta.get('min_track')} boxes")
    else:
        features = ("position (relative to last observed /3), velocity /2, acceleration /1; "
                    + ("backward differences over observed steps only" if cfg.data.protocol == "honest"
                       else "central differences over the whole track (LEAKS future positions)"))
        history = (f"train: >= {cfg.data.min_history} observed steps (left-padded); "
                   f"eval: full {cfg.data.t_obs} observed + {cfg.data.t_fut} future steps, stride 1")
    return {
        "source": cfg.data.source, "scene": cfg.data.scene if cfg.data.source == "eth_ucy" else None,
        "feature_mode": cfg.data.protocol, "features": features, "history_rule": history,
        "data_root": windows.meta.get("root"), "files": windows.meta.get("files"),
        "model": cfg.model.variant, "train_seed": cfg.run.seed, "checkpoint": checkpoint,
        "checkpoint_epoch": meta.get("epoch"), "checkpoint_step": meta.get("step"), "checkpoint_why": why,
        "precision": cfg.run.precision,
    }


def save_samples_npz(path: Path, windows: TrajWindows, pred: np.ndarray) -> None:
    """obs (N, T_obs, D), gt (N, T, D), pred (N, K, T, D) world frame (metres, or pixel boxes
    x1, y1, x2, y2), plus per window file (video), agent_id (pedestrian id) and last observed frame."""
    if isinstance(windows, BoxWindows):
        ids = dict(file=windows.video.astype(str), agent_id=windows.ped_id.astype(str), frame=windows.frame)
    else:
        ids = dict(file=windows.file.astype(str), agent_id=windows.agent_id, frame=windows.frame)
    arrays = dict(obs=windows.obs, gt=windows.fut, pred=pred.astype(np.float32), **ids)
    # Written as the .npz zip by hand: np.savez's own first parameter is named 'file', like our field.
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for key, value in arrays.items():
            with z.open(f"{key}.npy", "w") as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
