"""Your own tracks: a folder with ``train/``, ``val/`` and ``test/`` CSV files of ``frame,agent,x,y``.

Every file has that header line (extra or missing columns are an error naming the file), one row per
agent and frame, positions in metres. ``frame_step`` (frames per annotated step) and ``dt`` (seconds
per step) come from the config (``data.frame_step``, ``data.dt``). Validation, windows and features
are those of ETH-UCY (:func:`bitrap.data.eth_ucy.read_track_file`, :func:`bitrap.data.windows.make_windows`).
"""

from __future__ import annotations

from pathlib import Path

from bitrap.data.batch import TrajWindows
from bitrap.data.eth_ucy import DataFormatError, read_track_file
from bitrap.data.windows import concat_windows, make_windows

HEADER = ["frame", "agent", "x", "y"]
SPLITS = ("train", "val", "test")


def load_csv_split(root: str | Path, split: str, frame_step: int, dt: float, protocol: str = "honest",
                   min_history: int | None = None, t_obs: int = 8, t_fut: int = 12) -> TrajWindows:
    """Windows of ``<root>/<split>/*.csv``."""
    if split not in SPLITS:
        raise ValueError(f"split={split!r}: expected one of {SPLITS}")
    folder = Path(root) / split
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: missing folder (a csv data root holds train/, val/ and test/)")
    files = sorted(folder.glob("*.csv"))
    if not files:
        raise FileNotFoundError(f"{folder}: no .csv files")
    parts = []
    for f in files:
        try:
            with open(f, encoding="utf-8") as fh:
                header = [c.strip() for c in fh.readline().strip().split(",")]
        except UnicodeDecodeError as e:
            raise DataFormatError(f"{f}: not a UTF-8 text file (byte {e.start}: {e.reason})") from None
        if header != HEADER:
            raise DataFormatError(f"{f}:1: expected the header {','.join(HEADER)}, got {','.join(header)!r}")
        tracks = read_track_file(f, frame_step=frame_step, delimiter=",", skip_header=True)
        parts.append(make_windows(tracks, dt, protocol, t_obs, t_fut, min_history))
    windows = concat_windows(parts)
    windows.meta = {"source": "csv", "split": split, "protocol": protocol, "root": str(root),
                    "files": [f.name for f in files], "frame_step": frame_step, "dt": dt}
    return windows
