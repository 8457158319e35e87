"""Model variants by name."""

from __future__ import annotations

from bitrap.config import ModelConfig
from bitrap.models.bitrap import BiTraP, Prediction

VARIANTS = ("bitrap_np", "trap_np", "bitrap_d")


def build_model(cfg: ModelConfig, horizon: int = 12) -> BiTraP:
    """The model named by ``cfg.variant``."""
    if cfg.variant not in VARIANTS:
        raise ValueError(f"model.variant={cfg.variant!r}: expected one of {VARIANTS}")
    return BiTraP(cfg, horizon)


__all__ = ["BiTraP", "Prediction", "VARIANTS", "build_model"]
