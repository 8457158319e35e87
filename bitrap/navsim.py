"""Robot-navigation simulation (BiTraP supplementary material): score candidate robot paths by
the predicted futures of the pedestrians around, and check the scores against what they did.

A *scene* is one ETH-UCY test window whose pedestrian (the "robot") shares its last observed
frame with at least one other test window (its neighbours: full history and full future). The
robot must go from its last observed position to its true position 12 steps later.

* Candidate paths: ``paths`` random quadratic or cubic Bezier curves from start to goal, with 12
  way-points at equal arc-length spacing; way-points 1..11 are jittered by up to +-50 % of the step
  length per coordinate (the goal stays put).
* Collision score of a path: the maximum, over its way-points and all neighbours, of the log-density
  of the way-point under a Gaussian KDE of the neighbour's predicted samples -- either the KDE of
  the time-aligned future step (``kde="per-step"``, default: the label is time-aligned too) or one
  KDE over all steps pooled (``kde="pooled"``, 2000 of the pooled samples). Log-densities are
  clipped below at ``SCORE_FLOOR`` (= -20, as the KDE-NLL metric). Computed exactly but lazily: a
  KDE is evaluated at a way-point only where an upper bound says it could raise the path's maximum
  (see :meth:`Clouds.scores`).
* Ground-truth label: collided if the path comes within ``COLLISION_RADIUS`` (0.2 m) of any
  neighbour's true position at the same step.
* Task 1: safest-path collision rate (SPCR) -- the lowest-score path of each scene (ties broken at
  random) collides in what share of scenes; also for a uniformly random path.
* Task 2: every path is a detection with its score; ROC AUC (exact, rank based) and AP over the
  40 recall levels 1/40 .. 1 (interpolated precision), and the curves for thresholds 6 .. -10.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from bitrap.data.batch import TrajWindows
from bitrap.kde import kernel_covariance

SCORE_FLOOR = -20.0
COLLISION_RADIUS = 0.2  # metres
THRESHOLDS = np.linspace(6.0, -10.0, 161)  # gamma sweep for the drawn curves
GRID_CELLS = (8, 32)  # cells per axis of the coarse-to-fine grids whose bounds decide which KDEs to evaluate
# The grid bounds are summed in float32 (half the memory traffic); their relative rounding error is
# ~1e-6, far below this slack added to every bound, so a bound never falls below the exact value.
BOUND_SLACK = 1e-4


# -- candidate paths ------------------------------------------------------------------------------
CONTROL_READINGS = ("box", "corridor")
KDE_READINGS = ("per-step", "pooled")


def bezier_paths(start: np.ndarray, goal: np.ndarray, n_paths: int,
                 rng: np.random.Generator | Sequence[np.random.Generator], steps: int = 12, jitter: float = 0.5,
                 control: str = "box") -> np.ndarray:
    """Random Bezier paths from ``start`` (2,) to ``goal`` (2,): (n_paths, steps, 2) way-points.

    Half the curves are quadratic, half cubic. The paper says only "random control points"; two
    readings: ``box`` (default) draws them uniformly in the axis-aligned rectangle spanned by start
    and goal; ``corridor`` around the straight line (along it uniformly in [0, 1] of its length,
    across it within +-0.6 of its length, at least 0.5 m), which bends paths much further.
    Way-points sit at equal arc length; all but the last are jittered by up to +-``jitter`` of the
    step length in each coordinate.

    With a sequence of R generators, each draws its own ``n_paths`` paths exactly as a call with it
    alone would, and the result is their concatenation: (R * n_paths, steps, 2).
    """
    if control not in CONTROL_READINGS:
        raise ValueError(f"control={control!r}: expected one of {CONTROL_READINGS}")
    rngs = [rng] if isinstance(rng, np.random.Generator) else list(rng)
    d = goal - start
    length = max(float(np.linalg.norm(d)), 1e-6)
    along = d / length
    across = np.array([-along[1], along[0]])
    # The draws, in the order of a path-by-path loop: path i takes 2 numbers per control point
    # (1 control point for even i, 2 for odd i), then 2 x (steps - 1) jitters. One call per
    # generator draws them all, so the paths are the same as drawing path by path.
    n_ctrl = np.tile(np.where(np.arange(n_paths) % 2 == 0, 1, 2), len(rngs))
    per_path = 2 * n_ctrl + 2 * (steps - 1)
    u = np.concatenate([g.random(int(per_path[:n_paths].sum())) for g in rngs])
    offset = np.concatenate([[0], np.cumsum(per_path)[:-1]])
    c1, c2 = u[offset[:, None] + [0, 1]], u[offset[:, None] + np.minimum([2, 3], per_path[:, None] - 1)]
    if control == "box":
        lo, hi = np.minimum(start, goal), np.maximum(start, goal)
        c1, c2 = lo + (hi - lo) * c1, lo + (hi - lo) * c2
    else:
        spread = max(0.6 * length, 0.5)
        c1 = start + c1[:, :1] * d + (-spread + 2 * spread * c1[:, 1:]) * across
        c2 = start + c2[:, :1] * d + (-spread + 2 * spread * c2[:, 1:]) * across
    n = len(n_ctrl)
    jitter_u = u[(offset + 2 * n_ctrl)[:, None] + np.arange(2 * (steps - 1))].reshape(n, steps - 1, 2)
    # Cubic curves take their two control points in order along the start-goal line (stable).
    swap = (n_ctrl == 2) & ((c2 - start) @ along < (c1 - start) @ along)
    c1, c2 = np.where(swap[:, None], c2, c1), np.where(swap[:, None], c1, c2)
    # Each kind of curve from its own Bernstein polynomials (the same arithmetic, operation for
    # operation, as evaluating both kinds for every path and keeping one).
    quad = n_ctrl == 1
    curve = np.empty((n, 2, _T.size))  # (P, 2, 200): x and y rows, contiguous along the curve
    q1, c1c, c2c = c1[quad][..., None], c1[~quad][..., None], c2[~quad][..., None]
    curve[quad] = _Q[0] * start[:, None] + _Q[1] * q1 + _Q[2] * goal[:, None]
    curve[~quad] = _C[0] * start[:, None] + _C[1] * c1c + _C[2] * c2c + _C[3] * goal[:, None]
    seg = np.diff(curve, axis=2)
    arc = np.zeros((n, _T.size))
    np.cumsum(np.sqrt(seg[:, 0] * seg[:, 0] + seg[:, 1] * seg[:, 1]), axis=1, out=arc[:, 1:])
    targets = arc[:, -1:] * np.arange(1, steps + 1) / steps  # (P, steps)
    wp = _interp_rows(targets, arc, curve)
    step_len = arc[:, -1] / steps
    wp[:, :-1] += (-jitter + 2 * jitter * jitter_u) * step_len[:, None, None]
    return wp


_T = np.linspace(0.0, 1.0, 200)  # curve parameters at which arc length is measured
_Q = ((1 - _T) ** 2, 2 * _T * (1 - _T), _T**2)  # quadratic Bernstein polynomials
_C = ((1 - _T) ** 3, 3 * _T * (1 - _T) ** 2, 3 * _T**2 * (1 - _T), _T**3)  # cubic


def _interp_rows(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """np.interp row by row: x (P, M), increasing xp (P, N), fp (P, 2, N) -> (P, M, 2)."""
    p, n = xp.shape
    # First xp >= x in each row, by one search over the rows laid end to end, each shifted past the last.
    shift = 2.0 * max(float(np.abs(xp).max()), float(np.abs(x).max()), 1.0) * np.arange(p)[:, None]
    hi = np.searchsorted((xp + shift).ravel(), (x + shift).ravel()).reshape(x.shape) - n * np.arange(p)[:, None]
    while True:  # the shift's rounding can merge values closer than its ulp: step to the exact index
        back = (hi > 0) & (np.take_along_axis(xp, np.maximum(hi - 1, 0), 1) >= x)
        ahead = (hi < n) & (np.take_along_axis(xp, np.minimum(hi, n - 1), 1) < x)
        if not (back.any() or ahead.any()):
            break
        hi = hi - back + ahead
    hi = np.clip(hi, 1, n - 1)
    x0, x1 = np.take_along_axis(xp, hi - 1, 1), np.take_along_axis(xp, hi, 1)
    w = np.where(x1 > x0, (x - x0) / np.where(x1 > x0, x1 - x0, 1.0), 1.0)[:, None]  # (P, 1, M)
    f0, f1 = np.take_along_axis(fp, (hi - 1)[:, None], 2), np.take_along_axis(fp, hi[:, None], 2)  # (P, 2, M)
    out = np.where((x >= xp[:, -1:])[:, None], fp[:, :, -1:], f0 + w * (f1 - f0))
    return out.transpose(0, 2, 1)


# -- labels and scores ----------------------------------------------------------------------------
def collision_labels(paths: np.ndarray, neighbour_gt: np.ndarray, radius: float = COLLISION_RADIUS) -> np.ndarray:
    """paths (P, T, 2), neighbour_gt (J, T, 2) -> (P,) bool: within ``radius`` at the same step."""
    if len(neighbour_gt) == 0:
        return np.zeros(len(paths), bool)
    dx = paths[:, None, :, 0] - neighbour_gt[None, :, :, 0]  # (P, J, T)
    dy = paths[:, None, :, 1] - neighbour_gt[None, :, :, 1]
    return np.sqrt((dx * dx + dy * dy).min(axis=(1, 2))) < radius


class Clouds:
    """KDEs of predicted samples, prepared once and scored against any way-points.

    samples (J, K, T, 2) of J windows. ``per-step``: one KDE per (window, step), scored at the
    time-aligned way-points; ``pooled``: one KDE per window over 2000 of its K x T samples,
    scored at every way-point. The kernels (Scott bandwidth, full covariance), their Cholesky
    factors, whitened samples and whitened bounding boxes are computed here, so a window shared by
    many scenes (every robot of a frame is its neighbours' neighbour) is prepared once.
    """

    def __init__(self, samples: np.ndarray, kde: str = "per-step", compiled: bool = False):
        _check_kde(kde)
        self._kernels = _kernels(compiled)
        s = torch.as_tensor(samples, dtype=torch.float64)
        j, k, t = s.shape[:3]
        self.kde, self.windows, self.steps = kde, j, t
        if kde == "per-step":
            clouds = s.permute(0, 2, 1, 3).reshape(j * t, k, 2)  # cloud index = window * T + step
        else:
            pick = torch.from_numpy(np.random.default_rng(0).choice(k * t, size=min(k * t, 2000), replace=False))
            clouds = s.reshape(j, k * t, 2)[:, pick]
        cov = kernel_covariance(clouds) + 1e-12 * torch.eye(2, dtype=torch.float64)
        self.n = clouds.shape[1]
        self.log_norm = -math.log(2 * math.pi) - 0.5 * torch.logdet(cov)
        self.chol = torch.linalg.cholesky(cov)
        self.white = self._whiten(torch.arange(len(clouds))[:, None], clouds)  # (G, n, 2): kernel N(0, I)
        self.lo, self.hi = self.white.amin(1), self.white.amax(1)  # (G, 2) box of the whitened samples
        self.world_lo, self.world_hi = clouds.amin(1), clouds.amax(1)  # (G, 2) box of the samples
        a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
        self.var_max = (a + c) / 2 + torch.sqrt(((a - c) / 2) ** 2 + b**2)  # (G,) kernel's largest eigenvalue
        self.white_x, self.white_y = self.white[..., 0].contiguous(), self.white[..., 1].contiguous()
        self.grids = [self._grid(cells) for cells in GRID_CELLS]

    def _grid(self, cells: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample counts on a cells x cells grid over each whitened box: (G, cells, cells), and the
        cells' sizes (G, 2); cell (a, b) starts at lo + (a, b) * size."""
        g, n = self.white.shape[:2]
        size = ((self.hi - self.lo) / cells).clamp(min=1e-12)
        ij = ((self.white - self.lo[:, None]) / size[:, None]).floor().clamp(0, cells - 1).long()  # (G, n, 2)
        flat = (torch.arange(g)[:, None] * cells + ij[..., 0]) * cells + ij[..., 1]
        count = torch.bincount(flat.reshape(-1), minlength=g * cells * cells).view(g, cells, cells).float()
        return count, size

    def scores(self, paths: np.ndarray, windows: np.ndarray | None = None) -> np.ndarray:
        """Collision score of each path: max clipped log-density over its way-points and ``windows``.

        paths (P, T, 2); windows: indices of the windows to score against (default all) -> (P,).

        Exact, without evaluating every KDE at every way-point (branch and bound): the log-density
        of a cloud at a point is at most the kernel's value at the nearest point of the cloud's
        whitened bounding box, and tighter bounds come from the coarse-to-fine grids (GRID_CELLS).
        A way-point that every path shares (the goal) is scored once and is every path's first
        lower bound. Then, bound by bound, each path's candidate with the highest bound is
        evaluated, and only candidates whose bound still exceeds the path's best value (and the
        floor) go on to the next bound and, at the end, to exact evaluation.
        """
        p, t, _ = paths.shape
        idx = torch.arange(self.windows) if windows is None else torch.as_tensor(np.asarray(windows), dtype=torch.long)
        best = torch.full((p,), SCORE_FLOOR, dtype=torch.float64)
        if len(idx) == 0 or p == 0:
            return best.numpy()
        pts = torch.as_tensor(paths, dtype=torch.float64)
        shared = (pts == pts[:1]).all(dim=2).all(dim=0)  # (T,) way-points equal on every path
        # Candidates: pair (j, s) is way-point s under the KDE of window j at step s (per-step) or
        # over all steps (pooled); cloud index of each pair, for the given way-point steps.
        def clouds_at(steps: torch.Tensor) -> torch.Tensor:
            if self.kde == "per-step":
                return (idx[:, None] * self.steps + steps[None]).reshape(-1)
            return idx[:, None].expand(len(idx), len(steps)).reshape(-1)

        steps = torch.arange(t)
        if shared.any():
            cloud = clouds_at(steps[shared])
            at = pts[0, steps[shared]][None].expand(len(idx), -1, 2).reshape(-1, 2)
            best[:] = self._log_density(cloud, self._whiten(cloud, at)).max().clamp(min=SCORE_FLOOR)
            steps = steps[~shared]
            if len(steps) == 0:
                return best.numpy()
        # Pairs (j, s) whose cloud is far from every path's way-point s are dropped before the
        # per-path work: the Mahalanobis distance is at least the Euclidean one over the kernel's
        # largest standard deviation, and the Euclidean one at least the gap between the cloud's
        # box and the box of the paths' way-points s.
        pair_cloud = clouds_at(steps)  # (J x S,), window-major
        pair_step = steps.repeat(len(idx))
        lo, hi = pts.amin(0)[pair_step], pts.amax(0)[pair_step]  # (J x S, 2) box of the way-points
        gap = (self.world_lo[pair_cloud] - hi).clamp(min=0) + (lo - self.world_hi[pair_cloud]).clamp(min=0)
        far = self.log_norm[pair_cloud] - 0.5 * gap.pow(2).sum(-1) / self.var_max[pair_cloud] + BOUND_SLACK
        keep = far > best[0]  # every path's best is the same so far
        if not keep.any():
            return best.numpy()
        cloud = pair_cloud[keep][None].expand(p, -1)  # (P, C) candidate clouds
        at = pts[:, pair_step[keep]]  # (P, C, 2)
        white_at = self._whiten(cloud, at)
        gap = (self.lo[cloud] - white_at).clamp(min=0) + (white_at - self.hi[cloud]).clamp(min=0)
        bound = -0.5 * gap.pow(2).sum(-1) + self.log_norm[cloud]  # (P, C) >= each candidate's log-density
        rows = torch.arange(p)
        for level in range(len(self.grids)):
            pi, ci = torch.nonzero(bound > best[:, None], as_tuple=True)
            if len(pi) == 0:
                return best.numpy()
            bound[pi, ci] = self._grid_bound(level, cloud[pi, ci], white_at[pi, ci])
            # Each path's candidate with the highest bound is evaluated; its value prunes the rest.
            top = bound.argmax(1)
            live = torch.nonzero(bound[rows, top] > best).flatten()
            if len(live):
                ll = self._log_density(cloud[live, top[live]], white_at[live, top[live]])
                best[live] = torch.maximum(best[live], ll)
                bound[live, top[live]] = -math.inf
        pi, ci = torch.nonzero(bound > best[:, None], as_tuple=True)
        if len(pi):
            best = best.scatter_reduce(0, pi, self._log_density(cloud[pi, ci], white_at[pi, ci]), reduce="amax")
        return best.numpy()

    def _grid_bound(self, level: int, cloud: torch.Tensor, white_at: torch.Tensor) -> torch.Tensor:
        """Upper bound on the log-density of each cloud (R,) at its whitened point (R, 2), taking every
        sample of a grid cell at the cell's nearest point to the query (see :func:`grid_log_bound`)."""
        count, size = self.grids[level]
        log_total = self._kernels["grid"](count, self.lo, size, cloud, white_at)
        return log_total - math.log(self.n) + self.log_norm[cloud] + BOUND_SLACK

    def _whiten(self, cloud: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Points x (..., 2) in the whitened frame of their clouds (...,): L^-1 x, L lower-triangular."""
        chol = self.chol[cloud]
        w0 = x[..., 0] / chol[..., 0, 0]
        return torch.stack([w0, (x[..., 1] - chol[..., 1, 0] * w0) / chol[..., 1, 1]], -1)

    def _log_density(self, cloud: torch.Tensor, white_at: torch.Tensor) -> torch.Tensor:
        """Log-density of the KDE of each ``cloud`` (R,) at its whitened point (R, 2) -> (R,)."""
        eager = self._kernels["exact"] is kernel_log_sum  # also after a failed compilation
        chunk = 256 if eager else 8192  # eager code materialises (chunk, n) arrays
        out = torch.empty(len(cloud), dtype=torch.float64)
        for a in range(0, len(cloud), chunk):
            out[a:a + chunk] = self._kernels["exact"](self.white_x, self.white_y, cloud[a:a + chunk],
                                                      white_at[a:a + chunk])
        return out - math.log(self.n) + self.log_norm[cloud]


def kernel_log_sum(white_x: torch.Tensor, white_y: torch.Tensor, cloud: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """log sum_i exp(-|q_r - w_ci|^2 / 2) for whitened samples (G, n) (x and y parts), clouds (R,),
    whitened points q (R, 2) -> (R,).

    Elementwise per point, not with torch.cdist, whose matrix-product path rounds a point
    differently depending on the batch: a point's value does not depend on what else is evaluated
    with it, so equal points get equal scores.
    """
    dy = q[:, 1:] - white_y[cloud]
    maha = (q[:, :1] - white_x[cloud]).square_().addcmul_(dy, dy)  # (R, n), in place: eager speed
    low = maha.amin(1, keepdim=True)
    return maha.sub_(low).mul_(-0.5).exp_().sum(1).log_() - 0.5 * low[:, 0]


def grid_log_bound(count: torch.Tensor, lo: torch.Tensor, size: torch.Tensor, cloud: torch.Tensor,
                   q: torch.Tensor) -> torch.Tensor:
    """log sum over the cells of a grid of count x exp(-gap^2 / 2), gap = distance from the whitened
    point to the cell: at least :func:`kernel_log_sum` of the samples binned into it.

    count (G, c, c) float32 sample counts, lo (G, 2) grid origins, size (G, 2) cell sizes,
    clouds (R,), points q (R, 2) -> (R,). The squared distance to a cell splits into a row and a
    column part, so the sum is a bilinear form ex^T count ey. A sum that underflows float32 gives
    +inf (no bound), which sends the candidate on to exact evaluation.
    """
    cells = count.shape[-1]
    s = size[cloud]  # (R, 2)
    u = ((q - lo[cloud]) / s)[..., None]  # (R, 2, 1) query in cell units
    i = torch.arange(cells, dtype=q.dtype, device=q.device)
    gap = ((i - u).clamp(min=0) + (u - i - 1).clamp(min=0)) * s[..., None]  # (R, 2, cells)
    e = -0.5 * gap * gap
    shift = e.amax(2, keepdim=True)  # exponents relative to the nearest row and column
    w = (e - shift).float().exp()
    total = (torch.bmm(w[:, 0, None], count[cloud]).squeeze(1) * w[:, 1]).sum(1).double()
    return torch.where(total > 0, total.log(), math.inf) + shift.sum((1, 2))


_COMPILED: dict[str, object] = {}


def _kernels(compiled: bool) -> dict:
    """The two hot kernels, eager or through torch.compile (built once per process)."""
    eager = {"exact": kernel_log_sum, "grid": grid_log_bound}
    if not compiled:
        return eager
    if not _COMPILED:
        kernels = {k: torch.compile(f, dynamic=True) for k, f in eager.items()}
        try:  # compile now, on small inputs, so that a missing C++ compiler shows here
            w, q = torch.zeros(2, 3, dtype=torch.float64), torch.zeros(3, 2, dtype=torch.float64)
            c = torch.tensor([0, 1, 1])
            kernels["exact"](w, w, c, q)
            kernels["grid"](torch.ones(2, 4, 4), w[:, :2], torch.ones(2, 2, dtype=torch.float64), c, q)
        except Exception as e:  # noqa: BLE001 -- any backend failure: fall back to the same code, eager
            warnings.warn(f"navsim: torch.compile failed ({type(e).__name__}: {str(e).splitlines()[0][:200]}); "
                          "running the KDE kernels eagerly (slower; scores equal to ~1e-15)", stacklevel=3)
            kernels = eager
        _COMPILED.update(kernels)
    return _COMPILED


def _check_kde(kde: str) -> None:
    if kde not in KDE_READINGS:
        raise ValueError(f"kde={kde!r}: expected one of {', '.join(KDE_READINGS)}")


def collision_scores(paths: np.ndarray, neighbour_samples: np.ndarray, kde: str = "per-step") -> np.ndarray:
    """Max KDE log-density over way-points and neighbours, clipped at SCORE_FLOOR.

    paths (P, T, 2); neighbour_samples (J, K, T, 2) predicted futures -> (P,) scores.
    """
    _check_kde(kde)
    if len(neighbour_samples) == 0:
        return np.full(len(paths), SCORE_FLOOR)
    return Clouds(neighbour_samples, kde).scores(paths)


# -- metrics --------------------------------------------------------------------------------------
def roc_auc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve (rank statistic, ties counted half), as sklearn.metrics.roc_auc_score."""
    from scipy.stats import rankdata

    labels = np.asarray(labels, bool)
    npos, nneg = labels.sum(), (~labels).sum()
    if npos == 0 or nneg == 0:
        return float("nan")
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - npos * (npos + 1) / 2) / (npos * nneg))


