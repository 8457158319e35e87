"""Batched Gaussian KDE log-likelihood (Scott bandwidth, full covariance), as scipy's gaussian_kde.

``kde_log_likelihood(samples (G, n, d), points (G, d)) -> (G,)`` fits one KDE per group g on its n
samples and evaluates the log-density at its point. A group is, e.g., one agent at one future step.
Matches ``scipy.stats.gaussian_kde(samples[g].T).logpdf(points[g])`` (tested to 1e-4). Computed in
float64; a singular sample covariance (Cholesky fails) gets a tiny ridge (``RIDGE`` times its scale,
at least 1e-12) so that a collapsed cloud gives a finite, very peaked density instead of scipy's
LinAlgError.
"""

from __future__ import annotations

import math

import numpy as np
import torch

NLL_CLIP = -20.0  # log-densities below this are clipped (Trajectron++ / BiTraP protocol)
RIDGE = 1e-10


def kde_log_likelihood(samples: np.ndarray | torch.Tensor, points: np.ndarray | torch.Tensor,
                       chunk: int = 256) -> np.ndarray:
    """Log-density of each point under the KDE of its group's samples: (G, n, d), (G, d) -> (G,)."""
    p = np.asarray(points)
    if p.ndim != 2:
        raise ValueError(f"points {p.shape}: expected (G, d)")
    return kde_log_density(samples, p[:, None], chunk)[:, 0]


def kernel_covariance(samples: torch.Tensor) -> torch.Tensor:
    """Scott-bandwidth kernel covariance per group: (G, n, d) -> (G, d, d), as gaussian_kde."""
    g, n, d = samples.shape
    xc = samples - samples.mean(1, keepdim=True)
    return xc.transpose(1, 2) @ xc / (n - 1) * n ** (-2.0 / (d + 4))


def kde_log_density(samples: np.ndarray | torch.Tensor, points: np.ndarray | torch.Tensor,
                    chunk: int = 256) -> np.ndarray:
    """Log-density of m points per group under the KDE of the group's samples: (G, n, d), (G, m, d) -> (G, m)."""
    s = torch.as_tensor(np.asarray(samples), dtype=torch.float64)
    p = torch.as_tensor(np.asarray(points), dtype=torch.float64)
    if s.ndim != 3 or p.ndim != 3 or p.shape[0] != s.shape[0] or p.shape[2] != s.shape[2]:
        raise ValueError(f"samples {tuple(s.shape)} and points {tuple(p.shape)}: expected (G, n, d) and (G, m, d)")
    g, n, d = s.shape
    if n < 2:
        raise ValueError(f"a KDE needs at least 2 samples per group, got {n}")
    out = torch.empty(g, p.shape[1], dtype=torch.float64)
    for a in range(0, g, chunk):
        x = s[a:a + chunk]
        cov = kernel_covariance(x)
        chol, info = torch.linalg.cholesky_ex(cov)
        bad = info != 0
        if bool(bad.any()):  # singular cloud: add a ridge relative to its scale (scipy would raise)
            scale = torch.diagonal(cov[bad], dim1=1, dim2=2).mean(-1).clamp(min=1e-12)
            ridge = (RIDGE * scale)[:, None, None] * torch.eye(d, dtype=cov.dtype)
            chol[bad] = torch.linalg.cholesky(cov[bad] + ridge)
        # Whiten samples and points by the kernel's Cholesky factor: the kernel becomes N(0, I).
        xw = torch.linalg.solve_triangular(chol, x.transpose(1, 2), upper=False)  # (c, d, n)
        pw = torch.linalg.solve_triangular(chol, p[a:a + chunk].transpose(1, 2), upper=False)  # (c, d, m)
        maha = (pw.transpose(1, 2)[:, :, None, :] - xw.transpose(1, 2)[:, None, :, :]).pow(2).sum(-1)  # (c, m, n)
        log_det = 2 * torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(-1)
        log_norm = -0.5 * (d * math.log(2 * math.pi) + log_det) - math.log(n)
        out[a:a + chunk] = torch.logsumexp(-0.5 * maha, dim=2) + log_norm[:, None]
    return out.numpy()


def kde_nll_per_agent(pred: np.ndarray, gt: np.ndarray, clip: float = NLL_CLIP) -> np.ndarray:
    """Clipped KDE NLL per agent and step: pred (N, K, T, d), gt (N, T, d) -> (N, T)."""
    if pred.ndim != 4 or gt.shape != (pred.shape[0], *pred.shape[2:]):
        raise ValueError(f"pred {pred.shape}, gt {gt.shape}: expected (N, K, T, d) and (N, T, d)")
    n, k, t, d = pred.shape
    groups = np.ascontiguousarray(pred.transpose(0, 2, 1, 3)).reshape(n * t, k, d)
    ll = kde_log_likelihood(groups, gt.reshape(n * t, d)).reshape(n, t)
    return -np.maximum(ll, clip)


def kde_nll(pred: np.ndarray, gt: np.ndarray, clip: float = NLL_CLIP) -> dict:
    """KDE negative log-likelihood of the ground truth: pred (N, K, T, d), gt (N, T, d).

    Per agent and step: log-density of gt under the KDE of the K samples, clipped below at ``clip``.
    Returns ``anll`` (mean over steps and agents), ``fnll`` (last step), ``nll_per_step`` (T,) and
    the share of agent-steps at the clip (see :func:`nll_summary`).
    """
    return nll_summary(kde_nll_per_agent(pred, gt, clip), clip)


def nll_summary(nll: np.ndarray, clip: float = NLL_CLIP) -> dict:
    """Summary of clipped per-agent NLLs (N, T): ``anll``, ``fnll``, ``nll_per_step`` (T,),
    ``nll_clipped`` (share of agent-steps at the clip, where the ground truth lies so far outside
    the sample cloud that only the clip bounds its NLL) and ``nll_clipped_per_step`` (T,)."""
    per_step = nll.mean(0)
    clipped = nll >= -clip
    return {"anll": float(per_step.mean()), "fnll": float(per_step[-1]), "nll_per_step": per_step.tolist(),
            "nll_clipped": float(clipped.mean()), "nll_clipped_per_step": clipped.mean(0).tolist()}
