"""First-person-view box tracks (JAAD, PIE) and their prediction windows.

A loader (:mod:`bitrap.data.jaad`, :mod:`bitrap.data.pie`) turns the official CVAT XML annotations into
:class:`BoxTrack` objects, one per pedestrian; :func:`make_box_windows` cuts them into :class:`BoxWindows`
following the official BiTraP / PIE-interface protocol (../shared/PROTOCOLS.md, "JAAD (and PIE, same
interface)"):

- tracks with fewer than ``MIN_TRACK`` = 61 boxes are dropped;
- windows of ``T_OBS`` = 15 observed + ``T_FUT`` = 45 future boxes start at 0, 7, 14, ... (stride
  ``int((1 - 0.5) * 15) = 7``) and must fit wholly inside the track;
- frame holes inside a track are *not* cut: the boxes are simply concatenated (counted in ``meta``);
- window order: videos sorted, pedestrian ids sorted as strings, then window start.

Occlusion is stored as 0 = none, 1 = partial, 2 = full, read from the per-box ``occlusion`` attribute
(``none|part|full``) in both data sets, as the official interfaces do (:data:`OCCLUSION_CODES`).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import torch

from bitrap.data.batch import TrajBatch, WindowsLike, check_rows
from bitrap.data.eth_ucy import DataFormatError

# Protocol constants, from ../shared/PROTOCOLS.md ("JAAD (and PIE, same interface)") and the data READMEs.
FPS = 30.0  # frames per second of JAAD and PIE videos (documentation; not stored in the XML)
IMAGE_SIZE = (1920, 1080)  # (width, height) in pixels; JAAD video_0061..0070 are 1280x720 (not in default split)
T_OBS = 15  # observed boxes (0.5 s)
T_FUT = 45  # predicted boxes (1.5 s)
STRIDE = 7  # int((1 - overlap 0.5) * T_OBS)
MIN_TRACK = 61  # official min_track_size: tracks with fewer boxes are dropped
OCCLUSION_CODES = {"none": 0, "part": 1, "full": 2}  # `occlusion` attribute text -> code
BOX_VELOCITY_SCALE = 10.0  # box velocity input (image fractions per second) x this: O(0.1-1), as the
# ETH-UCY velocity input (m/s / 2)


@dataclass
class BoxTrack:
    """One pedestrian's boxes in one video, in frame order (holes allowed)."""

    video: str  # video name, e.g. "video_0005" (JAAD) or "set01/video_0001" (PIE)
    ped_id: str  # pedestrian id from the `id` attribute, e.g. "0_1_3b"
    frames: np.ndarray  # (L,) int64; frame numbers counted from 0, strictly increasing
    boxes: np.ndarray  # (L, 4) float64; pixels x1, y1, x2, y2 (top-left, bottom-right)
    occlusion: np.ndarray  # (L,) int64; 0 none, 1 partial, 2 full (see OCCLUSION_CODES)

    def __post_init__(self) -> None:
        n = len(self.frames)
        if self.boxes.shape != (n, 4) or self.occlusion.shape != (n,):
            raise ValueError(f"BoxTrack {self.video}/{self.ped_id}: frames {self.frames.shape}, boxes "
                             f"{self.boxes.shape}, occlusion {self.occlusion.shape} do not match (L,), (L,4), (L,)")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def holes(self) -> int:
        """Number of jumps in the frame numbers (steps other than 1)."""
        return int(np.count_nonzero(np.diff(self.frames) != 1))


