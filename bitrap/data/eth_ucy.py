"""ETH-UCY (Social-GAN / Trajectron++ raw split), leave-one-scene-out.

Layout (see the data folder's README): ``<root>/<scene>/{train,val,test}/*.txt``, rows
``frame ped x y`` separated by tabs or spaces, frame and ped possibly written as floats. Each
track is sampled every 10 frames = 0.4 s. Ped ids are unique inside one file only, so every
window carries its file name. Protocol facts: ../shared/PROTOCOLS.md "ETH-UCY".
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from bitrap.data.batch import TrajWindows
from bitrap.data.windows import Track, concat_windows, make_windows, split_contiguous

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
#: Pseudo-scene for deployment models: every recording's train part (``raw/train``) and val part
#: (``raw/val``), no held-out test scene.
ALL_SCENES = "all"
SPLITS = ("train", "val", "test")
DT = 0.4  # seconds per annotated step
FRAME_STEP = 10  # frame ids per annotated step
T_OBS, T_FUT = 8, 12


class DataFormatError(ValueError):
    """A data file that does not follow the expected layout; the message names file and line."""


def data_root(explicit: str | os.PathLike | None = None) -> Path:
    """The data root: ``explicit`` if given, else ``$BITRAP_DATA``. Raises if neither is set."""
    root = explicit or os.environ.get("BITRAP_DATA")
    if not root:
        raise FileNotFoundError("no data root: pass --data-root / data.root or set BITRAP_DATA")
    return Path(root).expanduser()


def read_track_file(path: Path, frame_step: int = FRAME_STEP, delimiter: str | None = None,
                    skip_header: bool = False) -> list[Track]:
    """Parse one ``frame agent x y`` file into contiguous tracks (split at frame holes).

    Raises :class:`DataFormatError` naming the file and line for a wrong column count, a
    non-numeric or non-finite cell, a non-integer frame or id, a duplicate (frame, agent) row, or
    an empty file.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise DataFormatError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise DataFormatError(f"{path}: not a UTF-8 text file (byte {e.start}: {e.reason})") from None
    rows, line_of = [], {}
    lines = text.splitlines()
    for lineno, line in enumerate(lines[1:] if skip_header else lines, start=2 if skip_header else 1):
        if not line.strip():
            continue
        cells = line.split(delimiter)
        if len(cells) != 4:
            raise DataFormatError(f"{path}:{lineno}: expected 4 numbers (frame, agent, x, y), got "
                                  f"{len(cells)}: {line.strip()[:80]!r}")
        try:
            values = [float(c) for c in cells]
        except ValueError:
            raise DataFormatError(f"{path}:{lineno}: non-numeric cell in {line.strip()[:80]!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise DataFormatError(f"{path}:{lineno}: NaN or infinite value in {line.strip()[:80]!r}")
        frame, agent, x, y = values
        if frame != int(frame) or agent != int(agent):
            raise DataFormatError(f"{path}:{lineno}: frame and agent id must be whole numbers, "
                                  f"got {cells[0]!r}, {cells[1]!r}")
        key = (int(frame), int(agent))
        if key in line_of:
            raise DataFormatError(f"{path}:{lineno}: duplicate row for frame {key[0]}, agent {key[1]} "
                                  f"(first at line {line_of[key]})")
        line_of[key] = lineno
        rows.append((key[0], key[1], x, y))
    if not rows:
        raise DataFormatError(f"{path}: empty file (no data rows)")
    arr = np.array(rows, dtype=np.float64)
    frames, agents = arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)
    tracks: list[Track] = []
    for agent in np.unique(agents):
        m = agents == agent
        tracks += split_contiguous(path.name, int(agent), frames[m], arr[m, 2:4], frame_step)
    return tracks


def split_files(root: Path, scene: str, split: str) -> list[Path]:
    """The text files of ``<root>/<scene>/<split>/``, sorted; clear errors for a bad scene or split."""
    if scene not in SCENES and scene != ALL_SCENES:
        raise ValueError(f"data.scene={scene!r}: expected one of {SCENES} or {ALL_SCENES!r}")
    if split not in SPLITS:
        raise ValueError(f"split={split!r}: expected one of {SPLITS}")
    if scene == ALL_SCENES:
        if split == "test":
            raise ValueError("data.scene='all' trains on every scene and has no held-out test split; "
                             "evaluate on --split val, or pick a scene for leave-one-out testing")
        folder = Path(root) / "raw" / split
    else:
        folder = Path(root) / scene / split
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: missing ETH-UCY folder (expected <root>/<scene>/{{train,val,test}}/; "
                                f"download with `bitrap data download eth-ucy --to DIR`)")
    files = sorted(folder.glob("*.txt"))
    if not files:
        raise FileNotFoundError(f"{folder}: no .txt files")
    return files


def load_eth_ucy(root: str | os.PathLike, scene: str, split: str, protocol: str = "honest",
                 min_history: int | None = None, t_obs: int = T_OBS, t_fut: int = T_FUT) -> TrajWindows:
    """All windows of one leave-one-out split of ETH-UCY.

    ``root`` is the folder holding the scene folders (``.../eth_ucy``). ``min_history`` (default
    ``t_obs``) allows partial histories; use it for training only.
    """
    files = split_files(Path(root), scene, split)
    parts = []
    for f in files:
        tracks = read_track_file(f)
        part = make_windows(tracks, DT, protocol, t_obs, t_fut, min_history)
        # The official preprocessing centres each file on the mean of all its rows (PROTOCOLS.md).
        mean = np.concatenate([t.positions for t in tracks]).mean(axis=0)
        part.scene_origin = np.broadcast_to(mean.astype(np.float32), (len(part), 2)).copy()
        parts.append(part)
    windows = concat_windows(parts)
    windows.meta = {"source": "eth_ucy", "scene": scene, "split": split, "protocol": protocol,
                    "min_history": min_history or t_obs, "files": [f.name for f in files],
                    "root": str(root)}
    return windows