def average_precision_40(labels: np.ndarray, scores: np.ndarray) -> float:
    """AP over the 40 recall levels 1/40 .. 1: mean of the interpolated precision max_{r' >= r} P(r')."""
    labels = np.asarray(labels, bool)
    if labels.sum() == 0:
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    s, y = scores[order], labels[order]
    tp, fp = np.cumsum(y), np.cumsum(~y)
    last = np.r_[np.flatnonzero(np.diff(s) != 0), len(s) - 1]  # one operating point per distinct threshold
    precision, recall = tp[last] / (tp[last] + fp[last]), tp[last] / labels.sum()
    levels = np.arange(1, 41) / 40
    interp = [precision[recall >= r - 1e-12].max() if (recall >= r - 1e-12).any() else 0.0 for r in levels]
    return float(np.mean(interp))


def curves(labels: np.ndarray, scores: np.ndarray, thresholds: np.ndarray = THRESHOLDS) -> dict:
    """ROC (fpr, tpr) and P-R (recall, precision) at 'collided when score > gamma' thresholds."""
    labels = np.asarray(labels, bool)
    pred = scores[None, :] > thresholds[:, None]
    tp = (pred & labels).sum(1)
    fp = (pred & ~labels).sum(1)
    pos, neg = max(labels.sum(), 1), max((~labels).sum(), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(tp + fp > 0, tp / (tp + fp), 1.0)
    return {"thresholds": thresholds.tolist(), "fpr": (fp / neg).tolist(), "tpr": (tp / pos).tolist(),
            "recall": (tp / pos).tolist(), "precision": precision.tolist()}


# -- the simulation -------------------------------------------------------------------------------
@dataclass
class NavScene:
    """One simulation scene: the robot's window index and its neighbours' window indices."""
    robot: int  # window index of the robot
    neighbours: np.ndarray  # window indices of its neighbours


def find_scenes(windows: TrajWindows, max_scenes: int | None = None) -> list[NavScene]:
    """Every test window that shares its file and last observed frame with another test window.

    With ``max_scenes``, only every n-th such (file, frame) group is kept, the smallest n that
    leaves at most ``max_scenes`` scenes: whole groups, so each kept robot keeps all its neighbours
    and only the kept groups' windows need predictions.
    """
    key = np.char.add(np.char.add(windows.file.astype(str), "#"), windows.frame.astype(str))
    groups = [m for m in (np.flatnonzero(key == k) for k in np.unique(key)) if len(m) > 1]
    stride = group_stride(groups, max_scenes)
    return [NavScene(int(r), m[m != r]) for m in groups[::stride] for r in m]


def group_stride(groups: list[np.ndarray], max_scenes: int | None) -> int:
    """Smallest n such that every n-th group holds at most ``max_scenes`` windows in all (1 if None)."""
    if max_scenes is None:
        return 1
    if max_scenes < 1:
        raise ValueError(f"max_scenes must be at least 1, got {max_scenes}")
    stride = 1
    while sum(len(m) for m in groups[::stride]) > max_scenes and stride < len(groups):
        stride += 1
    return stride


def simulate(windows: TrajWindows, samples: np.ndarray, n_paths: int = 100, repeats: int = 5, seed: int = 0,
             kde: str = "per-step", progress: bool = True, control: str = "box",
             scenes: list[NavScene] | None = None, compiled: bool = False) -> dict:
    """Run both tasks. samples: (N, K, T, 2) predicted futures of every window, world frame
    (only the rows of ``scenes``' windows are read; default: every scene of ``windows``).
    ``compiled``: run the KDE kernels through torch.compile (scores equal to ~1e-15; several
    times faster, after a one-off compilation of some seconds)."""
    from tqdm import tqdm

    scenes = find_scenes(windows) if scenes is None else scenes
    # Scenes outer, repeats inner, one generator per repeat: each generator makes the same draws in
    # the same order as a repeat-by-repeat loop would, while the KDEs of a frame's windows are built
    # once for all its robots and the repeats' paths are scored together.
    rngs = [np.random.default_rng(seed * 1000 + rep) for rep in range(repeats)]
    picked_safe, picked_random = np.zeros((repeats, len(scenes)), bool), np.zeros((repeats, len(scenes)), bool)
    all_scores, all_labels = [[] for _ in range(repeats)], [[] for _ in range(repeats)]
    members, clouds = None, None
    for i, sc in enumerate(tqdm(scenes, desc="navsim", unit="scene", disable=not progress, leave=False)):
        group = np.union1d(sc.neighbours, [sc.robot])
        if members is None or not np.array_equal(group, members):
            members, clouds = group, Clouds(samples[group], kde, compiled)
        start, goal = windows.obs[sc.robot, -1].astype(float), windows.fut[sc.robot, -1].astype(float)
        paths = bezier_paths(start, goal, n_paths, rngs, windows.t_fut, control=control)  # (R x P, T, 2)
        scores = clouds.scores(paths, np.searchsorted(members, sc.neighbours)).reshape(repeats, n_paths)
        labels = collision_labels(paths, windows.fut[sc.neighbours]).reshape(repeats, n_paths)
        for rep, rng in enumerate(rngs):
            lowest = np.flatnonzero(scores[rep] == scores[rep].min())
            picked_safe[rep, i] = labels[rep, rng.choice(lowest)]
            picked_random[rep, i] = labels[rep, rng.integers(n_paths)]
            all_scores[rep].append(scores[rep])
            all_labels[rep].append(labels[rep])
    per_repeat = []
    for rep in range(repeats):
        scores, labels = np.concatenate(all_scores[rep]), np.concatenate(all_labels[rep])
        per_repeat.append({"spcr": float(np.mean(picked_safe[rep])), "spcr_random": float(np.mean(picked_random[rep])),
                           "auc": roc_auc(labels, scores), "ap40": average_precision_40(labels, scores),
                           "collided_paths": int(labels.sum()), "free_paths": int((~labels).sum()),
                           "curves": curves(labels, scores)})
    summary = {k: {"mean": float(np.nanmean([r[k] for r in per_repeat])),
                   "std": float(np.nanstd([r[k] for r in per_repeat]))}
               for k in ("spcr", "spcr_random", "auc", "ap40")}
    col = sum(r["collided_paths"] for r in per_repeat)
    free = sum(r["free_paths"] for r in per_repeat)
    return {"scenes": len(scenes), "paths_per_scene": n_paths, "repeats": repeats, "kde": kde, "control": control,
            "collided_to_free": f"1:{free / max(col, 1):.0f}", **summary, "per_repeat": per_repeat}


def run_navsim(run_dir: str | Path, out: str | Path, scene: str | None = None, n_paths: int = 100,
               samples: int = 2000, repeats: int = 5, seed: int = 0, kde: str = "per-step",
               device: str = "auto", progress: bool = True, precision: str | None = None,
               control: str = "box", max_scenes: int | None = None, compiled: bool = True) -> dict:
    """``bitrap navsim``: predict every test window of the scene, simulate, write JSON and plots.

    ``precision`` (fp32 | bf16) overrides the run's for sampling the neighbours' futures;
    ``max_scenes`` keeps every n-th frame group (see :func:`find_scenes`) for the big scenes;
    ``compiled``: the model and the KDE kernels through torch.compile (falls back to eager code,
    with a warning, where it cannot compile)."""
    from bitrap.checkpoint import load_model
    from bitrap.data import load_split
    from bitrap.device import Compiled, resolve_device
    from bitrap.evaluate import iter_samples

    t_start = time.perf_counter()
    model, cfg, _ = load_model(run_dir)
    if precision is not None:
        cfg.run.precision = precision
    if scene is not None:
        cfg.data.scene = scene
    dev = resolve_device(device)
    windows = load_split(cfg.data, "test", cfg.run.seed)
    scenes = find_scenes(windows, max_scenes)
    needed = np.unique(np.concatenate([[s.robot for s in scenes]] + [s.neighbours for s in scenes])) \
        if scenes else np.zeros(0, int)
    t0 = time.perf_counter()
    pred = np.zeros((len(windows), samples, windows.t_fut, 2), np.float32) if len(needed) else None
    model = model.to(dev)
    if compiled and _kernels(True)["exact"] is not kernel_log_sum:  # a compiler works here: the model too
        model = Compiled(model, dynamic=True, what="navsim sampling")  # same draws; bf16 roundings may differ
    if len(needed):  # batch by batch into place: univ's 24k windows x 2000 samples take 4.7 GB once
        for sl, p in iter_samples(model, windows.subset(needed), samples, seed, batch_size=16,
                                  device=dev, precision=cfg.run.precision, progress=progress):
            pred[needed[sl]] = p
    t_pred = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = simulate(windows, pred, n_paths, repeats, seed, kde, progress, control, scenes, compiled) if scenes \
        else {"scenes": 0}
    result["all_scenes"] = len(find_scenes(windows)) if max_scenes is not None else len(scenes)
    result.update({"model": model_label(cfg.model), "protocol": cfg.data.protocol, "scene": cfg.data.scene,
                   "samples": samples, "precision": cfg.run.precision, "test_windows": len(windows),
                   "windows_predicted": len(needed), "seconds_predict": round(t_pred, 1),
                   "seconds_simulate": round(time.perf_counter() - t0, 1), "run_dir": str(run_dir)})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if scenes:
        from bitrap.plot import plot_navsim_curves, plot_navsim_scene

        plot_navsim_curves(result, out)
        # Illustrate the first few scenes (seed's first repeat draws) that have a collided path.
        rng, shown = np.random.default_rng(seed * 1000), 0
        for sc in scenes:
            start, goal = windows.obs[sc.robot, -1].astype(float), windows.fut[sc.robot, -1].astype(float)
            paths = bezier_paths(start, goal, n_paths, rng, windows.t_fut, control=control)
            labels = collision_labels(paths, windows.fut[sc.neighbours])
            if not labels.any() or labels.all():
                continue
            scores = collision_scores(paths, pred[sc.neighbours], kde)
            plot_navsim_scene(windows.obs[sc.robot], paths, scores, labels, windows.obs[sc.neighbours],
                              pred[sc.neighbours][:, :200], out / f"navsim_scene_{shown}.png",
                              f"{windows.file[sc.robot]} frame {windows.frame[sc.robot]}: "
                              f"{labels.sum()} of {n_paths} paths collide")
            shown += 1
            if shown == 3:
                break
    # Wall time of the whole command from loading the checkpoint: data, sampling, simulation, plots.
    result["seconds_total"] = round(time.perf_counter() - t_start, 1)
    tmp = out / ".navsim.json.tmp"
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out / "navsim.json")
    return result


