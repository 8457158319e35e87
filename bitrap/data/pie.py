"""PIE pedestrian box tracks, read in place from the official annotation zip.

Layout (see the data folder's README): ``<root>/annotations.zip`` (the official file) or, when that is absent,
``<root>/annotations_partial.zip`` (9 of the 53 videos), each holding ``annotations/setNN/video_NNNN_annt.xml``
(CVAT XML) and possibly ``annotations/setNN/setNN_annotated_frames.csv``; ``<root>/annotations_attributes/
setNN/video_NNNN_attributes.xml`` exists for every video. Read with :mod:`zipfile`, nothing is unpacked.
Videos are named ``setNN/video_NNNN``.

Protocol (../shared/PROTOCOLS.md, "JAAD (and PIE, same interface)"): split by set (train set01/02/04,
val set05/06, test set03); every ``pedestrian`` track; boxes with ``outside="1"`` (object out of view) dropped;
occlusion from the per-box ``occlusion`` attribute (none -> 0, part -> 1, full -> 2), not from the
``occluded`` flag (they disagree on 82 boxes). Frame holes are kept and counted, as for JAAD.

Which videos a split should have: the union of the videos named by the zip's XML members, by its
``setNN_annotated_frames.csv`` files and by ``annotations_attributes/``. A listed video without an XML member is
**skipped and counted** (``meta["skipped"]["videos_without_annotations"]``) when the partial zip is used (expected:
it has only 9 videos); with the full ``annotations.zip`` it raises :class:`DataFormatError`.

Bad input: a missing root or zip -> FileNotFoundError naming the path; an unknown split -> ValueError listing
the allowed values; broken XML or a box lacking / with a non-numeric attribute or an unknown occlusion value ->
:class:`DataFormatError` naming the zip member. A box with x2 < x1 or y2 < y1 is skipped and counted
(``meta["skipped"]["bad_boxes"]``).
"""

from __future__ import annotations

import os
import re
import time
from collections import Counter
from pathlib import Path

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
from bitrap.data.jaad import check_root, open_zip, read_member

SPLIT_SETS = {"train": ("set01", "set02", "set04"), "val": ("set05", "set06"), "test": ("set03",)}
SPLITS = tuple(SPLIT_SETS)
FULL_ZIP = "annotations.zip"  # official aras62/PIE annotations
PARTIAL_ZIP = "annotations_partial.zip"  # the 9-video subset shipped in the shared data folder
ATTRIBUTES_DIR = "annotations_attributes"
LABELS = ("pedestrian",)
XML_MEMBER = re.compile(r"(?:^|/)(set\d\d)/(video_\d{4})_annt\.xml$")
CSV_MEMBER = re.compile(r"(?:^|/)(set\d\d)/set\d\d_annotated_frames\.csv$")
ATTRIBUTES_FILE = re.compile(r"^(video_\d{4})_attributes\.xml$")
SKIP_REASONS = {
    "videos_without_annotations": "videos of the split with no *_annt.xml in the (partial) zip",
    "outside_boxes": "boxes with outside=\"1\" (out of view), dropped by the protocol",
    "short_tracks": f"tracks with fewer than min_track boxes (default {MIN_TRACK})",
    "bad_boxes": "boxes with x2 < x1 or y2 < y1, skipped (the rest of the track is kept)",
    "empty_tracks": "pedestrian tracks without any <box>",
}


def annotation_zip(root: str | os.PathLike) -> tuple[Path, Path, bool]:
    """``(root, zip path, partial)``: ``annotations.zip`` if present, else ``annotations_partial.zip``."""
    root = Path(root).expanduser()
    if (root / FULL_ZIP).is_file():
        return (*check_root(root, FULL_ZIP, "PIE"), False)
    if not root.is_dir() or (root / PARTIAL_ZIP).is_file():
        return (*check_root(root, PARTIAL_ZIP, "PIE"), True)
    raise FileNotFoundError(f"{root}: neither {FULL_ZIP} nor {PARTIAL_ZIP} found")


