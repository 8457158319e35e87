"""Observed-step features: position, velocity, acceleration, and their normalisation.

Two protocols (config key ``data.protocol``), see ../shared/PROTOCOLS.md "Derivatives":

* ``honest`` (default): backward differences over the observed steps only. The feature at
  observed step t reads positions t-2..t and nothing later.
* ``legacy``: Trajectron++'s eccv2020 preprocessing: central differences (``np.gradient``) over the
  agent's *whole* track, so the last observed velocity reads the first future position and the
  last observed acceleration reads the first two. It leaks the future into the input and exists
  only to reproduce the published ETH-UCY numbers.
"""

from __future__ import annotations

import numpy as np

PROTOCOLS = ("honest", "legacy")

# Scales of the official ETH-UCY standardisation (PROTOCOLS.md "ETH-UCY"): position relative to
# the last observed one / 3, velocity / 2, acceleration / 1.
POSITION_SCALE = 3.0
VELOCITY_SCALE = 2.0
ACCELERATION_SCALE = 1.0


def backward_derivatives(obs: np.ndarray, obs_len: np.ndarray, dt: float) -> np.ndarray:
    """Velocity and acceleration by backward differences inside the observed window.

    obs: (N, T, 2) positions, left-padded; obs_len: (N,) valid steps. Returns (N, T, 4) = [v, a],
    zero at padded steps, v zero at the first valid step and a zero at the first two.
    Step t reads positions t-2..t only.
    """
    n, t, _ = obs.shape
    valid = np.arange(t)[None, :] >= (t - obs_len)[:, None]  # (N, T)
    vel = np.zeros_like(obs)
    vel[:, 1:] = (obs[:, 1:] - obs[:, :-1]) / dt
    vel[:, 1:] *= (valid[:, 1:] & valid[:, :-1])[..., None]
    acc = np.zeros_like(obs)
    acc[:, 1:] = (vel[:, 1:] - vel[:, :-1]) / dt
    has_two = np.zeros_like(valid)
    has_two[:, 2:] = valid[:, 2:] & valid[:, :-2]
    acc *= has_two[..., None]
    return np.concatenate([vel, acc], axis=-1) * valid[..., None]


def track_gradient_derivatives(track: np.ndarray, dt: float) -> np.ndarray:
    """Legacy: velocity = np.gradient(track)/dt over the whole track, acceleration = its gradient.

    track: (L, 2) positions of one agent. Returns (L, 4) = [v, a]. Reads future positions.
    """
    if len(track) < 2:
        return np.zeros((len(track), 4), dtype=track.dtype)
    vel = np.gradient(track, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    return np.concatenate([vel, acc], axis=-1)


def normalised_inputs(feat: np.ndarray, obs_len: np.ndarray) -> np.ndarray:
    """Model input from raw features: (N, T, 6) -> (N, T, 6) float32.

    Position relative to the last observed one / POSITION_SCALE, velocity / VELOCITY_SCALE,
    acceleration / ACCELERATION_SCALE; padded steps are zero.
    """
    n, t, _ = feat.shape
    valid = (np.arange(t)[None, :] >= (t - obs_len)[:, None])[..., None]
    pos = (feat[..., 0:2] - feat[:, -1:, 0:2]) / POSITION_SCALE
    out = np.concatenate([pos, feat[..., 2:4] / VELOCITY_SCALE, feat[..., 4:6] / ACCELERATION_SCALE], -1)
    return (out * valid).astype(np.float32)
