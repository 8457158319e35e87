"""JAAD 2.0 pedestrian box tracks, read in place from the official ``annotations.zip``.

Layout (see the data folder's README): ``<root>/annotations.zip`` holds one CVAT XML file per video,
``annotations/video_NNNN.xml``; ``<root>/split_ids/<split_name>/<split>.txt`` lists one video name per line.
The zip is read with :mod:`zipfile`, nothing is unpacked to disk.

Protocol (../shared/PROTOCOLS.md, "JAAD"): sample type ``all``, i.e. behaviour ``pedestrian`` tracks and
bystander ``ped`` tracks; ``people`` groups are dropped (label ``people``, or an id containing ``p``: the
official rule; in JAAD 2.0 both pick the same 83 tracks). Every box is kept (no occlusion or height filter,
``outside`` is always 0 in JAAD and kept). Occlusion comes from the per-box ``occlusion`` attribute:
none -> 0, part (> 25 %) -> 1, full (> 75 %) -> 2; the ``occluded`` flag is 1 exactly for part/full.
Tracks with frame holes are kept and concatenated, and counted in ``meta`` (``tracks_with_holes``,
``windows_spanning_holes``).

Bad input:
- a missing root, zip or split file -> FileNotFoundError naming the path; an unknown ``split`` or
  ``split_name`` -> ValueError listing the allowed values;
- broken XML, a broken zip, a box lacking an attribute or with a non-numeric one, an unknown occlusion value, a
  duplicate frame in a track, or a video listed in the split but absent from the zip -> :class:`DataFormatError`
  naming the zip member (or the video and the split file);
- a box with x2 < x1 or y2 < y1 is **skipped** and counted (``meta["skipped"]["bad_boxes"]``); the track keeps
  its other boxes (the skipped frame becomes a hole).
"""

from __future__ import annotations

import os
import time
import zipfile
import zlib
from collections import Counter
from pathlib import Path, PurePosixPath

from bitrap.data.boxes import (
    FPS,
    MIN_TRACK,
    OCCLUSION_CODES,
    STRIDE,
    T_FUT,
    T_OBS,
    BoxTrack,
    BoxWindows,
    make_box_windows,
    read_cvat_tracks,
)
from bitrap.data.eth_ucy import DataFormatError

SPLITS = ("train", "val", "test")
ANNOTATION_ZIP = "annotations.zip"
SPLIT_DIR = "split_ids"
LABELS = ("pedestrian", "ped")  # behaviour pedestrians and bystanders; "people" groups are dropped
GROUP_MARK = "p"  # official rule: a pedestrian id containing "p" is a group
SKIP_REASONS = {
    "people_tracks": "group tracks (label 'people' or id containing 'p'), dropped by the protocol",
    "short_tracks": f"tracks with fewer than min_track boxes (default {MIN_TRACK})",
    "bad_boxes": "boxes with x2 < x1 or y2 < y1, skipped (the rest of the track is kept)",
    "empty_tracks": "pedestrian/ped tracks without any <box>",
}


