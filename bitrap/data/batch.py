"""The one sample type every data source produces, and its torch batch.

A source module (``eth_ucy``, ``simulator``, ...) turns raw files into :class:`TrajWindows`:
every prediction window of a split, as numpy arrays in world units. :meth:`TrajWindows.batch`
slices it into a :class:`TrajBatch` of model-ready tensors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from bitrap.data.features import normalised_inputs


class WindowsLike:
    """Shared by the window types: an ``obs`` (N, T_obs, ...) and ``fut`` (N, T_fut, ...) array."""

    obs: np.ndarray
    fut: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def t_obs(self) -> int:
        return self.obs.shape[1]

    @property
    def t_fut(self) -> int:
        return self.fut.shape[1]


def check_rows(windows: WindowsLike, names: tuple[str, ...]) -> None:
    """Every per-window field must have one row per observed window; else a ValueError naming it."""
    n = len(windows.obs)
    for name in names:
        if len(getattr(windows, name)) != n:
            raise ValueError(f"{type(windows).__name__}.{name} has {len(getattr(windows, name))} rows, obs has {n}")


@dataclass
class TrajWindows(WindowsLike):
    """All windows of one split (N windows).

    Positions are in the source's world frame and unit (metres for bird's-eye data). Padded
    (missing) history steps sit on the left; ``obs_len`` counts the valid ones.
    """

    obs: np.ndarray  # (N, T_obs, 2) float32; observed positions, padded steps repeat the first valid one
    fut: np.ndarray  # (N, T_fut, 2) float32; ground-truth future positions
    feat: np.ndarray  # (N, T_obs, 6) float32; position, velocity, acceleration (protocol-dependent), unscaled
    obs_len: np.ndarray  # (N,) int64; valid observed steps, 1..T_obs
    file: np.ndarray  # (N,) str; source file of the window
    agent_id: np.ndarray  # (N,) int64; agent id inside that file
    frame: np.ndarray  # (N,) int64; frame id of the last observed step, as written in the file
    dt: float  # seconds per step
    meta: dict = field(default_factory=dict)  # free-form provenance (protocol, data root, counts)
    # (N, 2) float32 or None; the mean position of the window's source file. The official code centres
    # every file on it and feeds the scene-frame positions to two places (model.recognition_frame,
    # model.goal_frame); None where the source does not define a scene frame.
    scene_origin: np.ndarray | None = None

    def __post_init__(self) -> None:
        check_rows(self, ("fut", "feat", "obs_len", "file", "agent_id", "frame")
                   + (("scene_origin",) if self.scene_origin is not None else ()))

    def subset(self, index: np.ndarray) -> TrajWindows:
        """The windows at ``index`` (an integer or boolean array), as a new TrajWindows."""
        return TrajWindows(
            obs=self.obs[index], fut=self.fut[index], feat=self.feat[index], obs_len=self.obs_len[index],
            file=self.file[index], agent_id=self.agent_id[index], frame=self.frame[index], dt=self.dt,
            meta=dict(self.meta), scene_origin=None if self.scene_origin is None else self.scene_origin[index],
        )

    def full_history(self) -> TrajWindows:
        """Only the windows whose whole observation window is valid."""
        return self.subset(self.obs_len == self.t_obs)

    @staticmethod
    def to_world(positions: np.ndarray) -> np.ndarray:
        """Model-unit positions -> world frame (identity: bird's-eye models work in metres)."""
        return positions

    def batch(self, index: np.ndarray | slice, device: torch.device | str = "cpu") -> TrajBatch:
        """Model-ready tensors for the windows at ``index``."""
        feat, obs_len = self.feat[index], self.obs_len[index]
        last = self.obs[index][:, -1]
        return TrajBatch(
            x=torch.from_numpy(normalised_inputs(feat, obs_len)).to(device),
            y=torch.from_numpy(self.fut[index] - last[:, None]).to(device),
            obs_len=torch.from_numpy(obs_len).to(device),
            last_pos=torch.from_numpy(last).to(device),
            dt=self.dt,
            scene_pos=None if self.scene_origin is None
            else torch.from_numpy(last - self.scene_origin[index]).to(device),
        )


@dataclass
class TrajBatch:
    """A batch of B windows as model inputs and targets."""

    x: Tensor  # (B, T_obs, 6) float32; normalised inputs (see features.normalised_inputs), zero where padded
    y: Tensor  # (B, T_fut, 2) float32; future positions relative to the last observed one, world unit
    obs_len: Tensor  # (B,) int64; valid observed steps (left-padded)
    last_pos: Tensor  # (B, 2) float32; last observed position, world unit
    dt: float  # seconds per step
    # (B, 2) float32 or None; last observed position in the scene frame (relative to its file's mean
    # position, rotated with the batch), for the official-frame options; None where unknown
    scene_pos: Tensor | None = None

    def to(self, device: torch.device | str) -> TrajBatch:
        """The same batch with every tensor on ``device``."""
        return TrajBatch(self.x.to(device), self.y.to(device), self.obs_len.to(device),
                         self.last_pos.to(device), self.dt,
                         None if self.scene_pos is None else self.scene_pos.to(device))

    def __len__(self) -> int:
        return self.x.shape[0]

    def rotated(self, angle: Tensor) -> TrajBatch:
        """The batch rotated about each window's last observed position by ``angle`` (B,) radians.

        Inputs are relative to the last observed position (or are derivatives), so rotating every
        2-d block of ``x`` and ``y`` is the same as rotating the scene. ``scene_pos`` turns about the
        scene origin, as the official code rotates whole scenes.
        """
        c, s = torch.cos(angle), torch.sin(angle)
        rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (B, 2, 2)
        b, t, d = self.x.shape
        x = torch.einsum("bij,btkj->btki", rot, self.x.view(b, t, d // 2, 2)).reshape(b, t, d)
        y = torch.einsum("bij,btj->bti", rot, self.y)
        scene_pos = None if self.scene_pos is None else torch.einsum("bij,bj->bi", rot, self.scene_pos)
        return TrajBatch(x, y, self.obs_len, self.last_pos, self.dt, scene_pos)
