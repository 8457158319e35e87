"""JAAD loader and the shared box windowing, on tiny CVAT zips and (when BITRAP_DATA is set) the real data."""

import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from bitrap.data.boxes import (
    FPS,
    IMAGE_SIZE,
    MIN_TRACK,
    STRIDE,
    T_FUT,
    T_OBS,
    BoxTrack,
    BoxWindows,
    make_box_windows,
)
from bitrap.data.eth_ucy import DataFormatError
from bitrap.data.jaad import load_jaad, load_jaad_tracks

OCC = ("none", "part", "full")


# ---------------------------------------------------------------- tiny CVAT files (structure copied from
# annotations/video_0001.xml: <annotations><version/><meta><task>...</task></meta><track label=..><box ...>
# with <attribute name="id|old_id|occlusion|..."> children)

def coords(frame: int) -> tuple[float, float, float, float]:
    """A box that encodes its frame, so window contents can be checked."""
    return float(frame), 100.0 + frame, 40.0 + frame, 300.0 + frame


def occ_of(frame: int) -> str:
    return OCC[frame % 3]


def track_xml(label: str, pid: str, frames, bad=(), occ=occ_of, extra=()) -> str:
    out = [f'<track label="{label}">']
    for f in frames:
        x1, y1, x2, y2 = coords(f)
        if f in bad:
            x2 = x1 - 5.0
        o = occ(f)
        attrs = [("id", pid), ("old_id", f"ped{pid}"), *extra, ("occlusion", o)]
        out.append(f'<box frame="{f}" keyframe="1" occluded="{int(o != "none")}" outside="0" xbr="{x2}" '
                   f'xtl="{x1}" ybr="{y2}" ytl="{y1}">'
                   + "".join(f'<attribute name="{k}">{v}</attribute>' for k, v in attrs) + "</box>")
    out.append("</track>")
    return "".join(out)


def video_xml(name: str, tracks: list[str], size=(1920, 1080)) -> str:
    meta = (f"<meta><task><id>1</id><name>{name}</name><size>600</size><mode>interpolation</mode>"
            f"<original_size><width>{size[0]}</width><height>{size[1]}</height></original_size>"
            "<video_attributes><time_of_day>daytime</time_of_day></video_attributes></task></meta>")
    return "<annotations><version>1.1</version>" + meta + "".join(tracks) + "</annotations>"


def make_jaad(tmp_path: Path, videos: dict[str, str], splits: dict[str, list[str]], split_name="default") -> Path:
    root = tmp_path / "jaad"
    (root / "split_ids" / split_name).mkdir(parents=True)
    with zipfile.ZipFile(root / "annotations.zip", "w", zipfile.ZIP_DEFLATED) as zf:
        for name, text in videos.items():
            zf.writestr(f"annotations/{name}.xml", text)
    for split, names in splits.items():
        (root / "split_ids" / split_name / f"{split}.txt").write_text("\n".join(names) + "\n")
    return root


BEH = "0_1_1b"  # 75 boxes -> windows at 0, 7, 14
HOLE = "0_1_2"  # 61 boxes with a hole 29 -> 100 -> one window spanning it
TEN = "0_1_10"  # 61 boxes, sorts before 0_1_1b as a string
SHORT = "0_1_4"  # 30 boxes -> dropped
GROUP = "0_1_3p"  # people group -> dropped
BAD = "0_2_5"  # 62 boxes, frame 40 has x2 < x1 -> skipped, 61 left -> one window


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    v1 = video_xml("video_0001", [
        track_xml("pedestrian", BEH, range(10, 85), extra=[("action", "walking"), ("cross", "crossing")]),
        track_xml("ped", HOLE, [*range(0, 30), *range(100, 131)]),
        track_xml("people", GROUP, range(0, 80)),
        track_xml("ped", SHORT, range(0, 30)),
        track_xml("ped", TEN, range(200, 261)),
    ])
    v2 = video_xml("video_0002", [track_xml("ped", BAD, range(0, 62), bad={40})])
    v3 = video_xml("video_0003", [track_xml("ped", "0_3_9", range(0, 100))])  # in the zip, not in the split
    return make_jaad(tmp_path, {"video_0001": v1, "video_0002": v2, "video_0003": v3},
                     {"train": ["video_0002", "video_0001", ""], "val": ["video_0003"], "test": ["video_0009"]})