@dataclass
class BoxWindows(WindowsLike):
    """All prediction windows of one split (N windows), boxes in pixels."""

    obs: np.ndarray  # (N, T_obs, 4) float32; observed boxes x1, y1, x2, y2, pixels
    fut: np.ndarray  # (N, T_fut, 4) float32; ground-truth future boxes, pixels
    occlusion: np.ndarray  # (N, T_obs + T_fut) int64; 0 none, 1 partial, 2 full, observed then future
    video: np.ndarray  # (N,) str; video of the window
    ped_id: np.ndarray  # (N,) str; pedestrian id
    frame: np.ndarray  # (N,) int64; frame number of the last observed box
    fps: float = FPS  # frames per second (one box per frame)
    meta: dict = field(default_factory=dict)  # provenance and counts (source, split, skipped boxes/tracks, ...)
    features: str = "box"  # model input: box | box_velocity (config data.box_features; see batch)

    def __post_init__(self) -> None:
        check_rows(self, ("fut", "occlusion", "video", "ped_id", "frame"))

    def subset(self, index: np.ndarray | slice) -> BoxWindows:
        """The windows at ``index`` (an integer or boolean array, or a slice), as a new BoxWindows."""
        return BoxWindows(obs=self.obs[index], fut=self.fut[index], occlusion=self.occlusion[index],
                          video=self.video[index], ped_id=self.ped_id[index], frame=self.frame[index],
                          fps=self.fps, meta=dict(self.meta), features=self.features)

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @property
    def obs_len(self) -> np.ndarray:
        return np.full(len(self), self.t_obs, dtype=np.int64)  # every window has its full history

    def batch(self, index: np.ndarray | slice, device: torch.device | str = "cpu") -> TrajBatch:
        """Model-ready tensors: x (B, T_obs, 4) boxes as centre/size divided by the image size
        (PROTOCOLS: the NP configuration's [0, 1] normalisation), y (B, T_fut, 4) the future in the
        same unit relative to the last observed box, last_pos (B, 4) that box.

        With ``features="box_velocity"`` x is (B, T_obs, 8): each box, then its backward difference
        from the previous observed box in image fractions per second x BOX_VELOCITY_SCALE (0 at the
        first frame); observed boxes only, so nothing depends on the future."""
        obs, fut = normalise_boxes(self.obs[index]), normalise_boxes(self.fut[index])
        last = obs[:, -1]
        x = obs
        if self.features == "box_velocity":
            vel = np.zeros_like(obs)
            vel[:, 1:] = np.diff(obs, axis=1) * (self.fps * BOX_VELOCITY_SCALE)
            x = np.concatenate([obs, vel], axis=-1)
        elif self.features != "box":
            raise ValueError(f"BoxWindows.features={self.features!r}: expected box | box_velocity")
        return TrajBatch(x=torch.from_numpy(x).to(device), y=torch.from_numpy(fut - last[:, None]).to(device),
                         obs_len=torch.full((len(obs),), obs.shape[1], dtype=torch.long, device=device),
                         last_pos=torch.from_numpy(last).to(device), dt=self.dt)

    @staticmethod
    def to_world(normalised: np.ndarray) -> np.ndarray:
        """Model-unit boxes (..., 4) centre/size / image size -> pixel boxes x1, y1, x2, y2."""
        return denormalise_boxes(normalised)


_SCALE = np.array([IMAGE_SIZE[0], IMAGE_SIZE[1], IMAGE_SIZE[0], IMAGE_SIZE[1]], dtype=np.float64)


def normalise_boxes(boxes: np.ndarray) -> np.ndarray:
    """Pixel boxes x1, y1, x2, y2 (..., 4) -> centre x, centre y, width, height / image size, float32."""
    b = np.asarray(boxes, dtype=np.float64)
    cxcywh = np.concatenate([(b[..., :2] + b[..., 2:]) / 2, b[..., 2:] - b[..., :2]], -1)
    return (cxcywh / _SCALE).astype(np.float32)


def denormalise_boxes(normalised: np.ndarray) -> np.ndarray:
    """Inverse of :func:`normalise_boxes`: (..., 4) -> pixel x1, y1, x2, y2 (float32)."""
    c = np.asarray(normalised, dtype=np.float64) * _SCALE
    half = c[..., 2:] / 2
    return np.concatenate([c[..., :2] - half, c[..., :2] + half], -1).astype(np.float32)


