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
  (see :meth:`Clouds._scores`).
* Ground-truth label: collided if the path comes within ``COLLISION_RADIUS`` (0.2 m) of any
  neighbour's true position at the same step.
* Task 1: safest-path collision rate (SPCR) -- the lowest-score path of each scene (ties broken at
  random) collides in what share of scenes; also for a uniformly random path. The picks draw from
  generators of their own, not the paths' generators, so a score cannot change later paths.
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
from typing import TYPE_CHECKING

import numpy as np
import torch

from bitrap.atomic import write_text_atomic
from bitrap.data.batch import TrajWindows
from bitrap.kde import kernel_covariance

if TYPE_CHECKING:
    from bitrap.config import ModelConfig

SCORE_FLOOR = -20.0
COLLISION_RADIUS = 0.2  # metres
THRESHOLDS = np.linspace(6.0, -10.0, 161)  # gamma sweep for the drawn curves
MAP_CELLS = 64  # sample cells per axis of each cloud's bound map (which reaches half a box past each side)
# The bound maps are computed and stored in float32; their relative rounding error (~1e-6) is far
# below this slack added to every bound, so a bound never falls below the exact value.
BOUND_SLACK = 1e-4
PATHS_PER_CHUNK = 500  # Bezier curves evaluated densely at a time
ROBOTS_PER_CALL = 16  # robots of one frame whose paths are scored in one batch (memory ~ 16 x 500 x pairs)
TOP_PER_ROUND = 4  # candidates per path evaluated per round of the final best-first search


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
    alone would, and the result is their concatenation: (R * n_paths, steps, 2). With B robots,
    start and goal (B, 2), the result is (B, R * n_paths, steps, 2), what B calls robot after robot
    with the same generators give.
    """
    if control not in CONTROL_READINGS:
        raise ValueError(f"control={control!r}: expected one of {CONTROL_READINGS}")
    rngs = [rng] if isinstance(rng, np.random.Generator) else list(rng)
    one = np.ndim(start) == 1
    start, goal = np.atleast_2d(np.asarray(start, float)), np.atleast_2d(np.asarray(goal, float))
    robots, per_robot = len(start), len(rngs) * n_paths
    # The draws, in the order of a path-by-path loop: path i takes 2 numbers per control point
    # (1 control point for even i, 2 for odd i), then 2 x (steps - 1) jitters. One call per
    # generator draws them all (robot after robot), so the paths are those of drawing path by path.
    n_ctrl_one = np.where(np.arange(n_paths) % 2 == 0, 1, 2)
    per_path_one = 2 * n_ctrl_one + 2 * (steps - 1)
    draws = np.stack([g.random(robots * int(per_path_one.sum())).reshape(robots, -1) for g in rngs], 1)
    u = draws.reshape(-1)  # robot-major, then generator, then path
    n_ctrl = np.tile(n_ctrl_one, robots * len(rngs))
    per_path = 2 * n_ctrl + 2 * (steps - 1)
    n = len(n_ctrl)
    offset = np.concatenate([[0], np.cumsum(per_path)[:-1]])
    c1, c2 = u[offset[:, None] + [0, 1]], u[offset[:, None] + np.minimum([2, 3], per_path[:, None] - 1)]
    s0, g0 = np.repeat(start, per_robot, 0), np.repeat(goal, per_robot, 0)  # (n, 2) each path's ends
    d = g0 - s0
    length = np.maximum(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]), 1e-6)[:, None]
    along = d / length
    if control == "box":
        lo, hi = np.minimum(s0, g0), np.maximum(s0, g0)
        c1, c2 = lo + (hi - lo) * c1, lo + (hi - lo) * c2
    else:
        across = np.stack([-along[:, 1], along[:, 0]], 1)
        spread = np.maximum(0.6 * length, 0.5)
        c1 = s0 + c1[:, :1] * d + (-spread + 2 * spread * c1[:, 1:]) * across
        c2 = s0 + c2[:, :1] * d + (-spread + 2 * spread * c2[:, 1:]) * across
    jitter_u = u[(offset + 2 * n_ctrl)[:, None] + np.arange(2 * (steps - 1))].reshape(n, steps - 1, 2)
    # Cubic curves take their two control points in order along the start-goal line (stable).
    swap = (n_ctrl == 2) & (((c2 - s0) * along).sum(1) < ((c1 - s0) * along).sum(1))
    c1, c2 = np.where(swap[:, None], c2, c1), np.where(swap[:, None], c1, c2)
    wp, arc_len = np.empty((n, steps, 2)), np.empty(n)
    for a in range(0, n, PATHS_PER_CHUNK):  # the dense curves chunk by chunk, so that they stay in cache
        sl = slice(a, a + PATHS_PER_CHUNK)
        wp[sl], arc_len[sl] = _equal_arc_points(s0[sl], c1[sl], c2[sl], g0[sl], n_ctrl[sl] == 1, steps)
    wp[:, :-1] += (-jitter + 2 * jitter * jitter_u) * (arc_len / steps)[:, None, None]
    wp = wp.reshape(robots, per_robot, steps, 2)
    return wp[0] if one else wp


_T = np.linspace(0.0, 1.0, 200)  # curve parameters at which arc length is measured
_Q = ((1 - _T) ** 2, 2 * _T * (1 - _T), _T**2)  # quadratic Bernstein polynomials
_C = ((1 - _T) ** 3, 3 * _T * (1 - _T) ** 2, 3 * _T**2 * (1 - _T), _T**3)  # cubic


def _equal_arc_points(start: np.ndarray, c1: np.ndarray, c2: np.ndarray, goal: np.ndarray, quad: np.ndarray,
                      steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc length 1/steps .. 1 of quadratic (start, c1, goal; where ``quad``) or cubic
    (start, c1, c2, goal) Bezier curves, all (m, 2): (m, steps, 2), and the curves' lengths (m,).
    Arc length is measured along 200 points per curve; each kind from its own Bernstein polynomials."""
    m = len(start)
    curve = np.empty((m, 2, _T.size))  # x and y rows, contiguous along the curve
    curve[quad] = _Q[0] * start[quad][..., None] + _Q[1] * c1[quad][..., None] + _Q[2] * goal[quad][..., None]
    cub = ~quad
    curve[cub] = (_C[0] * start[cub][..., None] + _C[1] * c1[cub][..., None] + _C[2] * c2[cub][..., None]
                  + _C[3] * goal[cub][..., None])
    seg = np.diff(curve, axis=2)
    arc = np.zeros((m, _T.size))
    np.cumsum(np.sqrt(seg[:, 0] * seg[:, 0] + seg[:, 1] * seg[:, 1]), axis=1, out=arc[:, 1:])
    targets = arc[:, -1:] * np.arange(1, steps + 1) / steps  # (m, steps)
    return _interp_rows(targets, arc, curve), arc[:, -1]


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
    return np.sqrt(closest_approach(paths, neighbour_gt).min(1)) < radius


