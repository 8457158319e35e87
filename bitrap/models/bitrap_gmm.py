"""BiTraP-GMM: categorical latent, goal and per-step velocity Gaussians, bi-directional NLL.

Yao et al., RA-L 2021, Sec. III-C; protocol facts in ../shared/PROTOCOLS.md "BiTraP-GMM".

    x (B, T_obs, 6) --Encoder--> h (B, H)
    z in {1..C}: prior p(z|h), recognition q(z|h, y); logits clipped by a ramped bound
    goal | z ~ N(mu_c, Sigma_c)                           (B, C, 2) per component
    velocity_t | z ~ N(m_ct, S_ct) from the bi-directional decoder, t = 1..T
    position_t = sum_{s<=t} dt v_s:  mean sum dt m_cs, covariance sum dt^2 S_cs    (single integrator)

Training enumerates every component (all modes get gradients) with mixture weights q(z|h, y);
test draws C-valued z from the prior independently per agent, then a goal sample and a velocity
sample per step, and integrates. The velocity integrated is the sample fed back to the backward GRU
(``model.gmm_sample: feedback``) or, as the official code, a fresh draw from that step's Gaussian
(``fresh``). The forward rollout starts from h alone (once per agent; with
``model.forward_z`` from [h, one-hot z], once per component, as the official code); the backward rollout
starts from [h, one-hot z], its inputs the reparameterised goal sample, then each step's sampled
velocity. Loss: goal NLL + forward NLL + backward NLL (velocities
integrated in reverse from the true goal) + KL weight * max(KL(q||p), floor) - mi_weight * MI, MI the
batch mutual information of the prior (``model.mi_on: prior``, the official code) or the posterior.
The mixture lives in model units / ``model.output_unit`` (chosen so that velocities are O(1)); the
sampled paths and :meth:`BiTraPGMM.mixture` come back in model units.

``model.goal_frame: scene`` reproduces a quirk of the official ETH-UCY code, for diagnosis only: its
goal mixture is scored against the goal in the file-centred scene frame while every input is relative
to the last observed position, so the goal head cannot know where that frame's origin is. The goal
samples that start the backward rollout and the returned goals are then in the scene frame; the
paths stay relative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from bitrap.config import ModelConfig, OptimConfig
from bitrap.data.batch import TrajBatch
from bitrap.models import gaussian as G
from bitrap.models.bitrap import Prediction, kl_weight
from bitrap.models.parts import (
    BidirectionalDecoder,
    Encoder,
    future_encoder,
    mlp,
    normal_noise,
    recognition_inputs,
    scene_position,
    uniform_noise,
)


@dataclass
class Mixture:
    """Per-component distributions for B agents and C components (positions relative, world unit)."""

    log_pi: Tensor  # (B, C) log mixture weights
    goal_mu: Tensor  # (B, C, D); D = 2 for positions, 4 for boxes (centre and size blocks)
    goal_cov: Tensor  # (B, C, nb, 2, 2); nb = D / 2 independent bivariate blocks
    vel_mu: Tensor  # (B, C, T, D) velocity means (decoder fed with means)
    vel_cov: Tensor  # (B, C, T, nb, 2, 2)
    pos_mu: Tensor  # (B, C, T, D) integrated position means
    pos_cov: Tensor  # (B, C, T, nb, 2, 2)


def zclip(step: int | None, optim: OptimConfig) -> float:
    """Bound on |logit| of the categorical latent, ramped from zclip_start to zclip_max."""
    if step is None:
        return optim.zclip_max
    ramp = 1.0 / (1.0 + math.exp(-(step - optim.zclip_center) / optim.zclip_width))
    return optim.zclip_start + (optim.zclip_max - optim.zclip_start) * ramp


def batch_mutual_information(log_w: Tensor) -> Tensor:
    """I(z; x) over a batch of categoricals log_w (B, C): H(mean_b w) - mean_b H(w).

    Subtracting it from the loss rewards distributions that are confident per agent and spread
    over the components across the batch (the official code subtracts the prior's, weight 1).
    """
    w = log_w.exp()
    w_bar = w.mean(0)
    return -(w_bar * torch.log(w_bar.clamp(min=1e-12))).sum() + (w * log_w).sum(-1).mean()


class BiTraPGMM(nn.Module):
    """BiTraP with a categorical latent and Gaussian-mixture outputs."""

    stochastic = True

    def __init__(self, cfg: ModelConfig, horizon: int = 12):
        super().__init__()
        self.cfg, self.horizon = cfg, horizon
        h, c = cfg.hidden, cfg.components
        if cfg.output_dim % 2:
            raise ValueError(f"model.output_dim={cfg.output_dim}: the GMM needs an even size (bivariate blocks)")
        if not cfg.output_unit > 0:
            raise ValueError(f"model.output_unit={cfg.output_unit}: must be positive")
        if not cfg.log_sigma_min < G.LOG_SIGMA_MAX:
            raise ValueError(f"model.log_sigma_min={cfg.log_sigma_min}: must be below the ceiling {G.LOG_SIGMA_MAX}")
        self.d, self.params = cfg.output_dim, 5 * (cfg.output_dim // 2)
        self.encoder = Encoder(cfg.input_dim, h, cfg.encoder_dropout)
        self.future_encoder = future_encoder(cfg, h)
        self.prior = mlp([h, *cfg.mlp, c])
        self.posterior = mlp([h + 2 * cfg.future_hidden, *cfg.mlp, c])
        goal_hidden = cfg.mlp if cfg.goal_head == "mlp" else ()  # "linear": the official one-layer head
        self.goal_head = mlp([h + c, *goal_hidden, self.params])  # per block: mean, log-sigma, correlation
        self.decoder = BidirectionalDecoder(h, cfg.decoder_input, cfg.output_dim, horizon,
                                            cond_dim=h + c, out_params=self.params,
                                            backward_hidden=cfg.backward_hidden,
                                            backward_input=cfg.backward_input,
                                            backward_cond=cfg.backward_cond,
                                            forward_cond=c if cfg.forward_z else 0,
                                            separate_goal_input=cfg.goal_embed == "separate")
        self.optim_defaults = OptimConfig()
        self.dt = 0.4  # seconds per step of the integrator; build_model sets it from the data

    @property
    def latent_dim(self) -> int:
        """0: the GMM draws its noise inside ``forward`` (or takes it as the ``noise`` tuple)."""
        return 0  # noise is drawn inside (component, goal and velocity draws); see forward

    # -- shared pieces -------------------------------------------------------------------------
    def _split(self, params: Tensor) -> tuple[Tensor, Tensor]:
        """Raw head output (..., 5 nb) -> means (..., D), block covariances (..., nb, 2, 2)."""
        return G.split_blocks(params, self.cfg.log_sigma_min)

    def _one_hot(self, h: Tensor) -> Tensor:
        """Every component's one-hot code for each agent of h: (B, C, C), h's device and dtype."""
        c = self.cfg.components
        return torch.eye(c, device=h.device, dtype=h.dtype)[None].expand(h.shape[0], c, c)

    def _cond(self, h: Tensor) -> Tensor:
        """[h, one-hot z] for every component: (B, C, H + C)."""
        b, c = h.shape[0], self.cfg.components
        eye = self._one_hot(h)
        return torch.cat([h[:, None].expand(b, c, -1), eye], dim=-1)

    def _forward_rows(self, h: Tensor) -> Tensor:
        """Forward-decoder part of every step's output per component: (B, C, T, P). From h alone
        (one rollout per agent, broadcast over components) or, with ``model.forward_z``, from h and
        each one-hot component (one rollout per component)."""
        b, c = h.shape[0], self.cfg.components
        if self.decoder.fwd_cond is None:
            return self.decoder.out_fwd(self.decoder.roll_forward(h))[:, None].expand(b, c, -1, -1)
        eye = self._one_hot(h).reshape(b * c, c)
        h_rows = h[:, None].expand(b, c, -1).reshape(b * c, -1)
        return self.decoder.out_fwd(self.decoder.roll_forward(h_rows, eye)).view(b, c, self.horizon, -1)

    def _decode(self, init: Tensor, fwd_rows: Tensor, first: Tensor, eps: Tensor | None,
                cond_ctx: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Backward rollout with sampled (or mean, if eps is None) velocity feedback.

        init (R, H_bwd) the initial backward state per sample (``decoder.backward_init`` of
        [h, one-hot z]), fwd_rows (R, T, P) forward-decoder part of the step output,
        first (R, D) the goal sample (residual), eps (R, T, D) or None, cond_ctx (R, I_bwd) or None
        (``decoder.cond_context`` of [h, one-hot z], added to the input at every step).
        Returns velocity means (R, T, D), covariances (R, T, nb, 2, 2) and the fed-back velocities (R, T, D).
        """
        fed: list[Tensor] = []

        def emit(t: int, bh: Tensor) -> tuple[Tensor, Tensor]:
            params = self.decoder.out_bwd(bh) + fwd_rows[:, t]
            mu, cov = self._split(params.float())
            v = mu if eps is None else G.sample_blocks(mu, cov, eps[:, t])
            fed.append(v)
            return params, v

        context = None if cond_ctx is None else cond_ctx[:, None].expand(-1, self.horizon, -1)
        params = torch.stack(self.decoder.roll_backward(init, first, emit, context), dim=1).float()  # (R, T, P)
        mu, cov = self._split(params)
        return mu, cov, torch.stack(fed[::-1], dim=1)

    def _mixture(self, h: Tensor, log_pi: Tensor, dt: float, sample_feedback: bool) -> Mixture:
        """Enumerate all C components: goal and velocity Gaussians, integrated positions."""
        b, c = h.shape[0], self.cfg.components
        cond = self._cond(h)  # (B, C, H + C)
        goal_mu, goal_cov = self._split(self.goal_head(cond).float())
        if sample_feedback:
            first = G.sample_blocks(goal_mu, goal_cov, torch.randn_like(goal_mu))
            eps = torch.randn(b * c, self.horizon, self.d, device=h.device)
        else:
            first, eps = goal_mu, None
        init = self.decoder.backward_init(cond.reshape(b * c, -1))
        ctx = self.decoder.cond_context(cond.reshape(b * c, -1))
        fwd_rows = self._forward_rows(h).reshape(b * c, self.horizon, -1)
        vel_mu, vel_cov, _ = self._decode(init, fwd_rows, first.reshape(b * c, self.d).to(h.dtype), eps, ctx)
        vel_mu = vel_mu.view(b, c, self.horizon, self.d)
        vel_cov = vel_cov.view(b, c, self.horizon, -1, 2, 2)
        return Mixture(log_pi, goal_mu, goal_cov, vel_mu, vel_cov,
                       pos_mu=dt * vel_mu.cumsum(2), pos_cov=dt**2 * vel_cov.cumsum(2))

    def _log_pi(self, logits: Tensor, clip: float | None) -> Tensor:
        """Log mixture weights (B, C) from logits (B, C), |logit| clipped at ``clip`` (None: not)."""
        logits = logits.float()
        if self.cfg.logit_center:
            logits = logits - logits.mean(-1, keepdim=True)
        if clip is not None:
            logits = logits.clamp(-clip, clip)
        return F.log_softmax(logits, dim=-1)

    def _draw_components(self, log_pi: Tensor, u: Tensor) -> Tensor:
        """Component per sample by inverse CDF: log_pi (B, C), u (B, K) uniform -> (B, K) indices;
        row b of u is read against agent b's own prior."""
        cdf = log_pi.exp().cumsum(-1)  # (B, C)
        return (u[..., None] > cdf[:, None, :]).sum(-1).clamp(max=self.cfg.components - 1)

    def _predict_clip(self) -> float | None:
        return zclip(None, self.optim_defaults) if self.cfg.test_logit_clip else None

    # -- inference -----------------------------------------------------------------------------
    def forward(self, x: Tensor, obs_len: Tensor, noise: tuple[Tensor, Tensor, Tensor] | None = None,
                samples: int = 20, generator: torch.Generator | None = None) -> Prediction:
        """Sample futures per agent: z from the prior (independently per agent), then a goal and
        per-step velocities, integrated. ``noise`` = (u (B, K) uniform in [0, 1) for the component
        by inverse CDF, goal eps (B, K, D), velocity eps (B, K, T, D) of the draws fed back to the
        backward GRU[, output eps (B, K, T, D) of the fresh draws of ``model.gmm_sample: fresh``])
        standard normal; drawn here from ``generator`` (CPU) when None."""
        h = self.encoder(x, obs_len)
        b, dev = h.shape[0], h.device
        fresh = self.cfg.gmm_sample == "fresh"
        if noise is None:
            k = samples
            noise = (uniform_noise(b, k, generator=generator), normal_noise(b, k, self.d, generator=generator),
                     normal_noise(b, k, self.horizon, self.d, generator=generator))
            if fresh:
                noise += (normal_noise(b, k, self.horizon, self.d, generator=generator),)
        if len(noise) != 3 + fresh:
            raise ValueError(f"noise: {len(noise)} tensors given, model.gmm_sample={self.cfg.gmm_sample!r} "
                             f"takes {3 + fresh} (u, eps_goal, eps_vel{', eps_out' if fresh else ''})")
        u, eps_goal, eps_vel, *eps_out = (n.to(dev) for n in noise)
        k = u.shape[1]
        log_pi = self._log_pi(self.prior(h), self._predict_clip())  # (B, C)
        comp = self._draw_components(log_pi, u)  # (B, K)
        cond_c = self._cond(h)  # (B, C, H + C)
        goal_mu, goal_cov = self._split(self.goal_head(cond_c).float())
        fwd = self._forward_rows(h)  # (B, C, T, P)
        rows = torch.arange(b, device=dev)[:, None]
        goal = G.sample_blocks(goal_mu[rows, comp], goal_cov[rows, comp], eps_goal)  # (B, K, D)
        init = self.decoder.backward_init(cond_c)[rows, comp].reshape(b * k, -1)  # per component, then picked
        ctx = self.decoder.cond_context(cond_c)
        ctx = None if ctx is None else ctx[rows, comp].reshape(b * k, -1)
        mu, cov, vel = self._decode(init, fwd[rows, comp].reshape(b * k, self.horizon, -1),
                                    goal.reshape(b * k, self.d).to(h.dtype),
                                    eps_vel.reshape(b * k, self.horizon, self.d), ctx)
        if fresh:  # a new draw around each step's mean, independent of the one fed back
            vel = G.sample_blocks(mu, cov, eps_out[0].reshape(b * k, self.horizon, self.d))
        traj = self.dt * vel.view(b, k, self.horizon, self.d).cumsum(2)
        u = self.cfg.output_unit
        return Prediction(goal=u * goal, traj=u * traj)

    def mixture(self, x: Tensor, obs_len: Tensor) -> Mixture:
        """The prior mixture with mean feedback: weights, goal and position Gaussians per component
        (model units)."""
        h = self.encoder(x, obs_len)
        log_pi = self._log_pi(self.prior(h), self._predict_clip())
        m = self._mixture(h, log_pi, self.dt, sample_feedback=False)
        u = self.cfg.output_unit
        return Mixture(m.log_pi, u * m.goal_mu, u**2 * m.goal_cov, u * m.vel_mu, u**2 * m.vel_cov,
                       u * m.pos_mu, u**2 * m.pos_cov)

    def most_likely(self, x: Tensor, obs_len: Tensor, rule: str = "weight") -> Tensor:
        """Mean path of one component: (B, T, D) residual. ``weight``: the highest prior weight
        (Trajectron++'s most-likely reading, our FDE-ML); ``density``: the component whose mean end
        point has the highest mixture density (benchmarks/gmm_most_likely.py compares them)."""
        m = self.mixture(x, obs_len)
        if rule == "weight":
            best = m.log_pi.argmax(-1)
        elif rule == "density":
            best = G.densest_component(m.log_pi, m.pos_mu[:, :, -1], m.pos_cov[:, :, -1])
        else:
            raise ValueError(f"rule={rule!r}: expected 'weight' or 'density'")
        return m.pos_mu[torch.arange(len(best)), best]

    # -- training ------------------------------------------------------------------------------
    def _clamp_steps(self, log_prob: Tensor) -> Tensor:
        """Per-step log-likelihoods (B, T) clamped at most ``traj_log_prob_max`` when it is set."""
        cap = self.cfg.traj_log_prob_max
        return log_prob if cap is None else log_prob.clamp(max=cap)

    def loss(self, batch: TrajBatch, step: int, optim: OptimConfig) -> dict[str, Tensor]:
        """Goal NLL + forward NLL + backward NLL + KL term - MI (PROTOCOLS "BiTraP-GMM")."""
        h = self.encoder(batch.x, batch.obs_len)
        y = batch.y.float() / self.cfg.output_unit  # (B, T, D) in the mixture's unit
        clip = zclip(step, optim)
        code = self.future_encoder(*recognition_inputs(self.cfg, batch, y, h, self.cfg.output_unit))
        log_q = self._log_pi(self.posterior(torch.cat([h, code], -1)), clip)
        log_p = self._log_pi(self.prior(h), clip)
        m = self._mixture(h, log_q, batch.dt, sample_feedback=True)
        goal = y[:, -1]
        if self.cfg.goal_frame == "scene":  # the official ETH-UCY code's target: the goal in the scene frame
            goal = goal + scene_position(batch, "model.goal_frame").float() / self.cfg.output_unit
        goal_lp = G.mixture_log_prob_blocks(goal, log_q, m.goal_mu, m.goal_cov)
        goal_lp = goal_lp.clamp(max=self.cfg.goal_log_prob_max)
        fwd_nll = -self._clamp_steps(G.mixture_log_prob_blocks(y, log_q, m.pos_mu, m.pos_cov)).sum(-1)  # (B,)
        out = {"goal_nll": -goal_lp.mean(), "fwd_nll": fwd_nll.mean()}
        total = out["goal_nll"] + out["fwd_nll"]
        if self.cfg.bi_loss:
            # Reverse integration from the true goal: position_t = y_T - sum_{s>t} dt v_s, scored
            # against [current position (0), y_1 .. y_{T-1}].
            rev_mu = m.vel_mu.flip(2).cumsum(2).flip(2)  # sum_{s>=t} v_s
            rev_cov = m.vel_cov.flip(2).cumsum(2).flip(2)
            pos_b = y[:, None, -1:] - batch.dt * rev_mu  # (B, C, T, D): index t -> position t-1
            cov_b = batch.dt**2 * rev_cov
            target = torch.cat([torch.zeros_like(y[:, :1]), y[:, :-1]], dim=1)
            bwd_nll = -self._clamp_steps(G.mixture_log_prob_blocks(target, log_q, pos_b, cov_b)).sum(-1)
            out["bwd_nll"] = bwd_nll.mean()
            total = total + out["bwd_nll"]
        q = log_q.exp()
        kl = (q * (log_q - log_p)).sum(-1).mean().clamp(min=optim.kl_floor)
        mi = batch_mutual_information(log_p if self.cfg.mi_on == "prior" else log_q)
        kl_w = kl_weight(step, optim)
        out.update(kl=kl, mi=mi, kl_weight=torch.tensor(kl_w))
        out["loss"] = total + kl_w * kl - self.cfg.mi_weight * mi
        return out