def make_box_windows(tracks: list[BoxTrack], t_obs: int = T_OBS, t_fut: int = T_FUT, stride: int = STRIDE,
                     min_track: int = MIN_TRACK, fps: float = FPS) -> BoxWindows:
    """Cut ``tracks`` into windows of ``t_obs`` observed and ``t_fut`` future boxes.

    Tracks with fewer than ``min_track`` boxes are dropped. Windows start at 0, ``stride``, 2 ``stride``, ...
    and must fit wholly inside the track; frame holes are not cut. Order: video, ped id (as strings), start.
    ``meta`` holds the counts: tracks, tracks_kept, tracks_dropped_short, tracks_with_holes (all input
    tracks), kept_tracks_with_holes, windows, windows_spanning_holes, and the parameters.
    """
    if t_obs < 1 or t_fut < 1 or stride < 1 or min_track < 0:
        raise ValueError(f"make_box_windows: need t_obs, t_fut, stride >= 1 and min_track >= 0, got "
                         f"t_obs={t_obs}, t_fut={t_fut}, stride={stride}, min_track={min_track}")
    seq = t_obs + t_fut
    seen: set[tuple[str, str]] = set()
    for tr in tracks:
        key = (tr.video, tr.ped_id)
        if key in seen:
            raise ValueError(f"make_box_windows: two tracks for pedestrian {tr.ped_id!r} in video {tr.video!r}")
        seen.add(key)
    ordered = sorted(tracks, key=lambda t: (t.video, t.ped_id))
    boxes, occ, videos, ids, last_frames = [], [], [], [], []
    kept = holed = kept_holed = spanning = 0
    for tr in ordered:
        has_hole = tr.holes > 0
        holed += has_hole
        if len(tr) < min_track:
            continue
        kept += 1
        kept_holed += has_hole
        starts = np.arange(0, len(tr) - seq + 1, stride)
        if len(starts) == 0:
            continue
        idx = starts[:, None] + np.arange(seq)[None, :]  # (n, seq)
        boxes.append(tr.boxes[idx])
        occ.append(tr.occlusion[idx])
        last_frames.append(tr.frames[starts + t_obs - 1])
        if has_hole:
            spanning += int(np.count_nonzero((np.diff(tr.frames[idx], axis=1) != 1).any(axis=1)))
        videos += [tr.video] * len(starts)
        ids += [tr.ped_id] * len(starts)
    if boxes:
        all_boxes = np.concatenate(boxes).astype(np.float32)
        all_occ = np.concatenate(occ).astype(np.int64)
        frame = np.concatenate(last_frames).astype(np.int64)
    else:
        all_boxes = np.zeros((0, seq, 4), np.float32)
        all_occ = np.zeros((0, seq), np.int64)
        frame = np.zeros(0, np.int64)
    meta = {"tracks": len(tracks), "tracks_kept": kept, "tracks_dropped_short": len(tracks) - kept,
            "tracks_with_holes": holed, "kept_tracks_with_holes": kept_holed, "windows": len(frame),
            "windows_spanning_holes": spanning, "t_obs": t_obs, "t_fut": t_fut, "stride": stride,
            "min_track": min_track}
    return BoxWindows(obs=all_boxes[:, :t_obs], fut=all_boxes[:, t_obs:], occlusion=all_occ,
                      video=np.array(videos, dtype=str), ped_id=np.array(ids, dtype=str), frame=frame,
                      fps=fps, meta=meta)


