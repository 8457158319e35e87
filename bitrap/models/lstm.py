"""LSTM encoder-decoder baseline (the paper's Table I "LSTM"): deterministic, L2 loss.

x (B, T_obs, D_in) --LSTM--> (h, c) --LSTM cell rolled T steps, input = previous output--> (B, 1, T, D_out)
residuals from the last observed position/box.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from bitrap.config import ModelConfig, OptimConfig
from bitrap.data.batch import TrajBatch
from bitrap.models.bitrap import Prediction
from bitrap.models.parts import final_state


class LSTMEncoderDecoder(nn.Module):
    """Baseline: LSTM encoder, LSTM decoder rolled on its own outputs, L2 loss; one path per agent."""
    stochastic = False
    latent_dim = 0

    def __init__(self, cfg: ModelConfig, horizon: int = 12):
        super().__init__()
        self.cfg, self.horizon = cfg, horizon
        self.embed = nn.Linear(cfg.input_dim, cfg.hidden)
        self.encoder = nn.LSTM(cfg.hidden, cfg.hidden, batch_first=True)
        self.out_embed = nn.Linear(cfg.output_dim, cfg.hidden)
        self.decoder = nn.LSTMCell(cfg.hidden, cfg.hidden)
        self.head = nn.Linear(cfg.hidden, cfg.output_dim)

    def forward(self, x: Tensor, obs_len: Tensor, noise: Tensor | None = None, samples: int = 1,
                generator: torch.Generator | None = None) -> Prediction:
        """(B, T_obs, D_in) left-padded, obs_len (B,) -> one path per agent (K = 1)."""
        h, c = final_state(self.encoder, torch.relu(self.embed(x)), obs_len)
        h, c = h[0], c[0]
        out = torch.zeros(x.shape[0], self.cfg.output_dim, device=x.device, dtype=h.dtype)
        steps = []
        for _ in range(self.horizon):
            h, c = self.decoder(torch.relu(self.out_embed(out)), (h, c))
            out = self.head(h)
            steps.append(out)
        traj = torch.stack(steps, 1)[:, None]  # (B, 1, T, D)
        return Prediction(goal=traj[:, :, -1], traj=traj)

    def loss(self, batch: TrajBatch, step: int, optim: OptimConfig) -> dict[str, Tensor]:
        """Summed per-step L2 between the decoded path and the truth."""
        traj = self(batch.x, batch.obs_len).traj[:, 0]
        l2 = torch.linalg.norm(traj - batch.y, dim=-1).sum(-1).mean()
        return {"loss": l2, "traj": l2}