# ---------------------------------------------------------------- make_box_windows

def straight(n: int, video="v", pid="p", start=0) -> BoxTrack:
    frames = np.arange(start, start + n, dtype=np.int64)
    return BoxTrack(video, pid, frames, np.array([coords(f) for f in frames]).reshape(-1, 4),
                    np.array([OCC.index(occ_of(f)) for f in frames], dtype=np.int64))


def test_protocol_constants():
    assert (T_OBS, T_FUT, STRIDE, MIN_TRACK, FPS, IMAGE_SIZE) == (15, 45, 7, 61, 30.0, (1920, 1080))
    assert STRIDE == int((1 - 0.5) * T_OBS)


@pytest.mark.parametrize("length, starts", [(60, []), (61, [0]), (66, [0]), (67, [0, 7]), (73, [0, 7]),
                                            (74, [0, 7, 14]), (75, [0, 7, 14]), (81, [0, 7, 14, 21])])
def test_window_starts_fit_inside_track(length, starts):
    w = make_box_windows([straight(length)])
    assert len(w) == len(starts)
    # frame of the last observed box = start + 14; the last future box (start + 59) lies inside the track
    assert w.frame.tolist() == [s + T_OBS - 1 for s in starts]
    assert all(f + T_FUT < length for f in w.frame.tolist())  # the window's last future frame exists
    assert w.meta["tracks_kept"] == (length >= MIN_TRACK) and w.meta["windows"] == len(starts)


def test_min_track_is_separate_from_window_length():
    assert len(make_box_windows([straight(60)])) == 0  # 60 boxes would fit one window, but 60 < 61
    w = make_box_windows([straight(60)], min_track=60)
    assert len(w) == 1 and w.meta["tracks_dropped_short"] == 0


def test_window_contents_shapes_and_order():
    tracks = [straight(61, "b", "2"), straight(75, "a", "10", start=5), straight(61, "a", "9")]
    w = make_box_windows(tracks)
    assert isinstance(w, BoxWindows) and w.fps == FPS
    assert w.obs.shape == (5, 15, 4) and w.fut.shape == (5, 45, 4) and w.occlusion.shape == (5, 60)
    assert w.obs.dtype == np.float32 and w.occlusion.dtype == np.int64 and w.frame.dtype == np.int64
    # videos sorted, then ids sorted as strings ("10" < "9"), then start
    assert list(zip(w.video, w.ped_id, w.frame)) == [("a", "10", 19), ("a", "10", 26), ("a", "10", 33),
                                                      ("a", "9", 14), ("b", "2", 14)]
    first = 5 + 7  # second window of track a/10 starts at frame 12
    np.testing.assert_array_equal(w.obs[1], [coords(f) for f in range(first, first + 15)])
    np.testing.assert_array_equal(w.fut[1], [coords(f) for f in range(first + 15, first + 60)])
    np.testing.assert_array_equal(w.occlusion[1], [OCC.index(occ_of(f)) for f in range(first, first + 60)])


def test_holes_are_concatenated_and_counted():
    frames = np.r_[0:30, 100:131].astype(np.int64)
    tr = BoxTrack("v", "h", frames, np.array([coords(f) for f in frames]), np.zeros(61, np.int64))
    w = make_box_windows([tr, straight(61, pid="x")])
    assert len(w) == 2 and tr.holes == 1
    assert w.meta["tracks_with_holes"] == 1 and w.meta["windows_spanning_holes"] == 1
    np.testing.assert_array_equal(w.obs[0, :, 0], frames[:15])
    np.testing.assert_array_equal(w.fut[0, :, 0], frames[15:60])


def test_empty_input_and_subset():
    w = make_box_windows([straight(10)])
    assert len(w) == 0 and w.obs.shape == (0, 15, 4) and w.fut.shape == (0, 45, 4) and w.occlusion.shape == (0, 60)
    w = make_box_windows([straight(81), straight(61, pid="q")])
    s = w.subset(w.ped_id == "q")
    assert len(s) == 1 and s.ped_id.tolist() == ["q"] and s.meta == w.meta and s.meta is not w.meta
    assert len(w.subset(np.array([0, 2]))) == 2 and len(w.subset(slice(1, None))) == 4