def check_root(root: str | os.PathLike, zip_name: str, data_set: str) -> tuple[Path, Path]:
    """``(root, root / zip_name)``; FileNotFoundError naming the path if either is missing."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(f"{data_set} data root {root} does not exist or is not a folder")
    path = root / zip_name
    if not path.is_file():
        hint = f" (did you mean {root / data_set.lower()}?)" if (root / data_set.lower() / zip_name).is_file() else ""
        raise FileNotFoundError(f"{path}: {data_set} annotation zip not found{hint}")
    return root, path


def open_zip(path: Path) -> zipfile.ZipFile:
    """Open ``path``; DataFormatError naming it if it is not a zip file."""
    try:
        return zipfile.ZipFile(path)
    except zipfile.BadZipFile as e:
        raise DataFormatError(f"{path}: not a readable zip file ({e})") from None


def read_member(zf: zipfile.ZipFile, member: str, zpath: Path) -> bytes:
    """The bytes of ``member``; DataFormatError naming the zip and the member if it is corrupt."""
    try:
        return zf.read(member)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as e:
        raise DataFormatError(f"{zpath}:{member}: corrupt zip member ({e})") from None


def split_videos(root: str | os.PathLike, split: str, split_name: str = "default") -> tuple[list[str], Path]:
    """The sorted video names of ``split`` in ``split_ids/<split_name>/``, and the list file read."""
    if split not in SPLITS:
        raise ValueError(f"JAAD split={split!r}: expected one of {SPLITS}")
    folder = Path(root) / SPLIT_DIR
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: JAAD split folder not found")
    names = sorted(p.name for p in folder.iterdir() if p.is_dir())
    if split_name not in names:
        raise ValueError(f"JAAD split_name={split_name!r}: expected one of {names} (folders of {folder})")
    path = folder / split_name / f"{split}.txt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: JAAD split list not found")
    videos = sorted({line.strip() for line in path.read_text().splitlines() if line.strip()})
    if not videos:
        raise DataFormatError(f"{path}: empty split list")
    return videos, path


def _read_jaad(root: str | os.PathLike, split: str, split_name: str) -> tuple[list[BoxTrack], dict]:
    """Tracks of one split and the loader's counts (the non-window part of ``meta``)."""
    root, zpath = check_root(root, ANNOTATION_ZIP, "JAAD")
    videos, list_file = split_videos(root, split, split_name)
    counts: Counter = Counter()
    tracks: list[BoxTrack] = []
    sizes: Counter = Counter()
    without_tracks = []
    people_ids = 0
    with open_zip(zpath) as zf:
        members = {PurePosixPath(n).stem: n for n in zf.namelist() if n.endswith(".xml")}
        for video in videos:
            member = members.get(video)
            if member is None:
                raise DataFormatError(f"{zpath}: video {video!r} is listed in {list_file} but the zip has no "
                                      f"member {video}.xml (expected annotations/{video}.xml)")
            got, size = read_cvat_tracks(read_member(zf, member, zpath), f"{zpath}:{member}", video, LABELS,
                                         drop_outside=False, counts=counts)
            groups = [t for t in got if GROUP_MARK in t.ped_id]
            people_ids += len(groups)
            got = [t for t in got if GROUP_MARK not in t.ped_id]
            if size is not None:
                sizes[f"{size[0]}x{size[1]}"] += 1
            if not got:
                without_tracks.append(video)
            tracks += got
    info = {
        "source": "jaad", "root": str(root), "annotation_file": str(zpath), "split": split,
        "split_name": split_name, "split_file": str(list_file), "videos": len(videos),
        "videos_without_tracks": without_tracks, "image_sizes": dict(sizes),
        "tracks_loaded": len(tracks),
        "tracks_by_label": {lab: counts[f"tracks_by_label_{lab}"] for lab in (*LABELS, "people")},
        "boxes": counts["boxes"], "boxes_outside_kept": counts["outside_boxes"],
        "occlusion_counts": {k: counts[f"occlusion_{k}"] for k in OCCLUSION_CODES},
        "skipped": {"people_tracks": counts["tracks_by_label_people"] + people_ids,
                    "bad_boxes": counts["bad_boxes"], "empty_tracks": counts["empty_tracks"]},
        "skip_reasons": dict(SKIP_REASONS),
    }
    return tracks, info


def load_jaad_tracks(root: str | os.PathLike, split: str, split_name: str = "default") -> list[BoxTrack]:
    """All ``pedestrian`` and ``ped`` tracks of the videos in ``split_ids/<split_name>/<split>.txt``.

    ``root`` is the JAAD folder (holding ``annotations.zip`` and ``split_ids/``). Tracks come in sorted video
    order, then XML order; every box is kept, see the module docstring for what is skipped or raises.
    """
    return _read_jaad(root, split, split_name)[0]


def load_jaad(root: str | os.PathLike, split: str, split_name: str = "default", t_obs: int = T_OBS,
              t_fut: int = T_FUT, stride: int = STRIDE, min_track: int = MIN_TRACK) -> BoxWindows:
    """Prediction windows of one JAAD split (official BiTraP protocol by default), boxes in pixels.

    ``meta`` keys: source, root, annotation_file, split, split_name, split_file, videos,
    videos_without_tracks, image_sizes, tracks_loaded, tracks_by_label, boxes, boxes_outside_kept,
    occlusion_counts, skipped {people_tracks, bad_boxes, empty_tracks, short_tracks}, skip_reasons, load_seconds,
    and from :func:`make_box_windows`: tracks, tracks_kept, tracks_dropped_short, tracks_with_holes,
    kept_tracks_with_holes, windows, windows_spanning_holes, t_obs, t_fut, stride, min_track.
    """
    t0 = time.perf_counter()
    tracks, info = _read_jaad(root, split, split_name)
    windows = make_box_windows(tracks, t_obs, t_fut, stride, min_track, fps=FPS)
    info["skipped"]["short_tracks"] = windows.meta["tracks_dropped_short"]
    windows.meta = {**info, **windows.meta, "load_seconds": round(time.perf_counter() - t0, 3)}
    return windows
