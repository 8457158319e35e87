"""Use a trained model outside the benchmark: ``Predictor`` for batches of tracks, and
``OnlinePredictor`` for detections arriving frame by frame.

    p = Predictor.load("eth-ucy-np")                     # shipped model, run directory or .safetensors
    out = p.predict(tracks, samples=20, seed=0)           # tracks: (N, T, 2) array at the model's dt,
                                                          # or a frame/agent/x/y table + fps
    out.futures  # (N, K, T_fut, 2) world frame, the caller's units; out.agent_ids in the same order

Inputs go through the same feature code as training (honest protocol: backward differences of
the observed steps), so a prediction equals ``bitrap eval``'s for the same checkpoint and seed.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from bitrap.atomic import atomic_path
from bitrap.checkpoint import load_model
from bitrap.config import Config
from bitrap.data.batch import TrajWindows
from bitrap.data.features import backward_derivatives
from bitrap.device import Compiled, resolve_device
from bitrap.evaluate import sample_futures
from bitrap.models import BiTraPGMM

if TYPE_CHECKING:
    import pandas as pd

    from bitrap.models.bitrap import BiTraP
    from bitrap.models.lstm import LSTMEncoderDecoder

    Tracks = np.ndarray | pd.DataFrame | str | os.PathLike

log = logging.getLogger("bitrap.predictor")

PIXEL_SPEED = 20.0  # m/s: median speeds above this suggest pixel coordinates fed to a metre model


@dataclass
class PredictionResult:
    """Sampled futures for the agents that could be predicted, in the caller's world frame."""

    agent_ids: list  # (N,) in the order of the arrays below
    futures: np.ndarray  # (N, K, T_fut, 2) positions; K = 1 for deterministic models
    goals: np.ndarray  # (N, K, 2) end points of the sampled futures
    dt: float  # seconds between future steps
    skipped: dict = field(default_factory=dict)  # agent id -> reason it was not predicted
    mixture: dict | None = None  # GMM only: weights (N, C), goal_mean (N, C, 2), goal_cov (N, C, 1, 2, 2)