def _read_pie(root: str | os.PathLike, split: str) -> tuple[list[BoxTrack], dict]:
    """Tracks of one split and the loader's counts (the non-window part of ``meta``)."""
    if split not in SPLIT_SETS:
        raise ValueError(f"PIE split={split!r}: expected one of {SPLITS}")
    sets = SPLIT_SETS[split]
    root, zpath, partial = annotation_zip(root)
    counts: Counter = Counter()
    tracks: list[BoxTrack] = []
    sizes: Counter = Counter()
    with open_zip(zpath) as zf:
        members: dict[str, str] = {}
        listed: set[str] = set()
        for name in zf.namelist():
            if m := XML_MEMBER.search(name):
                if m.group(1) in sets:
                    members[f"{m.group(1)}/{m.group(2)}"] = name
            elif (m := CSV_MEMBER.search(name)) and m.group(1) in sets:
                text = zf.read(name).decode("utf-8", errors="replace")
                listed |= {f"{m.group(1)}/{line.split(',')[0].strip()}" for line in text.splitlines()
                           if line.strip().startswith("video_")}
        for s in sets:
            folder = root / ATTRIBUTES_DIR / s
            if folder.is_dir():
                listed |= {f"{s}/{m.group(1)}" for p in folder.iterdir() if (m := ATTRIBUTES_FILE.match(p.name))}
        listed |= set(members)
        missing = sorted(listed - set(members))
        if missing and not partial:
            raise DataFormatError(f"{zpath}: no *_annt.xml member for {len(missing)} video(s) of split {split!r}, "
                                  f"e.g. {missing[0]} (expected annotations/{missing[0]}_annt.xml)")
        for video in sorted(members):
            member = members[video]
            got, size = read_cvat_tracks(read_member(zf, member, zpath), f"{zpath}:{member}", video, LABELS,
                                         drop_outside=True, counts=counts)
            if size is not None:
                sizes[f"{size[0]}x{size[1]}"] += 1
            tracks += got
    info = {
        "source": "pie", "root": str(root), "annotation_file": str(zpath), "partial": partial, "split": split,
        "sets": list(sets), "videos": len(listed), "videos_present": sorted(members),
        "videos_without_annotations": missing, "image_sizes": dict(sizes), "tracks_loaded": len(tracks),
        "boxes": counts["boxes"], "occlusion_counts": {k: counts[f"occlusion_{k}"] for k in OCCLUSION_CODES},
        "skipped": {"videos_without_annotations": len(missing), "outside_boxes": counts["outside_boxes"],
                    "bad_boxes": counts["bad_boxes"], "empty_tracks": counts["empty_tracks"]},
        "skip_reasons": dict(SKIP_REASONS),
    }
    return tracks, info


def load_pie_tracks(root: str | os.PathLike, split: str) -> list[BoxTrack]:
    """All pedestrian tracks (``outside`` boxes dropped) of the annotated videos of ``split``.

    ``root`` is the PIE folder (holding ``annotations.zip`` or ``annotations_partial.zip``). Tracks come in
    sorted video order, then XML order. See the module docstring for what is skipped or raises.
    """
    return _read_pie(root, split)[0]


def load_pie(root: str | os.PathLike, split: str, t_obs: int = T_OBS, t_fut: int = T_FUT, stride: int = STRIDE,
             min_track: int = MIN_TRACK) -> BoxWindows:
    """Prediction windows of one PIE split (official BiTraP protocol by default), boxes in pixels.

    ``meta`` keys: source, root, annotation_file, partial, split, sets, videos (listed for the split),
    videos_present, videos_without_annotations (names), image_sizes, tracks_loaded, boxes, occlusion_counts,
    skipped {videos_without_annotations, outside_boxes, bad_boxes, empty_tracks, short_tracks}, skip_reasons,
    load_seconds, and from :func:`make_box_windows`: tracks, tracks_kept, tracks_dropped_short,
    tracks_with_holes, kept_tracks_with_holes, windows, windows_spanning_holes, t_obs, t_fut, stride, min_track.
    """
    t0 = time.perf_counter()
    tracks, info = _read_pie(root, split)
    windows = make_box_windows(tracks, t_obs, t_fut, stride, min_track, fps=FPS)
    info["skipped"]["short_tracks"] = windows.meta["tracks_dropped_short"]
    windows.meta = {**info, **windows.meta, "load_seconds": round(time.perf_counter() - t0, 3)}
    return windows
