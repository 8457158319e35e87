"""Training: one plain loop (seed, data, model, Adam; per step: loss, backward, clip, step;
validate each epoch; checkpoint ``last`` every epoch and ``best`` on validation; inside long epochs a
``partial`` checkpoint every ``run.checkpoint_minutes``).

The test split is never read here: the ``best`` checkpoint is chosen on validation ADE (or FDE).
Each epoch's shuffling and noise are seeded from (seed, epoch), so a run resumed from its
``last`` checkpoint continues exactly as the uninterrupted run would have; a ``partial`` one also
holds the random states, the batch reached and the epoch's running sums, so resuming from it is
exact too.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from bitrap.checkpoint import (
    epoch_checkpoint_name,
    load_optimizer_state,
    read_meta,
    resolve_checkpoint,
    save_checkpoint,
)
from bitrap.config import Config, ConfigError, OptimConfig, save_config
from bitrap.data import TrajWindows, load_split
from bitrap.device import autocast, resolve_device
from bitrap.distill import distill_loss, load_teacher
from bitrap.evaluate import every_nth, ordinal, sample_futures
from bitrap.metrics import ade_fde
from bitrap.models import build_model

log = logging.getLogger("bitrap.train")

ROTATION_ANGLES = 24  # training rotations are multiples of 360/24 = 15 degrees (PROTOCOLS.md)
# Keys that may differ between a run and its --resume (everything else must match the saved config).
RESUMABLE_CHANGES = {"optim.epochs", "optim.min_steps", "run.device", "run.threads", "data.root", "run.max_steps",
                     "run.keep_epochs", "run.checkpoint_minutes"}


@dataclass
class RunResult:
    """What :func:`fit` returns: the run directory, best epoch and its validation metrics."""
    run_dir: Path
    best_epoch: int
    best_val: dict
    epochs_run: int
    seconds: float


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                              cwd=Path(__file__).parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _config_changes(saved: dict, now: dict, prefix: str = "") -> dict[str, tuple]:
    """Dotted keys whose values differ between two config dicts: {key: (saved, now)}."""
    out: dict[str, tuple] = {}
    for k in saved.keys():  # keys added to the code after the run was saved keep their defaults
        a, b = saved.get(k), now.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out.update(_config_changes(a, b, f"{prefix}{k}."))
        elif a != b:
            out[f"{prefix}{k}"] = (a, b)
    return out


def _setup_logging(run_dir: Path) -> logging.Handler:
    handler = logging.FileHandler(run_dir / "log.txt")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    logging.getLogger("bitrap").addHandler(handler)
    logging.getLogger("bitrap").setLevel(logging.INFO)
    return handler


def validate(model: torch.nn.Module, windows: TrajWindows, cfg: Config, device: torch.device) -> dict:
    """Best-of-K ADE/FDE on validation windows, with a fixed sampling seed."""
    pred = sample_futures(model, windows, cfg.run.eval_samples, seed=12345, device=device,
                          precision=cfg.run.precision)
    return ade_fde(pred, windows.fut)


# The terms of a model's loss dict that make its validation loss: goal, path (forward and backward) and KL,
# unweighted, as the official do_val sums them; the KL weight and the GMM's MI term stay out.
VAL_LOSS_TERMS = ("goal", "traj", "kl", "goal_nll", "fwd_nll", "bwd_nll")


@torch.no_grad()
def validation_loss(model: torch.nn.Module, windows: TrajWindows, cfg: Config, device: torch.device,
                    step: int, batch_size: int = 512) -> float:
    """The training loss's terms (VAL_LOSS_TERMS) on validation, unweighted, mean over windows; in eval
    mode (no dropout) with a fixed seed, the caller's random state untouched."""
    model.eval()
    total = 0.0
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(12345)
        for start in range(0, len(windows), batch_size):
            idx = np.arange(start, min(start + batch_size, len(windows)))
            with autocast(device, cfg.run.precision):
                losses = model.loss(windows.batch(idx, device), step, cfg.optim)
            total += len(idx) * sum(float(losses[k]) for k in VAL_LOSS_TERMS if k in losses)
    return total / len(windows)


