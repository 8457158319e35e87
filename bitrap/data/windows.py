"""Cut agent tracks into fixed prediction windows (shared by every bird's-eye source)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bitrap.data.batch import TrajWindows
from bitrap.data.features import PROTOCOLS, backward_derivatives, track_gradient_derivatives


@dataclass
class Track:
    """One agent's contiguous track: frames step by a constant ``frame_step``."""

    file: str
    agent_id: int
    frames: np.ndarray  # (L,) int64; frame ids as written in the file
    positions: np.ndarray  # (L, 2) float64; world unit


def split_contiguous(file: str, agent_id: int, frames: np.ndarray, positions: np.ndarray,
                     frame_step: int) -> list[Track]:
    """Split a track at frame holes (a step other than ``frame_step``) into contiguous tracks."""
    order = np.argsort(frames, kind="stable")
    frames, positions = frames[order], positions[order]
    cuts = np.flatnonzero(np.diff(frames) != frame_step) + 1
    return [Track(file, agent_id, f, p) for f, p in zip(np.split(frames, cuts), np.split(positions, cuts))]


def make_windows(tracks: list[Track], dt: float, protocol: str = "honest", t_obs: int = 8, t_fut: int = 12,
                 min_history: int | None = None, meta: dict | None = None) -> TrajWindows:
    """Every window (stride one step) with ``min_history``..``t_obs`` observed and ``t_fut`` future steps.

    ``min_history`` defaults to ``t_obs`` (full histories only). Shorter histories are left-padded.
    ``protocol`` picks the derivative rule (see :mod:`bitrap.data.features`).
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"data.protocol={protocol!r}: expected one of {PROTOCOLS}")
    min_history = t_obs if min_history is None else min_history
    if not 1 <= min_history <= t_obs:
        raise ValueError(f"min_history={min_history}: expected 1..{t_obs}")
    obs, fut, feat, obs_len, files, ids, frames = [], [], [], [], [], [], []
    for tr in tracks:
        length = len(tr.frames)
        last = np.arange(min_history - 1, length - t_fut)  # index of the last observed step
        if len(last) == 0:
            continue
        pos = tr.positions
        if protocol == "legacy":
            deriv = track_gradient_derivatives(pos, dt)  # reads the whole track, future included
        # Gather (n, t_obs) indices, clamped at the track start; steps before it are padding.
        idx = last[:, None] + np.arange(-t_obs + 1, 1)[None, :]
        hist = np.minimum(last + 1, t_obs)
        o = pos[np.maximum(idx, 0)]
        first_valid = t_obs - hist
        pad = np.arange(t_obs)[None, :] < first_valid[:, None]
        o = np.where(pad[..., None], o[np.arange(len(last)), first_valid][:, None], o)
        if protocol == "legacy":
            d = deriv[np.maximum(idx, 0)] * (~pad)[..., None]
        else:
            d = backward_derivatives(o, hist, dt)
        obs.append(o)
        feat.append(np.concatenate([o * (~pad)[..., None], d], -1))
        fut.append(pos[last[:, None] + np.arange(1, t_fut + 1)[None, :]])
        obs_len.append(hist)
        files.append(np.full(len(last), tr.file, dtype=object))
        ids.append(np.full(len(last), tr.agent_id))
        frames.append(tr.frames[last])
    if not obs:
        empty = np.zeros((0, t_obs, 2), np.float32)
        return TrajWindows(empty, np.zeros((0, t_fut, 2), np.float32), np.zeros((0, t_obs, 6), np.float32),
                           np.zeros(0, np.int64), np.zeros(0, dtype=str), np.zeros(0, np.int64),
                           np.zeros(0, np.int64), dt, meta or {})
    return TrajWindows(
        obs=np.concatenate(obs).astype(np.float32), fut=np.concatenate(fut).astype(np.float32),
        feat=np.concatenate(feat).astype(np.float32), obs_len=np.concatenate(obs_len).astype(np.int64),
        file=np.concatenate(files).astype(str), agent_id=np.concatenate(ids).astype(np.int64),
        frame=np.concatenate(frames).astype(np.int64), dt=dt, meta=dict(meta or {}),
    )


def concat_windows(parts: list[TrajWindows]) -> TrajWindows:
    """Concatenate windows of several sources (same dt and window sizes)."""
    if not parts:
        raise ValueError("nothing to concatenate")
    dts = {p.dt for p in parts}
    if len(dts) != 1:
        raise ValueError(f"cannot mix time steps {sorted(dts)}")
    cat = {k: np.concatenate([getattr(p, k) for p in parts])
           for k in ("obs", "fut", "feat", "obs_len", "file", "agent_id", "frame")}
    origins = [p.scene_origin for p in parts]
    scene_origin = None if any(o is None for o in origins) else np.concatenate(origins)
    return TrajWindows(**cat, dt=parts[0].dt, meta=dict(parts[0].meta), scene_origin=scene_origin)