class Predictor:
    """A trained model with its protocol, ready to predict from observed tracks."""

    def __init__(self, model: BiTraP | BiTraPGMM | LSTMEncoderDecoder, cfg: Config, dt: float, device: str = "cpu",
                 precision: str | None = None, compile: bool = False):
        """Wrap a model in eval mode with its run config and step ``dt`` (s); :meth:`load` builds one
        from a checkpoint. ``precision`` and ``compile`` as in :meth:`load`."""
        self.model, self.cfg, self.dt = model, cfg, dt
        self.device = resolve_device(device)
        self.model.to(self.device).eval()
        # torch.compile fuses each GRU step's gate arithmetic: it helps the narrow-decoder models
        # most, and hardly the paper-width ones (docs/benchmarks-amd-epyc.md). The first call
        # compiles (tens of seconds); the graph is dynamic, so other agent and sample counts reuse it.
        self.sampler = Compiled(self.model, dynamic=True, what="Predictor") if compile else self.model
        if precision is not None:
            if precision not in ("fp32", "bf16"):
                raise ValueError(f"precision={precision!r}: expected fp32 or bf16")
            cfg.run.precision = precision

    @classmethod
    def load(cls, source: str | os.PathLike, device: str = "cpu", checkpoint: str = "best",
             precision: str | None = None, compile: bool = False) -> Predictor:
        """From a shipped model's name (``eth-ucy-np``, ``eth-ucy-gmm``, ``eth-ucy-np-small``), a run
        directory or a ``.safetensors`` checkpoint (with its ``.json`` sidecar). ``precision`` (fp32 | bf16)
        overrides the run's for sampling; bf16 is ~2x faster for large batches (1 x 2000 samples,
        50-agent updates) on CPUs with bf16 matrix units, and no faster for single small calls
        (docs/benchmarks.md). ``compile=True`` samples through ``torch.compile`` (same draws; falls
        back to eager code, with a warning, where no compiler works)."""
        model, cfg, meta = load_model(source, checkpoint)
        if cfg.data.source in ("jaad", "pie"):
            raise ValueError(f"{source}: a first-person box model (data.source={cfg.data.source!r}); Predictor "
                             "takes bird's-eye models of x, y positions in metres")
        if cfg.data.protocol != "honest":
            log.warning("%s was trained with data.protocol=%r, whose inputs read future positions; its "
                        "predictions from observed tracks alone are not what it was trained for",
                        source, cfg.data.protocol)
        return cls(model, cfg, float(meta.get("dt", 0.4)), device, precision, compile)

    @property
    def t_obs(self) -> int:
        """Observed steps the model takes."""
        return self.cfg.data.t_obs

    @property
    def min_history(self) -> int:
        """Fewest observed steps the model was trained with."""
        return self.cfg.data.min_history

    def predict(self, tracks: Tracks, samples: int = 20, seed: int | None = None, fps: float | None = None,
                max_gap: float | None = None) -> PredictionResult:
        """Predict every agent of ``tracks`` with enough history.

        ``tracks``: an array (N, T, 2) of positions at the model's dt (the last ``t_obs`` steps are
        used), or a long table (pandas DataFrame, or a CSV path) with columns ``frame, agent, x, y``
        and its frame rate ``fps``; such tracks are resampled to the model's dt by linear
        interpolation (a gap longer than ``max_gap`` seconds, default 2 dt, cannot be bridged).
        """
        if isinstance(tracks, (str, os.PathLike)) or _is_dataframe(tracks):
            if fps is None:
                raise ValueError("fps is required with a frame/agent/x/y table (frames per second of 'frame')")
            ids, hist, skipped = tracks_from_table(tracks, fps, self.dt, self.t_obs, self.min_history,
                                                   max_gap if max_gap is not None else 2 * self.dt)
        else:
            ids, hist, skipped = self._from_array(np.asarray(tracks, dtype=np.float64))
        _warn_units(hist, self.dt)
        if not ids:
            k = samples if self.model.stochastic else 1
            return PredictionResult([], np.zeros((0, k, self.cfg.data.t_fut, 2)), np.zeros((0, k, 2)), self.dt,
                                    skipped)
        windows = windows_from_histories(hist, self.dt, self.t_obs, self.cfg.data.t_fut)
        seed = int(np.random.default_rng().integers(2**31)) if seed is None else seed
        fut = sample_futures(self.sampler, windows, samples, seed, device=self.device,
                             precision=self.cfg.run.precision)
        mixture = None
        if isinstance(self.model, BiTraPGMM):
            b = windows.batch(np.arange(len(windows)), self.device)
            with torch.no_grad():
                m = self.model.mixture(b.x, b.obs_len)
            mixture = {"weights": m.log_pi.exp().cpu().numpy(),
                       "goal_mean": (m.goal_mu + b.last_pos[:, None]).cpu().numpy(),
                       "goal_cov": m.goal_cov.cpu().numpy()}
        return PredictionResult(ids, fut, fut[:, :, -1], self.dt, skipped, mixture)

    def _from_array(self, arr: np.ndarray) -> tuple[list, list[np.ndarray], dict]:
        if arr.ndim != 3 or arr.shape[-1] != 2:
            raise ValueError(f"tracks has shape {arr.shape}, expected (N, T, 2) positions")
        if not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise ValueError(f"tracks[{bad[0]}, {bad[1]}] is not finite")
        if arr.shape[1] < self.min_history:
            raise ValueError(f"tracks have {arr.shape[1]} steps; this model needs at least {self.min_history}")
        return list(range(len(arr))), [a[-self.t_obs:] for a in arr], {}


def _is_dataframe(x) -> bool:
    return type(x).__name__ == "DataFrame" and hasattr(x, "columns")


def tracks_from_table(table: pd.DataFrame | str | os.PathLike, fps: float, dt: float, t_obs: int, min_history: int,
                      max_gap: float) -> tuple[list, list[np.ndarray], dict]:
    """Per agent, the last observed steps resampled at ``dt``, ending at the agent's last detection.

    Returns (agent ids, histories of 1..t_obs positions, skipped {id: reason}).
    """
    import pandas as pd

    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r}: expected a positive frame rate (frames per second of 'frame')")
    name = str(table) if isinstance(table, (str, os.PathLike)) else "table"
    if isinstance(table, (str, os.PathLike)):
        path = Path(table)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such tracks file")
        try:
            table = pd.read_csv(path)
        except (ValueError, UnicodeDecodeError, pd.errors.ParserError) as e:
            raise ValueError(f"{path}: not a readable frame,agent,x,y CSV ({e})") from None
    missing = {"frame", "agent", "x", "y"} - set(table.columns)
    if missing:
        raise ValueError(f"{name}: missing column(s) {sorted(missing)}; expected frame, agent, x, y "
                         f"(got {list(table.columns)})")
    for col in ("frame", "x", "y"):
        values = pd.to_numeric(table[col], errors="coerce")
        bad = np.flatnonzero(~np.isfinite(values.to_numpy(dtype=float)))
        if len(bad):
            raise ValueError(f"{name}: row {bad[0] + 2}: column {col!r} is not a finite number "
                             f"({table[col].iloc[bad[0]]!r})")
    for agent, g in table.groupby("agent", sort=False):
        if np.any(np.diff(g["frame"].to_numpy(dtype=float)) <= 0):
            raise ValueError(f"{name}: agent {agent!r}: frames are not strictly increasing")
    rows = list(zip(table["frame"].to_numpy(dtype=float) / fps, table["agent"], table["x"].to_numpy(dtype=float),
                    table["y"].to_numpy(dtype=float)))
    return _histories_from_rows(rows, dt, t_obs, min_history, max_gap)