def test_bad_track_inputs_raise():
    with pytest.raises(ValueError, match="two tracks for pedestrian 'p' in video 'v'"):
        make_box_windows([straight(61), straight(70)])
    with pytest.raises(ValueError, match="do not match"):
        BoxTrack("v", "p", np.arange(3), np.zeros((2, 4)), np.zeros(3, np.int64))
    with pytest.raises(ValueError, match="stride"):
        make_box_windows([straight(61)], stride=0)


# ---------------------------------------------------------------- JAAD loader on tiny zips

def test_tracks_kept_and_dropped(tiny):
    tracks = load_jaad_tracks(tiny, "train")
    assert [(t.video, t.ped_id, len(t)) for t in tracks] == [
        ("video_0001", BEH, 75), ("video_0001", HOLE, 61), ("video_0001", SHORT, 30), ("video_0001", TEN, 61),
        ("video_0002", BAD, 61)]  # people group dropped, bad box skipped, video_0003 not in the split
    beh = tracks[0]
    assert beh.frames.dtype == np.int64 and beh.boxes.dtype == np.float64 and beh.occlusion.dtype == np.int64
    np.testing.assert_array_equal(beh.boxes, [coords(f) for f in range(10, 85)])
    np.testing.assert_array_equal(beh.occlusion, [f % 3 for f in range(10, 85)])  # none 0, part 1, full 2
    assert 40 not in tracks[-1].frames and tracks[-1].holes == 1


def test_load_jaad_windows_and_meta(tiny):
    w = load_jaad(tiny, "train")
    # order: video_0001 ids as strings 0_1_10 < 0_1_1b < 0_1_2, then video_0002
    assert list(zip(w.video, w.ped_id, w.frame)) == [
        ("video_0001", TEN, 214), ("video_0001", BEH, 24), ("video_0001", BEH, 31), ("video_0001", BEH, 38),
        ("video_0001", HOLE, 14), ("video_0002", BAD, 14)]
    assert w.obs.shape == (6, 15, 4) and w.fut.shape == (6, 45, 4) and w.occlusion.shape == (6, 60)
    np.testing.assert_array_equal(w.obs[3], [coords(f) for f in range(24, 39)])  # BEH start 14 = frame 24
    np.testing.assert_array_equal(w.occlusion[3], [f % 3 for f in range(24, 84)])
    np.testing.assert_array_equal(w.fut[4, -1], coords(129))  # the hole window ends after the hole
    m = w.meta
    assert m["source"] == "jaad" and m["split"] == "train" and m["split_name"] == "default"
    assert m["videos"] == 2 and m["tracks_loaded"] == 5 and m["tracks_kept"] == 4 and m["windows"] == 6
    assert m["tracks_by_label"] == {"pedestrian": 1, "ped": 4, "people": 1}
    assert m["skipped"] == {"people_tracks": 1, "bad_boxes": 1, "empty_tracks": 0, "short_tracks": 1}
    assert set(m["skip_reasons"]) == set(m["skipped"])
    assert m["tracks_with_holes"] == 2 and m["windows_spanning_holes"] == 2  # the real hole and the bad-box one
    assert m["boxes"] == 75 + 61 + 30 + 61 + 61 and sum(m["occlusion_counts"].values()) == m["boxes"]
    assert m["image_sizes"] == {"1920x1080": 2} and m["videos_without_tracks"] == []


def test_group_rule_is_id_containing_p(tmp_path):
    v = video_xml("video_0001", [track_xml("ped", "0_1_7p", range(61)), track_xml("ped", "0_1_8", range(61))])
    root = make_jaad(tmp_path, {"video_0001": v}, {"train": ["video_0001"]})
    w = load_jaad(root, "train")
    assert w.ped_id.tolist() == ["0_1_8"] and w.meta["skipped"]["people_tracks"] == 1


def test_other_split_name_and_image_size(tmp_path):
    v = video_xml("video_0061", [track_xml("ped", "0_61_1", range(61))], size=(1280, 720))
    root = make_jaad(tmp_path, {"video_0061": v}, {"val": ["video_0061"]}, split_name="all_videos")
    w = load_jaad(root, "val", split_name="all_videos")
    assert len(w) == 1 and w.meta["image_sizes"] == {"1280x720": 1}


