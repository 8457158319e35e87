"""Distillation: train a model with a narrow backward decoder to follow a trained paper-width one.

Many-sample prediction costs what the backward decoder costs, since it is the only part that
runs once per sample (``docs/benchmarks.md``). A narrow one trained from scratch is a little less
accurate (``docs/results.md``, ``bitrap_np_bwd32``). Here the student instead starts from the
teacher's weights wherever the shapes agree (encoder, latent nets, goal head, forward decoder)
and, with ``distill.freeze``, trains only its decoder. Its loss is the usual training loss plus
``distill.weight`` x the distance between its paths and the teacher's for the same prior draws:

    noise (B, S, Z) ~ N(0, 1), S = distill.samples
    student(x, noise).traj, teacher(x, noise).traj   (B, S, T, 2)
    distill = mean over agents and samples of sum over steps of || student - teacher ||

The teacher is read from its ``best`` checkpoint (chosen on validation) and must have held out
the same scene under the same protocol, so that distillation never shows the student test data.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import Tensor, nn

from bitrap.config import Config, ConfigError
from bitrap.data.batch import TrajBatch

log = logging.getLogger("bitrap.distill")

# The teacher's run must agree with the student's on these keys (data it saw, windows, latent).
MUST_MATCH = ("data.source", "data.scene", "data.protocol", "data.t_obs", "data.t_fut", "model.latent",
              "model.output_dim", "model.input_dim")


def teacher_dir(cfg: Config) -> Path:
    """``distill.teacher`` with {scene}, {seed} and {protocol} filled in."""
    try:
        return Path(cfg.distill.teacher.format(scene=cfg.data.scene, seed=cfg.run.seed, protocol=cfg.data.protocol))
    except (KeyError, IndexError, ValueError) as e:
        raise ConfigError(f"distill.teacher={cfg.distill.teacher!r}: bad placeholder {e} "
                          "(known: {scene}, {seed}, {protocol})") from None


def _get(d: dict, dotted: str):
    for part in dotted.split("."):
        d = d.get(part, {}) if isinstance(d, dict) else {}
    return d


def load_teacher(cfg: Config, student: nn.Module, device: torch.device) -> nn.Module:
    """The frozen teacher of ``cfg.distill``; with ``distill.freeze``, ``student`` gets the
    teacher's weights wherever name and shape agree and keeps only its decoder trainable."""
    from bitrap.checkpoint import load_model

    path = teacher_dir(cfg)
    if not (path / "checkpoints" / "best.json").is_file():
        raise ConfigError(f"distill.teacher: {path} holds no trained run (no checkpoints/best.json); train "
                          f"the teacher first, e.g. bitrap reproduce eth_ucy --model bitrap_np --protocol "
                          f"{cfg.data.protocol} --scenes {cfg.data.scene} --seeds {cfg.run.seed}")
    teacher, tcfg, meta = load_model(path, "best")
    mine, theirs = cfg.to_dict(), tcfg.to_dict()
    wrong = [f"{k}: teacher {_get(theirs, k)!r}, student {_get(mine, k)!r}" for k in MUST_MATCH
             if _get(theirs, k) != _get(mine, k)]
    if not getattr(teacher, "stochastic", False):
        wrong.append(f"model.variant: teacher {tcfg.model.variant!r} has no latent to share")
    if wrong:
        raise ConfigError(f"distill.teacher: {path} does not fit this run: " + "; ".join(wrong))
    teacher.to(device).requires_grad_(False)
    if cfg.distill.freeze:
        own = student.state_dict()
        copied = {k: v for k, v in teacher.state_dict().items() if k in own and own[k].shape == v.shape}
        student.load_state_dict(copied, strict=False)
        for name, p in student.named_parameters():
            p.requires_grad_(name.startswith("decoder."))
        log.info("distill: %d tensors copied from %s (epoch %d); trainable: decoder only", len(copied), path,
                 meta.get("epoch", -1))
    return teacher


def distill_loss(student: nn.Module, teacher: nn.Module, batch: TrajBatch, samples: int) -> Tensor:
    """Mean over agents and ``samples`` prior draws of the summed per-step distance between the
    student's and the teacher's paths for the same draws (model units, like the path loss)."""
    noise = torch.randn(batch.x.shape[0], samples, student.latent_dim, device=batch.x.device)
    with torch.no_grad():
        target = teacher(batch.x, batch.obs_len, noise=noise).traj  # (B, S, T, 2)
    pred = student(batch.x, batch.obs_len, noise=noise).traj
    return torch.linalg.norm(pred.float() - target.float(), dim=-1).sum(-1).mean()
