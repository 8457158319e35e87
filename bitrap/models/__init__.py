"""Model variants by name."""

from __future__ import annotations

from bitrap.config import ModelConfig
from bitrap.models.bitrap import BiTraP, Prediction
from bitrap.models.bitrap_gmm import BiTraPGMM
from bitrap.models.lstm import LSTMEncoderDecoder

VARIANTS = ("bitrap_np", "trap_np", "bitrap_d", "bitrap_gmm", "lstm")


def build_model(cfg: ModelConfig, horizon: int = 12, dt: float = 0.4) -> BiTraP | BiTraPGMM | LSTMEncoderDecoder:
    """The model named by ``cfg.variant``; ``dt`` (seconds per step) matters to the GMM's integrator."""
    if cfg.variant not in VARIANTS:
        raise ValueError(f"model.variant={cfg.variant!r}: expected one of {VARIANTS}")
    if cfg.variant == "lstm":
        return LSTMEncoderDecoder(cfg, horizon)
    if cfg.variant == "bitrap_gmm":
        model = BiTraPGMM(cfg, horizon)
        model.dt = dt
        return model
    return BiTraP(cfg, horizon)


__all__ = ["BiTraP", "BiTraPGMM", "LSTMEncoderDecoder", "Prediction", "VARIANTS", "build_model"]