def test_missing_video_names_it(tiny):
    with pytest.raises(DataFormatError, match=r"video 'video_0009' is listed in .*test\.txt.*annotations/video_0009"):
        load_jaad(tiny, "test")


def test_broken_xml_names_member(tmp_path):
    root = make_jaad(tmp_path, {"video_0001": "<annotations><track label='ped'><box frame='0'"},
                     {"train": ["video_0001"]})
    with pytest.raises(DataFormatError, match=r"annotations\.zip:annotations/video_0001\.xml: broken XML"):
        load_jaad(root, "train")


def test_corrupt_zip_member_names_it(tmp_path):
    v1 = video_xml("video_0001", [track_xml("ped", "0_1_1", range(0, 70))])
    root = make_jaad(tmp_path, {"video_0001": v1}, {"train": ["video_0001"]})
    zpath = root / "annotations.zip"
    with zipfile.ZipFile(zpath) as zf:
        info = zf.getinfo("annotations/video_0001.xml")
    data = bytearray(zpath.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)  # local header, then the data
    for i in range(start + 10, start + 40):
        data[i] ^= 0xFF
    zpath.write_bytes(bytes(data))
    with pytest.raises(DataFormatError, match=r"annotations\.zip:annotations/video_0001\.xml: corrupt zip member"):
        load_jaad(root, "train")


@pytest.mark.parametrize("box, needle", [
    ('<box frame="3" xtl="1" ytl="2" xbr="3">', r"track #0 \(id 0_1_1\): <box frame='3'> lacks attribute 'ybr'"),
    ('<box frame="3" xtl="a" ytl="2" xbr="3" ybr="4">', r"track #0 \(id 0_1_1\): <box frame='3'> has a non-numeric"),
    ('<box frame="3" xtl="nan" ytl="2" xbr="3" ybr="4">', r"track #0 \(id 0_1_1\): <box frame=3> has a NaN"),
])
def test_bad_box_attributes_name_member_track_and_frame(tmp_path, box, needle):
    xml = video_xml("video_0001", [f'<track label="ped">{box}<attribute name="id">0_1_1</attribute>'
                                   '<attribute name="occlusion">none</attribute></box></track>'])
    root = make_jaad(tmp_path, {"video_0001": xml}, {"train": ["video_0001"]})
    with pytest.raises(DataFormatError, match=r"annotations/video_0001\.xml: " + needle):
        load_jaad(root, "train")


def test_unknown_occlusion_and_duplicate_frame(tmp_path):
    xml = video_xml("video_0001", [track_xml("ped", "0_1_1", range(3), occ=lambda f: "half")])
    root = make_jaad(tmp_path, {"video_0001": xml}, {"train": ["video_0001"]})
    with pytest.raises(DataFormatError, match=r"id 0_1_1\): <box frame=0>: occlusion attribute 'half'"):
        load_jaad(root, "train")
    xml = video_xml("video_0001", [track_xml("ped", "0_1_1", [0, 1, 1])])
    root = make_jaad(tmp_path / "b", {"video_0001": xml}, {"train": ["video_0001"]})
    with pytest.raises(DataFormatError, match=r"id 0_1_1\): two boxes for frame 1"):
        load_jaad(root, "train")


def test_missing_id_shared_id_and_bad_image_size(tmp_path):
    no_id = ('<track label="ped"><box frame="0" xtl="1" ytl="2" xbr="3" ybr="4">'
             '<attribute name="occlusion">none</attribute></box></track>')
    cases = [
        (video_xml("video_0001", [no_id]), r"track #0 \(label 'ped'\): first box has no <attribute name=\"id\">"),
        (video_xml("video_0001", [track_xml("ped", "0_1_1", range(3)), track_xml("ped", "0_1_1", range(5, 8))]),
         r"pedestrian id '0_1_1' is used by 2 tracks"),
        (video_xml("video_0001", [track_xml("ped", "0_1_1", range(3))], size=("wide", 1080)),
         r"meta/task/original_size is not two integers: 'wide', '1080'"),
    ]
    for i, (xml, needle) in enumerate(cases):
        root = make_jaad(tmp_path / str(i), {"video_0001": xml}, {"train": ["video_0001"]})
        with pytest.raises(DataFormatError, match=r"annotations/video_0001\.xml: " + needle):
            load_jaad(root, "train")