def windows_from_histories(hist: list[np.ndarray], dt: float, t_obs: int, t_fut: int) -> TrajWindows:
    """Histories of 1..t_obs positions -> left-padded windows with honest features (no future)."""
    n = len(hist)
    obs = np.zeros((n, t_obs, 2))
    obs_len = np.array([len(h) for h in hist], dtype=np.int64)
    for i, h in enumerate(hist):
        obs[i, t_obs - len(h):] = h
        obs[i, :t_obs - len(h)] = h[0]
    valid = (np.arange(t_obs)[None, :] >= (t_obs - obs_len)[:, None])[..., None]
    feat = np.concatenate([obs * valid, backward_derivatives(obs, obs_len, dt)], -1)
    return TrajWindows(obs=obs.astype(np.float32), fut=np.zeros((n, t_fut, 2), np.float32),
                       feat=feat.astype(np.float32), obs_len=obs_len, file=np.full(n, "live"),
                       agent_id=np.arange(n), frame=np.zeros(n, np.int64), dt=dt)


def _warn_units(hist: list[np.ndarray], dt: float) -> None:
    speeds = [np.linalg.norm(np.diff(h, axis=0), axis=1) / dt for h in hist if len(h) > 1]
    if speeds and np.median(np.concatenate(speeds)) > PIXEL_SPEED:
        log.warning("median speed %.0f units/s: these look like pixel coordinates, but the model "
                    "expects metres", float(np.median(np.concatenate(speeds))))


class OnlinePredictor:
    """Feed detections frame by frame; get predictions for every agent with enough history.

        online = OnlinePredictor(Predictor.load("runs/np_hotel"), samples=20, timeout=2.0)
        result = online.update(t, {7: (1.2, 3.4), 9: (0.5, -1.0)})   # t in seconds

    Each agent keeps its recent detections (enough to cover ``t_obs`` steps); detections are
    resampled to the model's dt by interpolation, ending at the agent's latest one. Agents not
    detected for ``timeout`` seconds are dropped.
    """

    def __init__(self, predictor: Predictor, samples: int = 20, timeout: float = 2.0, seed: int = 0,
                 max_gap: float | None = None):
        """``samples`` futures per agent and update; agents unseen for ``timeout`` s are dropped; the n-th
        update (from 1) samples with seed ``seed + n`` (reproducible runs); detections further apart than ``max_gap``
        s (default 2 dt) are not interpolated across."""
        self.predictor, self.samples, self.timeout, self.seed = predictor, samples, timeout, seed
        self.max_gap = max_gap if max_gap is not None else 2 * predictor.dt
        self._tracks: dict = {}  # agent id -> list of (time, x, y)
        self._calls = 0

    @property
    def agents(self) -> list:
        """Ids of the agents currently tracked."""
        return list(self._tracks)

    def update(self, frame_time: float, detections: dict) -> PredictionResult:
        """Add the detections {agent_id: (x, y)} seen at ``frame_time`` (s) and predict."""
        horizon = self.predictor.dt * self.predictor.t_obs + self.max_gap
        for agent, (x, y) in detections.items():
            if not (np.isfinite(x) and np.isfinite(y)):
                raise ValueError(f"agent {agent!r} at t={frame_time}: non-finite position ({x}, {y})")
            track = self._tracks.setdefault(agent, [])
            if track and frame_time <= track[-1][0]:
                raise ValueError(f"agent {agent!r}: time {frame_time} is not after its last detection "
                                 f"at {track[-1][0]}")
            track.append((frame_time, float(x), float(y)))
            while track and track[0][0] < frame_time - horizon:
                track.pop(0)
        for agent in [a for a, tr in self._tracks.items() if frame_time - tr[-1][0] > self.timeout]:
            del self._tracks[agent]
        p = self.predictor
        # Each agent's detections are kept in time order (checked above), so no sorting is needed.
        ids, hist, skipped = _histories_from_tracks({a: np.asarray(tr) for a, tr in self._tracks.items()},
                                                    p.dt, p.t_obs, p.min_history, self.max_gap)
        self._calls += 1
        if not ids:
            k = self.samples if p.model.stochastic else 1
            return PredictionResult([], np.zeros((0, k, p.cfg.data.t_fut, 2)), np.zeros((0, k, 2)), p.dt, skipped)
        windows = windows_from_histories(hist, p.dt, p.t_obs, p.cfg.data.t_fut)
        fut = sample_futures(p.model, windows, self.samples, self.seed + self._calls, device=p.device,
                             precision=p.cfg.run.precision)
        return PredictionResult(ids, fut, fut[:, :, -1], p.dt, skipped)


