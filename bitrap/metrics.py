"""Trajectory metrics (world units) and the constant-velocity baseline.

Shapes: N agents, K samples, T future steps, D = 2 coordinates.
"""

from __future__ import annotations

import numpy as np


def _check(pred: np.ndarray, gt: np.ndarray) -> None:
    if pred.ndim != 4 or gt.ndim != 3 or pred.shape[0] != gt.shape[0] or pred.shape[2:] != gt.shape[1:]:
        raise ValueError(f"pred has shape {pred.shape}, gt {gt.shape}: expected (N, K, T, D) and (N, T, D)")


def displacement_errors(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best-of-K ADE and FDE per agent: pred (N, K, T, D), gt (N, T, D) -> two (N,) arrays.

    ADE is the minimum over K of the mean L2 over time; FDE, separately, the minimum over K of the
    last-step L2 (../shared/PROTOCOLS.md "Metrics").
    """
    _check(pred, gt)
    dist = np.linalg.norm(pred - gt[:, None], axis=-1)  # (N, K, T)
    return dist.mean(-1).min(-1), dist[..., -1].min(-1)


def ade_fde(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Mean best-of-K ADE and FDE over agents."""
    ade, fde = displacement_errors(pred, gt)
    return {"ade": float(ade.mean()), "fde": float(fde.mean())}


def constant_velocity(obs: np.ndarray, t_fut: int) -> np.ndarray:
    """Extrapolate the last observed step: obs (N, T_obs, D) -> (N, 1, T_fut, D).

    Reads only the last two observed positions.
    """
    step = obs[:, -1] - obs[:, -2]
    k = np.arange(1, t_fut + 1, dtype=obs.dtype)[None, :, None]
    return (obs[:, -1][:, None] + k * step[:, None])[:, None]


def box_errors(pred: np.ndarray, gt: np.ndarray, horizons: tuple[int, ...] = (15, 30, 45)) -> dict[str, float]:
    """First-person box metrics in squared pixels (../shared/PROTOCOLS.md "Metrics", JAAD).

    pred (N, K, T, 4), gt (N, T, 4) boxes x1, y1, x2, y2. Per window: squared error averaged over
    the first h frames and the 4 coordinates (``mse_<h>``), over all frames of the box centres
    (``cmse``), and of the centre at the last frame (``cfmse``); each the minimum over the K samples,
    then the mean over windows.
    """
    _check(pred, gt)
    se = (pred - gt[:, None]) ** 2  # (N, K, T, 4)
    out = {f"mse_{h}": float(se[:, :, :h].mean((2, 3)).min(1).mean()) for h in horizons}
    centre = lambda b: (b[..., :2] + b[..., 2:]) / 2  # noqa: E731
    ce = (centre(pred) - centre(gt)[:, None]) ** 2  # (N, K, T, 2)
    out["cmse"] = float(ce.mean((2, 3)).min(1).mean())
    out["cfmse"] = float(ce[:, :, -1].mean(-1).min(1).mean())
    return out


def kalman_constant_velocity(obs: np.ndarray, t_fut: int, dt: float = 1.0, process_var: float = 1.0,
                             measurement_var: float = 4.0) -> np.ndarray:
    """Linear Kalman filter with a constant-velocity model per coordinate: obs (N, T_obs, D) -> (N, 1, T_fut, D).

    State (position, velocity) per coordinate; white-acceleration process noise ``process_var``
    (unit^2 / s^4 times dt terms) and measurement noise ``measurement_var`` (unit^2). Filtered over the
    observed steps, then the mean is predicted ``t_fut`` steps ahead.
    """
    n, t, d = obs.shape
    f = np.array([[1.0, dt], [0.0, 1.0]])
    q = process_var * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    x = np.stack([obs[:, 0], np.zeros((n, d))], -1)  # (N, D, 2)
    p = np.broadcast_to(np.diag([measurement_var, 100.0 * measurement_var]), (n, d, 2, 2)).copy()
    for k in range(1, t):
        x = x @ f.T
        p = f @ p @ f.T + q
        s = p[..., 0, 0] + measurement_var  # (N, D)
        gain = p[..., :, 0] / s[..., None]  # (N, D, 2)
        x = x + gain * (obs[:, k] - x[..., 0])[..., None]
        p = p - gain[..., :, None] * p[..., None, 0, :]
    out = []
    for _ in range(t_fut):
        x = x @ f.T
        out.append(x[..., 0])
    return np.stack(out, 1)[:, None]
