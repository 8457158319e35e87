"""A small deterministic crowd simulator: walkers at a four-way junction choosing an exit.

Each walker enters along one of the four arms, walks towards the centre at its own speed, and
at the junction turns left, goes straight or turns right (probabilities ``EXIT_PROBS``) along a
circular arc. Windows that end before the turn have genuinely multi-modal futures, so a model
that samples several goals should beat constant velocity by a wide margin. Output is the same
:class:`~bitrap.data.batch.TrajWindows` as ETH-UCY (metres, dt = 0.4 s).
"""

from __future__ import annotations

import numpy as np

from bitrap.data.batch import TrajWindows
from bitrap.data.windows import Track, make_windows

DT = 0.4
STEPS = 26  # samples per walker
EXIT_PROBS = (0.3, 0.4, 0.3)  # left, straight, right
TURN_RADIUS = 2.0  # metres
SPEED_MEAN, SPEED_STD = 1.3, 0.2  # m/s
_SPLIT_OFFSET = {"train": 0, "val": 1, "test": 2}


def simulate_tracks(n_agents: int, seed: int) -> list[Track]:
    """``n_agents`` walker tracks of ``STEPS`` positions each, deterministic given ``seed``."""
    rng = np.random.default_rng(seed)
    tracks = []
    sub = 8  # integrate at dt / sub for smooth arcs
    for i in range(n_agents):
        arm = rng.integers(4)
        heading = arm * np.pi / 2  # walking direction at entry
        turn = rng.choice([1, 0, -1], p=EXIT_PROBS)  # +1 left (counter-clockwise), -1 right
        speed = max(0.5, rng.normal(SPEED_MEAN, SPEED_STD))
        # Distance walked before the turn starts: places the decision anywhere in the window.
        to_turn = rng.uniform(4.0, 16.0)
        lateral = rng.normal(0.0, 0.3)
        direction = np.array([np.cos(heading), np.sin(heading)])
        normal = np.array([-direction[1], direction[0]])
        pos = -direction * (to_turn + 1.0) + normal * lateral
        walked, turned = 0.0, 0.0
        out = []
        for _ in range(STEPS):
            out.append(pos.copy())
            for _ in range(sub):
                v = speed * (1.0 + 0.05 * rng.standard_normal())
                step = v * DT / sub
                if walked >= to_turn and turn != 0 and turned < np.pi / 2:
                    dtheta = min(step / TURN_RADIUS, np.pi / 2 - turned)
                    heading += turn * dtheta
                    turned += dtheta
                pos = pos + step * np.array([np.cos(heading), np.sin(heading)])
                walked += step
        frames = np.arange(STEPS, dtype=np.int64) * 10
        tracks.append(Track("junction_sim", i, frames, np.array(out)))
    return tracks


def simulate_windows(split: str, n_agents: int = 600, seed: int = 0, protocol: str = "honest",
                     min_history: int | None = None, t_obs: int = 8, t_fut: int = 12) -> TrajWindows:
    """Windows of simulated walkers for ``split`` (train/val/test use disjoint random streams)."""
    if split not in _SPLIT_OFFSET:
        raise ValueError(f"split={split!r}: expected one of {tuple(_SPLIT_OFFSET)}")
    tracks = simulate_tracks(n_agents, seed * 10 + _SPLIT_OFFSET[split])
    w = make_windows(tracks, DT, protocol, t_obs, t_fut, min_history)
    w.meta = {"source": "simulator", "split": split, "n_agents": n_agents, "seed": seed, "protocol": protocol}
    return w
