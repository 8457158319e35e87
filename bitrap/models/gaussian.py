"""Bivariate Gaussians in closed form, with the numerical guards the GMM variant relies on.

Covariances are (..., 2, 2) tensors; parameters come as log-sigmas (..., 2) and a correlation
(...,). Guards (tested): log-sigmas are clamped to [LOG_SIGMA_MIN, LOG_SIGMA_MAX], 1 - rho^2 is
kept >= ONE_MINUS_RHO2_MIN, determinants >= DET_MIN, log-densities of mixture weights >= LOG_PI_MIN.
The log-sigma floor is an argument (the GMM passes model.log_sigma_min).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

LOG_SIGMA_MIN, LOG_SIGMA_MAX = -7.0, 4.0  # sigma in [9e-4, 55] (metres or metres/second)
ONE_MINUS_RHO2_MIN = 1e-5
DET_MIN = 1e-12
LOG_PI_MIN = -1e5


def covariance(log_sigma: Tensor, rho_raw: Tensor, log_sigma_min: float = LOG_SIGMA_MIN) -> Tensor:
    """(..., 2) log-sigmas and (...,) unconstrained correlation -> (..., 2, 2) covariance.

    Log-sigmas are clamped to [log_sigma_min, LOG_SIGMA_MAX]."""
    s = torch.exp(log_sigma.clamp(log_sigma_min, LOG_SIGMA_MAX))
    rho = torch.tanh(rho_raw).clamp(-math.sqrt(1 - ONE_MINUS_RHO2_MIN), math.sqrt(1 - ONE_MINUS_RHO2_MIN))
    off = rho * s[..., 0] * s[..., 1]
    return torch.stack([torch.stack([s[..., 0] ** 2, off], -1), torch.stack([off, s[..., 1] ** 2], -1)], -2)


def split_params(p: Tensor, log_sigma_min: float = LOG_SIGMA_MIN) -> tuple[Tensor, Tensor]:
    """(..., 5) raw head output [mu(2), log_sigma(2), rho] -> mean (..., 2), covariance (..., 2, 2)."""
    return p[..., 0:2], covariance(p[..., 2:4], p[..., 4], log_sigma_min)


def log_prob(x: Tensor, mu: Tensor, cov: Tensor) -> Tensor:
    """log N(x | mu, cov) for (..., 2) points: (...)."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    det = (a * c - b * b).clamp(min=DET_MIN)
    dx, dy = (x - mu).unbind(-1)
    maha = (c * dx * dx - 2 * b * dx * dy + a * dy * dy) / det
    return -0.5 * maha - 0.5 * torch.log(det) - math.log(2 * math.pi)


def sample(mu: Tensor, cov: Tensor, eps: Tensor) -> Tensor:
    """mu + L eps with L the Cholesky factor of cov (closed form); eps standard normal (..., 2)."""
    l00 = torch.sqrt(cov[..., 0, 0])
    l10 = cov[..., 0, 1] / l00
    l11 = torch.sqrt((cov[..., 1, 1] - l10 * l10).clamp(min=DET_MIN))
    e0, e1 = eps.unbind(-1)
    return mu + torch.stack([l00 * e0, l10 * e0 + l11 * e1], -1)


def mixture_log_prob(x: Tensor, log_pi: Tensor, mu: Tensor, cov: Tensor) -> Tensor:
    """log sum_c pi_c N(x | mu_c, cov_c): x (B, 2) or (B, T, 2); log_pi (B, C); mu (B, C, [T,] 2)."""
    lp = log_prob(x.unsqueeze(1), mu, cov)  # (B, C[, T])
    w = log_pi.clamp(min=LOG_PI_MIN)
    if lp.ndim == 3:
        w = w[..., None]
    return torch.logsumexp(w + lp, dim=1)


# -- D-dimensional outputs as D/2 independent bivariate blocks (e.g. box centre and box size) ------
def split_blocks(p: Tensor, log_sigma_min: float = LOG_SIGMA_MIN) -> tuple[Tensor, Tensor]:
    """(..., 5 * nb) raw output -> mean (..., 2 * nb), block covariances (..., nb, 2, 2)."""
    nb = p.shape[-1] // 5
    mu, cov = split_params(p.unflatten(-1, (nb, 5)), log_sigma_min)  # (..., nb, 2), (..., nb, 2, 2)
    return mu.flatten(-2), cov


def log_prob_blocks(x: Tensor, mu: Tensor, cov: Tensor) -> Tensor:
    """Sum of the blocks' log-densities: x, mu (..., 2 * nb), cov (..., nb, 2, 2) -> (...)."""
    nb = cov.shape[-3]
    return log_prob(x.unflatten(-1, (nb, 2)), mu.unflatten(-1, (nb, 2)), cov).sum(-1)


def sample_blocks(mu: Tensor, cov: Tensor, eps: Tensor) -> Tensor:
    """Block-wise :func:`sample`: mu, eps (..., 2 * nb), cov (..., nb, 2, 2) -> (..., 2 * nb)."""
    nb = cov.shape[-3]
    return sample(mu.unflatten(-1, (nb, 2)), cov, eps.unflatten(-1, (nb, 2))).flatten(-2)


def mixture_log_prob_blocks(x: Tensor, log_pi: Tensor, mu: Tensor, cov: Tensor) -> Tensor:
    """log sum_c pi_c prod_blocks N(...): x (B, D) or (B, T, D); log_pi (B, C); mu (B, C, [T,] D);
    cov (B, C, [T,] nb, 2, 2)."""
    lp = log_prob_blocks(x.unsqueeze(1), mu, cov)  # (B, C[, T])
    w = log_pi.clamp(min=LOG_PI_MIN)
    if lp.ndim == 3:
        w = w[..., None]
    return torch.logsumexp(w + lp, dim=1)


def densest_component(log_pi: Tensor, mu: Tensor, cov: Tensor) -> Tensor:
    """Index (B,) of the component whose mean has the highest mixture density (a mode of the mixture,
    unlike the highest-weight component when the weights are near-uniform): log_pi (B, C),
    mu (B, C, 2 * nb), cov (B, C, nb, 2, 2)."""
    density = torch.stack([mixture_log_prob_blocks(mu[:, c], log_pi, mu, cov) for c in range(mu.shape[1])], 1)
    return density.argmax(-1)