# -- results table --------------------------------------------------------------------------------
def model_label(m) -> str:
    """The variant, plus the widths where they differ from the paper's 256 (``bitrap_np_bwd32``)."""
    label = m.variant
    if m.hidden != 256:
        label += f"_h{m.hidden}"
    if m.backward_hidden and m.backward_hidden != m.hidden:
        label += f"_bwd{m.backward_hidden}"
    return label


#: Paper (BiTraP supplementary), per scene: random SPCR, then (SPCR, AUC, AP) for NP and GMM, in %.
PAPER = {"eth": (0.6, (0.3, 92.3, 24.2), (0.1, 95.5, 26.0)), "hotel": (0.4, (0.1, 86.4, 22.4), (0.0, 91.6, 29.1)),
         "univ": (8.5, (5.8, 81.0, 33.4), (3.6, 87.6, 43.4)), "zara1": (2.4, (0.6, 88.9, 38.6), (0.8, 90.4, 41.6)),
         "zara2": (6.1, (3.2, 81.0, 44.0), (2.5, 87.5, 52.6))}
TABLE_START, TABLE_END = "<!-- bitrap:navsim:start -->", "<!-- bitrap:navsim:end -->"
TABLE_HEAD = ("| model | protocol | scene | KDE, control points | scenes | collided : free | SPCR random | SPCR model "
              "| AUC | AP-40 | paper SPCR / AUC / AP (random) | command |")