def closest_approach(paths: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Squared distance of each path to each track at its closest time-aligned step:
    paths (P, T, 2), gt (J, T, 2) -> (P, J)."""
    out = np.full((len(paths), len(gt)), np.inf)
    for t in range(paths.shape[1]):  # step by step: (P, J) temporaries stay in cache
        dx = paths[:, t, 0, None] - gt[None, :, t, 0]
        dy = paths[:, t, 1, None] - gt[None, :, t, 1]
        np.minimum(out, dx * dx + dy * dy, out=out)
    return out


class Clouds:
    """KDEs of predicted samples, prepared once and scored against any way-points.

    samples (J, K, T, 2) of J windows. ``per-step``: one KDE per (window, step), scored at the
    time-aligned way-points; ``pooled``: one KDE per window over 2000 of its K x T samples,
    scored at every way-point. The kernels (Scott bandwidth, full covariance), their Cholesky
    factors, whitened samples, bounding boxes and bound maps are computed here, so a window shared
    by many scenes (every robot of a frame is its neighbours' neighbour) is prepared once.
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
        self.map_count, self.map_size = self._grid(MAP_CELLS)
        self.bound_map = self._bound_map()

    def _grid(self, cells: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample counts on a cells x cells grid over each whitened box: (G, cells, cells), and the
        cells' sizes (G, 2); cell (a, b) starts at lo + (a, b) * size."""
        g, n = self.white.shape[:2]
        size = ((self.hi - self.lo) / cells).clamp(min=1e-12)
        ij = ((self.white - self.lo[:, None]) / size[:, None]).floor().clamp(0, cells - 1).long()  # (G, n, 2)
        flat = (torch.arange(g)[:, None] * cells + ij[..., 0]) * cells + ij[..., 1]
        count = torch.bincount(flat.reshape(-1), minlength=g * cells * cells).view(g, cells, cells).float()
        return count, size

    def _bound_map(self) -> torch.Tensor:
        """Upper bounds on each cloud's KDE density over the cells of a lattice around it: (G, 2c, 2c),
        float32, as density times exp(BOUND_SLACK) (logs are taken of the few looked up).

        The lattice has the sample grid's cells (c = MAP_CELLS per axis over the whitened box) and
        reaches c / 2 cells past each side. A query cell's bound counts every sample of a grid cell
        as if it sat at the cell's nearest point to the query cell; the gap splits into an x and a
        y part, so the map is a product of three matrices per cloud. Terms that underflow float32
        are below exp(-87), so a bound they could change is below SCORE_FLOOR anyway.
        """
        cells, count, size = MAP_CELLS, self.map_count, self.map_size
        offset = torch.arange(2 * cells) - cells // 2  # query cells, in cells from the box's low corner
        gap = ((offset[:, None] - torch.arange(cells)[None]).abs() - 1).clamp(min=0)  # (2c, c), in cells
        steps = torch.arange(int(gap.max()) + 1, dtype=torch.float64)
        kernel = (-0.5 * (steps[None, None] * size[:, :, None]).square()).float().exp_()  # (G, 2, gaps)
        ex, ey = kernel[:, 0, gap], kernel[:, 1, gap]  # (G, 2c, c)
        scale = (self.log_norm - math.log(self.n) + BOUND_SLACK).exp().float()
        return (ex @ count @ ey.transpose(1, 2)).mul_(scale[:, None, None])  # (G, 2c, 2c)

    def _candidates(self, cloud: torch.Tensor, at: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Whitened points (..., 2) and their map bounds (...) for clouds (...) at points at (..., 2)."""
        white_x, white_y, bound = self._kernels["bounds"](self.chol[:, 0, 0], self.chol[:, 1, 0], self.chol[:, 1, 1],
                                                         self.lo, self.map_size, self.bound_map, cloud, at)
        return torch.stack([white_x, white_y], -1), bound

    def scores(self, paths: np.ndarray, windows: np.ndarray | None = None) -> np.ndarray:
        """Collision score of each path: max clipped log-density over its way-points and ``windows``.

        paths (P, T, 2); windows: indices of the windows to score against (default all) -> (P,).
        """
        use = torch.ones(1, self.windows, dtype=torch.bool)
        if windows is not None:
            use[:] = False
            use[0, torch.as_tensor(np.asarray(windows), dtype=torch.long)] = True
        return self._scores(torch.as_tensor(paths, dtype=torch.float64)[None], use)[0].numpy()

    def scores_without(self, paths: np.ndarray, robots: np.ndarray) -> np.ndarray:
        """Scores of B robots' paths at once, each against every window but its own.

        paths (B, P, T, 2); robots (B,) window index of each robot -> (B, P).
        """
        use = torch.ones(len(robots), self.windows, dtype=torch.bool)
        use[torch.arange(len(robots)), torch.as_tensor(np.asarray(robots), dtype=torch.long)] = False
        return self._scores(torch.as_tensor(paths, dtype=torch.float64), use).numpy()

    def _scores(self, pts: torch.Tensor, use: torch.Tensor) -> torch.Tensor:
        """pts (B, P, T, 2), use (B, J) windows each batch row is scored against -> (B, P).

        Exact, without evaluating every KDE at every way-point (branch and bound):
        1. a way-point that all of a row's paths share (the goal) is scored once, and its value is
           the first lower bound of all of them;
        2. (window, step) pairs whose samples lie too far from all the row's way-points at that
           step to reach that bound are dropped: the Mahalanobis distance is at least the
           Euclidean one over the kernel's largest standard deviation, and the Euclidean one at
           least the gap between the cloud's box and the box of the way-points;
        3. every remaining (path, window, step) candidate gets an upper bound from its cloud's
           bound map (:meth:`_bound_map`), and the candidates are evaluated exactly best first --
           each path's highest bound first, a few at a time -- until no bound exceeds the path's
           best value (or the floor).
        """
        b, p, t, _ = pts.shape
        best = torch.full((b, p), SCORE_FLOOR, dtype=torch.float64)
        if p == 0 or not use.any():
            return best
        # Candidate pairs (window j, step s): way-point s under the KDE of window j at step s
        # (per-step) or over all steps (pooled); window-major.
        pair_window = torch.arange(self.windows).repeat_interleave(t)
        pair_step = torch.arange(t).repeat(self.windows)
        pair_cloud = pair_window * self.steps + pair_step if self.kde == "per-step" else pair_window
        shared = (pts == pts[:, :1]).all(dim=3).all(dim=1)  # (B, T) way-points equal on all a row's paths
        valid = use[:, pair_window]  # (B, J x T)
        at_shared = valid & shared[:, pair_step]
        if at_shared.any():
            bi, ci = torch.nonzero(at_shared, as_tuple=True)
            cloud = pair_cloud[ci]
            ll = self._log_density(cloud, self._whiten(cloud, pts[bi, 0, pair_step[ci]]))
            best = best.scatter_reduce(0, bi[:, None].expand(-1, p), ll[:, None].expand(-1, p), reduce="amax")
        lo, hi = pts.amin(1)[:, pair_step], pts.amax(1)[:, pair_step]  # (B, J x T, 2) box of the way-points
        gap = (self.world_lo[pair_cloud] - hi).clamp(min=0) + (lo - self.world_hi[pair_cloud]).clamp(min=0)
        far = self.log_norm[pair_cloud] - 0.5 * gap.pow(2).sum(-1) / self.var_max[pair_cloud] + BOUND_SLACK
        keep = valid & ~shared[:, pair_step] & (far > best[:, :1])  # a row's paths share their best so far
        count = keep.sum(1)
        width = int(count.max())
        if width == 0:
            return best
        # Each row's kept pairs first, padded to the widest row (padding: bound -inf).
        order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)[:, :width]  # (B, C)
        pad = torch.arange(width)[None] >= count[:, None]
        cloud = pair_cloud[order][:, None].expand(b, p, width).reshape(b * p, width)  # (B x P, C)
        at = pts[torch.arange(b)[:, None, None], torch.arange(p)[None, :, None], pair_step[order][:, None]]
        white_at, bound = self._candidates(cloud, at.reshape(b * p, width, 2))  # bound: (B x P, C)
        bound.view(b, p, width).masked_fill_(pad[:, None], -math.inf)
        best = best.reshape(-1)
        self._evaluate_first(bound, best, cloud, white_at)  # each path's most promising candidate first
        # The candidates still above their path's best, each row sorted by bound (highest first),
        # are then evaluated column block by column block until no bound exceeds its path's best.
        alive = bound > best[:, None]
        depth = int(alive.sum(1).max())
        if depth:
            bound, col = bound.masked_fill_(~alive, -math.inf).topk(depth, dim=1)  # (B x P, D)
            cloud, white_at = cloud.gather(1, col), white_at.gather(1, col[..., None].expand(-1, -1, 2))
            for a in range(0, depth, TOP_PER_ROUND):
                pi, ci = torch.nonzero(bound[:, a:a + TOP_PER_ROUND] > best[:, None], as_tuple=True)
                if len(pi) == 0:
                    break
                ci += a
                best.scatter_reduce_(0, pi, self._log_density(cloud[pi, ci], white_at[pi, ci]), reduce="amax")
        return best.view(b, p)

    def _evaluate_first(self, bound: torch.Tensor, best: torch.Tensor, cloud: torch.Tensor,
                        white_at: torch.Tensor) -> None:
        """For each path (row) whose highest candidate bound is above its best value, evaluate that
        candidate; raise ``best`` and retire it (bound -inf), in place."""
        top_bound, top = bound.max(dim=1)  # (R,)
        pi = torch.nonzero(top_bound > best).flatten()
        if len(pi) == 0:
            return
        ci = top[pi]
        best.scatter_reduce_(0, pi, self._log_density(cloud[pi, ci], white_at[pi, ci]), reduce="amax")
        bound[pi, ci] = -math.inf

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

    One pass, without the usual log-sum-exp shift: the kernel covariance carries a 1e-12 ridge, so
    ``log_norm`` is at most ~26 and a log-density above SCORE_FLOOR needs a term above exp(-46),
    far from float64's underflow (exp(-708)); a sum that underflows to 0 gives -inf, clipped to the
    floor, which is right. Skipping the shift's extra pass over the samples makes the compiled
    kernel ~5x faster. Elementwise per point, not with torch.cdist, whose matrix-product path
    rounds a point differently depending on the batch.
    """
    dx = q[:, :1] - white_x[cloud]  # (R, n)
    dy = q[:, 1:] - white_y[cloud]
    return (-0.5 * (dx * dx + dy * dy)).exp().sum(1).log()


def whiten_and_bound(l00: torch.Tensor, l10: torch.Tensor, l11: torch.Tensor, lo: torch.Tensor, size: torch.Tensor,
                     bound_map: torch.Tensor, cloud: torch.Tensor, at: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Whiten points at (..., 2) by their clouds' (...) Cholesky factors (entries l00, l10, l11 (G,))
    and look their cells up in the bound maps (G, 2c, 2c) over boxes from lo (G, 2) in cells of
    size (G, 2) -> whitened x, y and log bound (...). Points beyond a map take its border cell:
    moving a point that lies outside the sample box towards it brings it nearer every sample."""
    side = bound_map.shape[-1]
    wx = at[..., 0] / l00[cloud]
    wy = (at[..., 1] - l10[cloud] * wx) / l11[cloud]
    ux = ((wx - lo[cloud, 0]) / size[cloud, 0]).floor().add(side // 4).clamp(0, side - 1).long()
    uy = ((wy - lo[cloud, 1]) / size[cloud, 1]).floor().add(side // 4).clamp(0, side - 1).long()
    return wx, wy, bound_map.view(-1)[(cloud * side + ux) * side + uy].double().log()


_COMPILED: dict[str, object] = {}


def _kernels(compiled: bool) -> dict:
    """The two hot kernels, eager or through torch.compile (built once per process)."""
    eager = {"exact": kernel_log_sum, "bounds": whiten_and_bound}
    if not compiled:
        return eager
    if not _COMPILED:
        kernels = {k: torch.compile(f, dynamic=True) for k, f in eager.items()}
        try:  # compile now, on small inputs, so that a missing C++ compiler shows here
            w, q = torch.zeros(2, 3, dtype=torch.float64), torch.zeros(3, 2, dtype=torch.float64)
            c = torch.tensor([0, 1, 1])
            kernels["exact"](w, w, c, q)
            one = torch.ones(2, dtype=torch.float64)
            kernels["bounds"](one, one - 1, one, q[:2], q[:2] + 1, torch.ones(2, 4, 4), c, q)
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
    # Scenes outer, repeats inner, one generator per repeat for the paths: each makes the same draws
    # in the same order as a repeat-by-repeat loop would, while the KDEs of a frame's windows are
    # built once for all its robots, whose paths (all repeats) are scored together. The picks
    # (ties, random path) draw from generators of their own, so that no score can change the paths.
    rngs = [np.random.default_rng(seed * 1000 + rep) for rep in range(repeats)]
    pick_rngs = [np.random.default_rng([seed, rep, 1]) for rep in range(repeats)]
    picked_safe, picked_random = np.zeros((repeats, len(scenes)), bool), np.zeros((repeats, len(scenes)), bool)
    all_scores, all_labels = [[] for _ in range(repeats)], [[] for _ in range(repeats)]
    groups = [np.union1d(sc.neighbours, [sc.robot]) for sc in scenes]
    for sc, group in zip(scenes, groups):
        if len(group) != len(sc.neighbours) + 1:
            raise ValueError(f"navsim scene of window {sc.robot}: the robot is among its own neighbours "
                             "or a neighbour is listed twice")
    members, clouds, i = None, None, 0
    bar = tqdm(total=len(scenes), desc="navsim", unit="scene", disable=not progress, leave=False)
    while i < len(scenes):
        end = i + 1  # the next scenes with the same windows (a frame's robots) go in one batch
        while end < len(scenes) and end - i < ROBOTS_PER_CALL and np.array_equal(groups[end], groups[i]):
            end += 1
        if members is None or not np.array_equal(groups[i], members):
            members, clouds = groups[i], Clouds(samples[groups[i]], kde, compiled)
        batch = scenes[i:end]
        robots = [sc.robot for sc in batch]
        paths = bezier_paths(windows.obs[robots, -1].astype(float), windows.fut[robots, -1].astype(float),
                             n_paths, rngs, windows.t_fut, control=control)  # (B, R x P, T, 2)
        own = np.searchsorted(members, robots)
        batch_scores = clouds.scores_without(paths, own)
        near = closest_approach(paths.reshape(-1, *paths.shape[2:]), windows.fut[members]).reshape(*paths.shape[:2], -1)
        near[np.arange(len(batch)), :, own] = np.inf  # (B, R x P, J): a robot is not its own neighbour
        for k in range(len(batch)):
            scores = batch_scores[k].reshape(repeats, n_paths)
            labels = (np.sqrt(near[k].min(1)) < COLLISION_RADIUS).reshape(repeats, n_paths)
            for rep, rng in enumerate(pick_rngs):
                lowest = np.flatnonzero(scores[rep] == scores[rep].min())
                picked_safe[rep, i + k] = labels[rep, rng.choice(lowest)]
                picked_random[rep, i + k] = labels[rep, rng.integers(n_paths)]
                all_scores[rep].append(scores[rep])
                all_labels[rep].append(labels[rep])
        bar.update(len(batch))
        i = end
    bar.close()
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
    write_text_atomic(out / "navsim.json", json.dumps(result, indent=2))
    return result


# -- results table --------------------------------------------------------------------------------
def model_label(m: ModelConfig) -> str:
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
    write_text_atomic(path, text)
