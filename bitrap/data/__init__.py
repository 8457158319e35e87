"""Data sources behind one sample type (:class:`TrajWindows`)."""

from __future__ import annotations

from bitrap.config import DataConfig
from bitrap.data.batch import TrajBatch, TrajWindows
from bitrap.data.boxes import BoxWindows


def load_split(cfg: DataConfig, split: str, seed: int = 0) -> TrajWindows | BoxWindows:
    """Windows of ``split`` for the source named by ``cfg.source``.

    Training windows may have partial histories (``cfg.min_history``); validation and test
    windows always have the full ``cfg.t_obs`` steps.
    """
    min_history = cfg.min_history if split == "train" else cfg.t_obs
    if cfg.source == "eth_ucy":
        from bitrap.data.eth_ucy import data_root, load_eth_ucy

        root = data_root(cfg.root)
        if (root / "eth_ucy").is_dir():
            root = root / "eth_ucy"
        return load_eth_ucy(root, cfg.scene, split, cfg.protocol, min_history, cfg.t_obs, cfg.t_fut)
    if cfg.source in ("jaad", "pie"):
        from bitrap.data.eth_ucy import data_root

        root = data_root(cfg.root)
        if (root / cfg.source).is_dir():
            root = root / cfg.source
        if cfg.source == "jaad":
            from bitrap.data.jaad import load_jaad as load
        else:
            from bitrap.data.pie import load_pie as load
        windows = load(root, split, t_obs=cfg.t_obs, t_fut=cfg.t_fut)
        windows.features = cfg.box_features
        return windows
    if cfg.source == "csv":
        from bitrap.data.csv_tracks import load_csv_split
        from bitrap.data.eth_ucy import data_root

        return load_csv_split(data_root(cfg.root), split, cfg.frame_step, cfg.dt, cfg.protocol, min_history,
                              cfg.t_obs, cfg.t_fut)
    if cfg.source == "simulator":
        from bitrap.data.simulator import simulate_windows

        return simulate_windows(split, cfg.sim_agents, seed, cfg.protocol, min_history, cfg.t_obs, cfg.t_fut)
    raise ValueError(f"data.source={cfg.source!r}: expected eth_ucy | simulator | jaad | pie | csv")


__all__ = ["BoxWindows", "TrajBatch", "TrajWindows", "load_split"]
