"""BiTraP with a Gaussian latent (NP), its deterministic (D) and forward-only (TraP) ablations.

Yao et al., "BiTraP: Bi-directional Pedestrian Trajectory Prediction with Multi-modal Goal
Estimation", RA-L 2021, Sec. III; protocol facts in ../shared/PROTOCOLS.md "BiTraP-NP".

    x (B, T_obs, 6) --Encoder--> h (B, H)
    z ~ p(z|h) at test, q(z|h, y) in training        (B, K, Z)   [NP, TraP]
    goal = MLP([h, z])                                (B, K, 2)   residual from the last position
    way-points = BidirectionalDecoder(h, goal)        (B, K, T, 2) residual

Variants: ``bitrap_np`` (all of it), ``trap_np`` (no backward decoder; the forward one is
conditioned on the goal), ``bitrap_d`` (no latent: one goal and one path per agent, L2 loss).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from bitrap.config import ModelConfig, OptimConfig
from bitrap.data.batch import TrajBatch
from bitrap.device import autocast
from bitrap.models.parts import (
    BidirectionalDecoder,
    Encoder,
    GaussianLatent,
    future_encoder,
    mlp,
    mlp_shared_input,
    normal_noise,
    recognition_inputs,
)


@dataclass
class Prediction:
    """Sampled futures, relative to each agent's last observed position (world unit)."""

    goal: Tensor  # (B, K, 2)
    traj: Tensor  # (B, K, T, 2); traj[:, :, -1] is the decoded end point


class BiTraP(nn.Module):
    """One model for the three variants; ``cfg.variant`` picks which parts exist."""

    def __init__(self, cfg: ModelConfig, horizon: int = 12):
        super().__init__()
        self.cfg, self.horizon = cfg, horizon
        self.stochastic = cfg.variant != "bitrap_d"
        h = cfg.hidden
        self.encoder = Encoder(cfg.input_dim, h, cfg.encoder_dropout)
        if self.stochastic:
            self.future_encoder = future_encoder(cfg, h)
            self.latent = GaussianLatent(h, 2 * cfg.future_hidden, cfg.latent, cfg.mlp)
        z = cfg.latent if self.stochastic else 0
        self.goal_head = mlp([h + z, *cfg.mlp, cfg.output_dim])
        self.decoder = BidirectionalDecoder(h, cfg.decoder_input, cfg.output_dim, horizon,
                                            backward=cfg.variant != "trap_np", backward_hidden=cfg.backward_hidden,
                                            backward_input=cfg.backward_input, goal_skip=cfg.goal_skip,
                                            backward_context=cfg.backward_context)

    @property
    def latent_dim(self) -> int:
        """Size of the latent noise per sample (0 for the deterministic variant)."""
        return self.cfg.latent if self.stochastic else 0

    def _goals(self, h: Tensor, z: Tensor | None) -> Tensor:
        if z is None:
            return self.goal_head(h)[:, None]  # (B, 1, 2)
        return mlp_shared_input(self.goal_head, h, z)  # (B, K, 2)

    def forward(self, x: Tensor, obs_len: Tensor, noise: Tensor | None = None, samples: int = 20,
                generator: torch.Generator | None = None) -> Prediction:
        """Predict from the prior. x: (B, T_obs, 6), obs_len: (B,), noise: (B, K, Z) standard normal
        (drawn here from ``generator``, a CPU generator, when None; K = ``samples``). The
        deterministic variant returns K = 1."""
        h = self.encoder(x, obs_len)
        z = None
        if self.stochastic:
            if noise is None:
                noise = normal_noise(x.shape[0], samples, self.cfg.latent, generator=generator)
            noise = noise.to(device=h.device, dtype=h.dtype)
            mu, logvar = self.latent.prior_params(h)
            z = self.latent.sample(mu, logvar, noise)
        goal = self._goals(h, z)
        return Prediction(goal=goal, traj=self.decoder(h, goal))

    def loss(self, batch: TrajBatch, step: int, optim: OptimConfig) -> dict[str, Tensor]:
        """Training loss: best-of-many L2 on goal and path + annealed KL (PROTOCOLS "BiTraP-NP")."""
        h = self.encoder(batch.x, batch.obs_len)
        y = batch.y  # (B, T, 2)
        b = y.shape[0]
        if not self.stochastic:
            goal = self._goals(h, None)
            traj = self.decoder(h, goal)
            goal_l = torch.linalg.norm(goal[:, 0] - y[:, -1], dim=-1).mean()
            traj_l = torch.linalg.norm(traj[:, 0] - y, dim=-1).sum(-1).mean()
            return {"loss": goal_l + traj_l, "goal": goal_l, "traj": traj_l}
        code = self.future_encoder(*recognition_inputs(self.cfg, batch, y, h))
        mu_q, logvar_q = self.latent.posterior_params(h, code)
        mu_p, logvar_p = self.latent.prior_params(h)
        noise = torch.randn(b, self.cfg.k_train, self.cfg.latent, device=h.device, dtype=h.dtype)
        goal = self._goals(h, self.latent.sample(mu_q, logvar_q, noise))  # (B, K, 2)
        goal_err = torch.linalg.norm(goal - y[:, None, -1], dim=-1)  # (B, K)
        if self.cfg.best_of_many == "separate" and self.cfg.select_precision == "all":
            # Decode all K with gradients (the official cost).
            traj_err = torch.linalg.norm(self.decoder(h, goal) - y[:, None], dim=-1).sum(-1)  # (B, K)
            traj_l = traj_err.min(dim=1).values.mean()
        else:
            # The path loss reaches one path per agent: the goal-nearest sample's ("goal", official) or
            # the nearest path ("separate", found without a graph, cheap in bf16). Decoding only that
            # path gives the same loss and gradients as decoding all K, K times cheaper.
            best = goal_err.detach().argmin(dim=1) if self.cfg.best_of_many == "goal" else self.best_paths(h, goal, y)
            sel = goal[torch.arange(b), best][:, None]  # (B, 1, 2)
            traj_l = torch.linalg.norm(self.decoder(h, sel)[:, 0] - y, dim=-1).sum(-1).mean()
        goal_l = goal_err.min(dim=1).values.mean()
        kl = GaussianLatent.kl(mu_q.float(), logvar_q.float(), mu_p.float(), logvar_p.float())
        kl = kl.clamp(min=optim.kl_floor).mean()
        kl_w = kl_weight(step, optim)
        return {"loss": goal_l + traj_l + kl_w * kl, "goal": goal_l, "traj": traj_l, "kl": kl,
                "kl_weight": torch.tensor(kl_w)}

    @torch.no_grad()
    def best_paths(self, h: Tensor, goal: Tensor, y: Tensor) -> Tensor:
        """Index (B,) of the sample whose decoded path (from goal (B, K, 2)) is nearest y (B, T, 2)."""
        with autocast(h.device, "bf16" if self.cfg.select_precision == "bf16" else "fp32"):
            traj = self.decoder(h, goal)
        return torch.linalg.norm(traj.float() - y[:, None], dim=-1).sum(-1).argmin(dim=1)


def kl_weight(step: int, optim: OptimConfig) -> float:
    """Sigmoid ramp from 0 to ``kl_max`` centred at ``kl_center`` with width ``kl_width`` (iterations)."""
    return optim.kl_max / (1.0 + math.exp(-(step - optim.kl_center) / optim.kl_width))