def fit(cfg: Config, run_dir: str | os.PathLike, resume: bool = False, progress: bool = True,
        train: TrajWindows | None = None, val: TrajWindows | None = None) -> RunResult:
    """Train ``cfg`` into ``run_dir`` (config.yaml, log.txt, metrics.jsonl, checkpoints/)."""
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    if not resume and ((ckpt_dir / "last.json").exists() or (ckpt_dir / "partial.json").exists()):
        raise FileExistsError(f"{run_dir}: holds a run already; pass --resume to continue it or pick "
                              "another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    handler = _setup_logging(run_dir) if _distributed()[0] == 0 else logging.NullHandler()
    try:
        return _fit(cfg, run_dir, ckpt_dir, resume, progress, train, val)
    finally:
        logging.getLogger("bitrap").removeHandler(handler)
        handler.close()


def _distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment; (0, 1, 0) without it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0
    return int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0"))


class _LossModule(torch.nn.Module):
    """Routes model.loss (plus the distillation term, with a teacher) through forward, so
    DistributedDataParallel sees the call."""

    def __init__(self, model: torch.nn.Module, teacher: torch.nn.Module | None = None, distill=None):
        super().__init__()
        self.model = model
        self.teacher = [teacher]  # in a list: not a submodule, so neither saved nor given to DDP
        self.distill = distill

    def forward(self, batch, step: int, optim) -> dict:
        losses = self.model.loss(batch, step, optim)
        if self.teacher[0] is not None:
            d = distill_loss(self.model, self.teacher[0], batch, self.distill.samples)
            losses["distill"] = d
            losses["loss"] = losses["loss"] + self.distill.weight * d
        return losses


def _rank_checksums(model: torch.nn.Module, world: int) -> list[list[float]]:
    """Per-rank fingerprints of the weights (sum and sum of squares per tensor), gathered everywhere."""
    import torch.distributed as dist

    mine = torch.tensor([[float(p.detach().double().sum()), float(p.detach().double().pow(2).sum())]
                         for p in model.parameters()],
                        dtype=torch.float64)
    every = [torch.zeros_like(mine) for _ in range(world)]
    dist.all_gather(every, mine)
    return [e.flatten().tolist() for e in every]


def _restore(run_dir: Path, name: str, cfg: Config, model: torch.nn.Module, optimizer, plateau=None) -> dict:
    """Load checkpoint ``name`` of ``run_dir`` into model, optimiser and plateau schedule (after checking
    that the config differs only in resumable keys); returns its meta."""
    from safetensors.torch import load_file

    weights = resolve_checkpoint(run_dir, name)
    meta = read_meta(weights)
    changed = _config_changes(meta["config"], cfg.to_dict())
    if set(changed) - RESUMABLE_CHANGES:
        raise ConfigError(f"{run_dir}: --resume with a different config: "
                          + ", ".join(f"{k}: saved {a!r}, now {b!r}" for k, (a, b) in changed.items())
                          + f" (only {sorted(RESUMABLE_CHANGES)} may change on resume)")
    model.load_state_dict(load_file(str(weights)))
    load_optimizer_state(weights, optimizer, meta)
    if plateau is not None:
        plateau.load_state_dict(meta["lr_plateau"])
    return meta


def _remove_partial(ckpt_dir: Path) -> None:
    for suffix in (".json", ".safetensors", ".optim.safetensors"):
        (ckpt_dir / f"partial{suffix}").unlink(missing_ok=True)


def _plateau_meta(plateau) -> dict:
    """The plateau schedule's state for a checkpoint's meta (nothing for the exponential schedule)."""
    return {} if plateau is None else {"lr_plateau": plateau.state_dict()}


def epochs_to_run(optim: OptimConfig, batches_per_epoch: int) -> int:
    """``optim.epochs``, raised so that training takes at least ``optim.min_steps`` iterations."""
    return max(optim.epochs, math.ceil(optim.min_steps / max(batches_per_epoch, 1)))


def _fit(cfg, run_dir, ckpt_dir, resume, progress, train, val) -> RunResult:
    t_start = time.perf_counter()
    if cfg.run.threads > 0:
        torch.set_num_threads(cfg.run.threads)
    rank, world, local_rank = _distributed()
    device = resolve_device(cfg.run.device)
    if world > 1:
        import torch.distributed as dist

        if device.type == "cuda":
            device = torch.device("cuda", local_rank)
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if cfg.optim.batch_size % world:
            raise ConfigError(f"optim.batch_size={cfg.optim.batch_size} is not divisible by {world} processes")
        progress = progress and rank == 0
    torch.manual_seed(cfg.run.seed)
    train = train if train is not None else load_split(cfg.data, "train", cfg.run.seed)
    val = val if val is not None else load_split(cfg.data, "val", cfg.run.seed)
    if len(train) == 0 or len(val) == 0:
        hint = (f"; with data.source=csv, check data.frame_step={cfg.data.frame_step} against the frame ids"
                if cfg.data.source == "csv" else "")
        raise ValueError(f"empty split: {len(train)} training and {len(val)} validation windows from "
                         f"data.source={cfg.data.source!r} (root {cfg.data.root or '$BITRAP_DATA'}); a window needs "
                         f"a track of data.t_obs + data.t_fut = {cfg.data.t_obs + cfg.data.t_fut} steps{hint}")
    n_val = len(val)
    stride, val = every_nth(val, cfg.run.val_max_windows)
    val_of = f" (every {ordinal(stride)} of {n_val})" if stride > 1 else ""
    model = build_model(cfg.model, cfg.data.t_fut, dt=train.dt).to(device)
    teacher = load_teacher(cfg, model, device) if cfg.distill.teacher else None
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.optim.lr)
    plateau = None
    if cfg.optim.lr_schedule == "plateau":
        plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimizer, factor=cfg.optim.plateau_factor, patience=cfg.optim.plateau_patience,
            min_lr=cfg.optim.plateau_min_lr)
    loss_fn = _LossModule(model, teacher, cfg.distill)
    if world > 1:  # same start weights on every rank, then gradients averaged every step
        from torch.nn.parallel import DistributedDataParallel

        loss_fn = DistributedDataParallel(loss_fn, device_ids=[local_rank] if device.type == "cuda" else None)
    start_epoch, step, best_val, best_epoch = 0, 0, math.inf, -1
    partial = None  # the meta of a mid-epoch checkpoint to go on from
    if resume and (ckpt_dir / "last.json").exists():
        meta = _restore(run_dir, "last", cfg, model, optimizer, plateau)
        start_epoch, step = meta["epoch"] + 1, meta["step"]
        best_val, best_epoch = meta["best_val"], meta["best_epoch"]
        log.info("resumed from %s at epoch %d, step %d", ckpt_dir / "last.safetensors", start_epoch, step)
    if resume and (ckpt_dir / "partial.json").exists():
        try:
            partial_epoch = read_meta(ckpt_dir / "partial.safetensors", with_optimizer=True)["epoch"]
        except (ValueError, OSError) as e:  # killed while saving it: go on from the epoch's start
            log.warning("ignoring the partial checkpoint: %s", e)
            partial_epoch = None
        if partial_epoch == start_epoch:
            partial = _restore(run_dir, "partial", cfg, model, optimizer, plateau)
            step, best_val, best_epoch = partial["step"], partial["best_val"], partial["best_epoch"]
            log.info("resumed from %s inside epoch %d, after batch %d (step %d)", ckpt_dir / "partial.safetensors",
                     start_epoch, partial["batch"] + 1, step)
        else:  # broken, or left from an epoch that then finished (killed between its last save and the clean-up)
            _remove_partial(ckpt_dir)
    if resume and step == 0 and partial is None:
        log.info("--resume given but %s has no checkpoint: starting from scratch", run_dir)
    if rank == 0:
        save_config(cfg, run_dir / "config.yaml")
    log.info("config: %s", json.dumps(cfg.to_dict()))
    log.info("data: %d training windows, %d validation windows%s; %d parameters; device %s", len(train),
             len(val), val_of, sum(p.numel() for p in model.parameters()), device)
    commit = _git_commit()
    n_batches = math.ceil(len(train) / cfg.optim.batch_size)
    n_epochs = epochs_to_run(cfg.optim, n_batches)
    if n_epochs > cfg.optim.epochs:
        log.info("optim.min_steps=%d: %d epochs of %d steps instead of %d", cfg.optim.min_steps, n_epochs,
                 n_batches, cfg.optim.epochs)
    epoch = start_epoch - 1
    for epoch in range(start_epoch, n_epochs):
        model.train()
        gen = torch.Generator().manual_seed(cfg.run.seed * 100_003 + epoch)  # same on every rank
        torch.manual_seed(cfg.run.seed * 100_003 + epoch + 7919 * rank)  # latent noise, dropout: per rank
        order = torch.randperm(len(train), generator=gen).numpy()
        sums: dict[str, float] = {}
        first, seconds_before = 0, 0.0
        if partial is not None:  # go on after the batch the partial checkpoint reached
            gen.set_state(torch.tensor(partial["rng"]["batches"], dtype=torch.uint8))
            torch.set_rng_state(torch.tensor(partial["rng"]["torch"], dtype=torch.uint8))
            if "cuda" in partial["rng"] and device.type == "cuda":
                torch.cuda.set_rng_state(torch.tensor(partial["rng"]["cuda"], dtype=torch.uint8), device)
            sums, first, seconds_before = partial["sums"], partial["batch"] + 1, partial["train_seconds"]
            partial = None
        t0 = time.perf_counter() - seconds_before
        saved_at = time.perf_counter()
        save_every = 60 * cfg.run.checkpoint_minutes if world == 1 else 0  # one rank cannot save the others' RNG
        bar = tqdm(range(first, n_batches), desc=f"epoch {epoch + 1}/{n_epochs}", unit="it", initial=first,
                   total=n_batches, disable=not progress, leave=False)
        for i in bar:
            # The global batch, then this rank's share of it (the whole batch without torchrun).
            idx = np.sort(order[i * cfg.optim.batch_size:(i + 1) * cfg.optim.batch_size])
            k = torch.randint(ROTATION_ANGLES, (len(idx),), generator=gen)
            idx, k = idx[rank::world], k[rank::world]
            batch = train.batch(idx, device)
            if cfg.data.rotate:
                batch = batch.rotated((k * (2 * math.pi / ROTATION_ANGLES)).to(device))
            if plateau is None:  # exponential decay per iteration
                for g in optimizer.param_groups:
                    g["lr"] = cfg.optim.lr * cfg.optim.lr_decay ** step
            with autocast(device, cfg.run.precision):
                losses = loss_fn(batch, step, cfg.optim)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            torch.nn.utils.clip_grad_value_(model.parameters(), cfg.optim.grad_clip)
            optimizer.step()
            step += 1
            for k_, v in losses.items():
                sums[k_] = sums.get(k_, 0.0) + float(v.detach())
            if i % 20 == 0:
                bar.set_postfix(loss=f"{float(losses['loss'].detach()):.3f}")
            if cfg.run.max_steps and step >= cfg.run.max_steps:
                break
            if save_every and i + 1 < n_batches and time.perf_counter() - saved_at >= save_every:
                rng = {"batches": gen.get_state().tolist(), "torch": torch.get_rng_state().tolist()}
                if device.type == "cuda":
                    rng["cuda"] = torch.cuda.get_rng_state(device).tolist()
                save_checkpoint(ckpt_dir, "partial", model, cfg,
                                {"epoch": epoch, "batch": i, "step": step, "sums": sums, "rng": rng,
                                 "train_seconds": time.perf_counter() - t0, "best_val": best_val,
                                 "best_epoch": best_epoch, **_plateau_meta(plateau)}, optimizer)
                saved_at = time.perf_counter()
        bar.close()
        if not all(math.isfinite(v) for v in sums.values()):
            raise FloatingPointError(f"non-finite training loss in epoch {epoch}: {sums}")
        done = i + 1
        train_s = time.perf_counter() - t0
        val_metrics = validate(model, val, cfg, device)
        if cfg.optim.lr_schedule == "plateau" and cfg.optim.plateau_on == "val_loss":
            val_metrics["loss"] = validation_loss(model, val, cfg, device, step)
        record = {"epoch": epoch, "step": step, **{f"train_{k}": v / done for k, v in sums.items()},
                  **{f"val_{k}": v for k, v in val_metrics.items()},
                  "lr": optimizer.param_groups[0]["lr"], "train_seconds": round(train_s, 2),
                  "ms_per_step": round(1000 * train_s / done, 1)}
        score = val_metrics[cfg.run.select_metric]
        meta = {"epoch": epoch, "step": step, "val": val_metrics, "git_commit": commit, "seed": cfg.run.seed,
                "dt": train.dt}
        if world > 1:
            meta["world_size"] = world
            meta["rank_checksums"] = _rank_checksums(model, world)
        improved = score < best_val
        if plateau is not None:  # after the epoch's record took the rate it trained with
            plateau.step(val_metrics["loss"] if cfg.optim.plateau_on == "val_loss" else score)
        if improved:
            best_val, best_epoch = score, epoch
        if rank == 0:  # every rank holds the same weights; one writes
            if improved:
                save_checkpoint(ckpt_dir, "best", model, cfg, {**meta, "selected_on": f"val_{cfg.run.select_metric}"})
            save_checkpoint(ckpt_dir, "last", model, cfg, {**meta, "best_val": best_val, "best_epoch": best_epoch,
                                                           **_plateau_meta(plateau)}, optimizer)
            _remove_partial(ckpt_dir)
            if cfg.run.keep_epochs:
                save_checkpoint(ckpt_dir, epoch_checkpoint_name(epoch), model, cfg, meta)
            with open(run_dir / "metrics.jsonl", "a") as f:
                f.write(json.dumps(record) + "\n")
        if world > 1:
            import torch.distributed as dist

            dist.barrier()
        log.info("epoch %d: train loss %.4f, val ADE %.4f FDE %.4f (best epoch %d), %.0f ms/step", epoch,
                 record["train_loss"], val_metrics["ade"], val_metrics["fde"], best_epoch, record["ms_per_step"])
        if progress:
            tqdm.write(f"epoch {epoch + 1}/{n_epochs}: loss {record['train_loss']:.3f}  "
                       f"val ADE {val_metrics['ade']:.3f} FDE {val_metrics['fde']:.3f}  "
                       f"({record['ms_per_step']:.0f} ms/step)")
        if cfg.run.max_steps and step >= cfg.run.max_steps:
            break
    best_meta = read_meta(resolve_checkpoint(run_dir, "best")) if best_epoch >= 0 else {}
    if world > 1:
        import torch.distributed as dist

        dist.destroy_process_group()
    return RunResult(run_dir, best_epoch, best_meta.get("val", {}), epoch + 1 - start_epoch,
                     time.perf_counter() - t_start)