def test_bad_paths_and_names(tiny, tmp_path):
    with pytest.raises(ValueError, match=r"split='training': expected one of \('train', 'val', 'test'\)"):
        load_jaad(tiny, "training")
    with pytest.raises(ValueError, match=r"split_name='high': expected one of \['default'\]"):
        load_jaad(tiny, "train", split_name="high")
    with pytest.raises(FileNotFoundError, match="nowhere does not exist"):
        load_jaad(tmp_path / "nowhere", "train")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty/annotations\.zip: JAAD annotation zip not found"):
        load_jaad(tmp_path / "empty", "train")
    with pytest.raises(FileNotFoundError, match=r"did you mean .*jaad"):
        load_jaad(tiny.parent, "train")
    (tmp_path / "notzip").mkdir()
    (tmp_path / "notzip" / "annotations.zip").write_text("not a zip")
    with pytest.raises(FileNotFoundError, match=r"notzip/split_ids: JAAD split folder not found"):
        load_jaad(tmp_path / "notzip", "train")
    (tmp_path / "notzip" / "split_ids" / "default").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"default/train\.txt: JAAD split list not found"):
        load_jaad(tmp_path / "notzip", "train")
    (tmp_path / "notzip" / "split_ids" / "default" / "train.txt").write_text("video_0001\n")
    with pytest.raises(DataFormatError, match=r"notzip/annotations\.zip: not a readable zip"):
        load_jaad(tmp_path / "notzip", "train")


# ---------------------------------------------------------------- real data (BITRAP_DATA)

def jaad_root() -> Path:
    root = os.environ.get("BITRAP_DATA")
    if not root:
        pytest.skip("BITRAP_DATA is not set (set it to the folder holding jaad/ and pie/, e.g. ../shared/data)")
    path = Path(root) / "jaad" / "annotations.zip"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path.parent


@pytest.fixture(scope="module")
def real_jaad() -> dict[str, BoxWindows]:
    root = jaad_root()
    return {split: load_jaad(root, split) for split in ("train", "val", "test")}


# From the data README ("Splits", "Tracks in the default split") and PROTOCOLS.md ("20 test windows span a hole").
README_VIDEOS = {"train": 177, "val": 29, "test": 117}
README_TRACKS = {"train": (324, 1031, 41), "val": (48, 154, 6), "test": (276, 747, 29)}
# Measured with this loader (default split, official protocol); a regression guard, not a published number.
MEASURED_WINDOWS = {"train": 16991, "val": 2815, "test": 13624}
MEASURED_TRACKS_KEPT = {"train": 980, "val": 153, "test": 770}


def test_real_jaad_default_split(real_jaad):
    for split, w in real_jaad.items():
        m = w.meta
        print(f"JAAD {split}: {m['windows']} windows, {m['tracks_kept']} of {m['tracks_loaded']} tracks kept, "
              f"{m['videos']} videos, {m['windows_spanning_holes']} windows span a hole, {m['load_seconds']} s")
        assert len(w) == m["windows"] > 0
        assert m["videos"] == README_VIDEOS[split]
        beh, ped, people = README_TRACKS[split]
        assert m["tracks_by_label"] == {"pedestrian": beh, "ped": ped, "people": people}
        assert m["tracks_loaded"] == beh + ped and m["skipped"]["people_tracks"] == people
        assert m["skipped"]["bad_boxes"] == 0 and m["image_sizes"] == {"1920x1080": README_VIDEOS[split]}
        assert m["windows"] == MEASURED_WINDOWS[split] and m["tracks_kept"] == MEASURED_TRACKS_KEPT[split]
        assert w.obs.shape == (len(w), 15, 4) and w.fut.shape == (len(w), 45, 4)
        assert np.isfinite(w.obs).all() and (w.obs[..., 2] >= w.obs[..., 0]).all()
        assert set(np.unique(w.occlusion)) <= {0, 1, 2}
        order = list(zip(w.video, w.ped_id, w.frame))
        assert order == sorted(order)
    assert real_jaad["test"].meta["windows_spanning_holes"] == 20  # PROTOCOLS.md
    assert sum(w.meta["tracks_with_holes"] for w in real_jaad.values()) == 19  # README: 19 tracks, all in default