def _histories_from_rows(rows: list[tuple], dt: float, t_obs: int, min_history: int,
                         max_gap: float) -> tuple[list, list[np.ndarray], dict]:
    """(time seconds, agent, x, y) rows -> histories as :func:`tracks_from_table`, without pandas."""
    by_agent: dict = {}
    for t, a, x, y in rows:
        by_agent.setdefault(a, []).append((t, x, y))
    return _histories_from_tracks({a: np.array(sorted(pts)) for a, pts in by_agent.items()}, dt, t_obs,
                                  min_history, max_gap)


def _histories_from_tracks(tracks: dict, dt: float, t_obs: int, min_history: int,
                           max_gap: float) -> tuple[list, list[np.ndarray], dict]:
    """{agent: (n, 3) time-sorted rows of (time, x, y)} -> ids, histories resampled to dt, skipped."""
    ids, hist, skipped = [], [], {}
    for agent, arr in tracks.items():
        t, xy = arr[:, 0], arr[:, 1:]
        if len(t) > 1:
            gaps = np.flatnonzero(np.diff(t) > max_gap)
            if len(gaps):
                t, xy = t[gaps[-1] + 1:], xy[gaps[-1] + 1:]
        n = min(int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1, t_obs)
        if n < min_history:
            skipped[agent] = f"{n} step(s) of history; needs {min_history}"
            continue
        times = t[-1] - dt * np.arange(n - 1, -1, -1)
        hist.append(np.stack([np.interp(times, t, xy[:, 0]), np.interp(times, t, xy[:, 1])], -1))
        ids.append(agent)
    return ids, hist, skipped


def check_output_name(out: str | os.PathLike) -> Path:
    """``out`` as a Path if it names a .csv or .npz file, else ValueError."""
    out = Path(out)
    if out.suffix not in (".npz", ".csv"):
        raise ValueError(f"--out {out}: expected a .csv or .npz file name")
    return out


def write_predictions(result: PredictionResult, out: str | os.PathLike, tracks: str | os.PathLike | None = None,
                      fps: float | None = None, plot: str | os.PathLike | None = None) -> Path:
    """Save a result as long CSV (frame, agent, sample, x, y) or .npz; optionally plot it.

    Future frames continue each agent's last frame of ``tracks`` at the table's ``fps`` (CSV only).
    """
    import pandas as pd

    out = check_output_name(out)
    n, k, t, _ = result.futures.shape
    with atomic_path(out) as tmp:
        if out.suffix == ".npz":
            with open(tmp, "wb") as f:
                np.savez(f, futures=result.futures, goals=result.goals, agent_ids=np.asarray(result.agent_ids, str),
                         dt=result.dt)
        else:  # .csv
            last = {}
            if tracks is not None and fps is not None:
                table = pd.read_csv(tracks)
                last = table.groupby("agent")["frame"].max().to_dict()
            step = result.dt * fps if fps else 1.0
            agent = np.repeat(np.asarray(result.agent_ids, dtype=object), k * t)
            base = np.array([last.get(a, 0) for a in result.agent_ids], dtype=float)
            frame = (base[:, None, None] + step * np.arange(1, t + 1)[None, None, :]).repeat(k, 1).reshape(-1)
            sample = np.tile(np.repeat(np.arange(k), t), n)
            xy = result.futures.reshape(-1, 2)
            pd.DataFrame({"frame": np.round(frame, 6), "agent": agent, "sample": sample, "x": xy[:, 0],
                          "y": xy[:, 1]}).to_csv(tmp, index=False)
    if plot is not None and n:
        if tracks is None:
            raise ValueError("plotting needs the observed tracks (tracks=...)")
        from bitrap.plot import plot_samples

        table = pd.read_csv(tracks)
        show = np.arange(min(n, 6))
        past = np.stack([_last_points(table, result.agent_ids[i], 8) for i in show])
        plot_samples(past, None, result.futures[show], plot, f"{k} sampled futures per agent (dots: goals)",
                     [f"agent {result.agent_ids[i]}" for i in show])
    return out


def _last_points(table, agent, n: int) -> np.ndarray:
    g = table[table["agent"] == agent].sort_values("frame")
    xy = g[["x", "y"]].to_numpy(dtype=float)[-n:]
    return np.concatenate([np.repeat(xy[:1], n - len(xy), 0), xy]) if len(xy) < n else xy