def read_cvat_tracks(data: bytes, where: str, video: str, labels: tuple[str, ...],
                     drop_outside: bool, counts: Counter) -> tuple[list[BoxTrack], tuple[int, int] | None]:
    """Parse one CVAT "interpolation" XML file into the tracks whose label is in ``labels``.

    ``where`` names the file in error messages (e.g. ``annotations.zip:annotations/video_0001.xml``).
    The pedestrian id is the first box's ``id`` attribute; occlusion comes from each box's ``occlusion``
    attribute. Boxes are sorted by frame. Updated ``counts`` keys: ``boxes`` (kept), ``bad_boxes``
    (x2 < x1 or y2 < y1: skipped), ``outside_boxes`` (``outside="1"``: skipped if ``drop_outside``, else kept),
    ``occlusion_<none|part|full>`` (kept boxes), ``tracks_by_label_<label>`` (every label, kept or not),
    ``empty_tracks`` (no ``<box>`` at all: skipped). Returns the tracks and the ``original_size``
    (width, height), or None.

    Raises :class:`DataFormatError` naming ``where`` (and track / frame) for broken XML, a missing or
    non-numeric box attribute, an unknown occlusion value, a missing id or a duplicate frame or id.
    """
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise DataFormatError(f"{where}: broken XML ({e})") from None
    size = None
    w, h = root.findtext("meta/task/original_size/width"), root.findtext("meta/task/original_size/height")
    if w is not None and h is not None:
        try:
            size = (int(w), int(h))
        except ValueError:
            raise DataFormatError(f"{where}: meta/task/original_size is not two integers: {w!r}, {h!r}") from None
    tracks: list[BoxTrack] = []
    for ti, track in enumerate(root.iter("track")):
        label = track.get("label")
        counts[f"tracks_by_label_{label}"] += 1
        if label not in labels:
            continue
        boxes = track.findall("box")
        if not boxes:
            counts["empty_tracks"] += 1
            continue
        first_id = next((a.text for a in boxes[0].iter("attribute") if a.get("name") == "id"), None)
        if not first_id or not first_id.strip():
            raise DataFormatError(f"{where}: track #{ti} (label {label!r}): first box has no <attribute name=\"id\">")
        ped_id = first_id.strip()
        tag = f"{where}: track #{ti} (id {ped_id})"
        frames, coords, occ = [], [], []
        for b in boxes:
            try:
                frame = int(b.attrib["frame"])
                x1, y1 = float(b.attrib["xtl"]), float(b.attrib["ytl"])
                x2, y2 = float(b.attrib["xbr"]), float(b.attrib["ybr"])
            except KeyError as e:
                raise DataFormatError(f"{tag}: <box frame={b.get('frame')!r}> lacks attribute {e.args[0]!r}") from None
            except ValueError:
                raise DataFormatError(f"{tag}: <box frame={b.get('frame')!r}> has a non-numeric frame or "
                                      f"coordinate: {dict(b.attrib)}") from None
            if not (math.isfinite(x1) and math.isfinite(y1) and math.isfinite(x2) and math.isfinite(y2)):
                raise DataFormatError(f"{tag}: <box frame={frame}> has a NaN or infinite coordinate")
            if b.get("outside", "0") == "1":
                counts["outside_boxes"] += 1
                if drop_outside:
                    continue
            if x2 < x1 or y2 < y1:
                counts["bad_boxes"] += 1
                continue
            text = next((a.text for a in b.iter("attribute") if a.get("name") == "occlusion"), None)
            code = OCCLUSION_CODES.get((text or "").strip())
            if code is None:
                raise DataFormatError(f"{tag}: <box frame={frame}>: occlusion attribute {text!r}, expected one of "
                                      f"{list(OCCLUSION_CODES)}")
            counts[f"occlusion_{text.strip()}"] += 1
            frames.append(frame)
            coords.append((x1, y1, x2, y2))
            occ.append(code)
        f = np.array(frames, dtype=np.int64)
        order = np.argsort(f, kind="stable")
        f = f[order]
        dup = np.flatnonzero(np.diff(f) == 0)
        if len(dup):
            raise DataFormatError(f"{tag}: two boxes for frame {f[dup[0]]}")
        counts["boxes"] += len(f)
        tracks.append(BoxTrack(video=video, ped_id=ped_id, frames=f,
                               boxes=np.array(coords, dtype=np.float64).reshape(-1, 4)[order],
                               occlusion=np.array(occ, dtype=np.int64)[order]))
    ids = Counter(t.ped_id for t in tracks)
    twice = sorted(i for i, n in ids.items() if n > 1)
    if twice:
        raise DataFormatError(f"{where}: pedestrian id {twice[0]!r} is used by {ids[twice[0]]} tracks")
    return tracks, size