def table_row(result: dict, command: str) -> str:
    """One Markdown row of the navsim table for a ``navsim.json`` result."""
    def pm(key: str, scale: float = 100.0, unit: str = "") -> str:
        return f"{scale * result[key]['mean']:.1f} ± {scale * result[key]['std']:.1f}{unit}"

    paper = PAPER.get(result["scene"])
    ref = "–"
    family = next((f for f in ("bitrap_np", "bitrap_gmm") if result["model"].startswith(f)), None)
    if paper and family:
        spcr, auc, ap = paper[1] if family == "bitrap_np" else paper[2]
        ref = f"{spcr} % / {auc} / {ap} ({paper[0]} %)"
    reading = f"{result['kde']}, {result.get('control', 'corridor')}"
    n = f"{result['scenes']}"
    if result.get("all_scenes", result["scenes"]) > result["scenes"]:
        n += f" of {result['all_scenes']}"
    return (f"| {result['model']} | {result['protocol']} | {result['scene']} | {reading} | {n} "
            f"| {result['collided_to_free'].replace(':', ' : ')} | {pm('spcr_random', unit=' %')} "
            f"| {pm('spcr', unit=' %')} | {pm('auc')} | {pm('ap40')} | {ref} | `{command}` |")


def write_table_row(path: Path, result: dict, command: str) -> None:
    """Insert or replace this (model, protocol, scene, KDE) row of the navsim table in ``path``."""
    import re

    row = table_row(result, command)
    key = row.split("|")[1:5]
    text = path.read_text() if path.exists() else "# Results\n"
    pattern = re.compile(re.escape(TABLE_START) + "(.*?)" + re.escape(TABLE_END), re.S)
    m = pattern.search(text)
    rows = [ln for ln in (m.group(1).splitlines() if m else []) if ln.startswith("| ") and not ln.startswith("| model")]
    rows = [ln for ln in rows if ln.split("|")[1:5] != key] + [row]
    rows.sort(key=lambda ln: ln.split("|")[1:5])
    body = "\n".join([TABLE_START, TABLE_HEAD, "|" + "---|" * (TABLE_HEAD.count("|") - 1), *rows, TABLE_END])
    text = pattern.sub(lambda _: body, text) if m else text.rstrip() + "\n\n" + body + "\n"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
