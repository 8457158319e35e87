"""PIE loader on tiny CVAT zips and (when BITRAP_DATA is set) the shared partial annotations."""

import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from bitrap.data.boxes import BoxWindows
from bitrap.data.eth_ucy import DataFormatError
from bitrap.data.pie import load_pie, load_pie_tracks

OCC = ("none", "part", "full")


# ---------------------------------------------------------------- tiny CVAT files (structure copied from
# annotations/set01/video_0001_annt.xml: tracks labelled pedestrian / vehicle / ..., <box frame keyframe
# occluded outside xbr xtl ybr ytl> with <attribute name="id|gesture|action|cross|look|occlusion"> children)

def coords(frame: int) -> tuple[float, float, float, float]:
    return float(frame), 100.0 + frame, 40.5 + frame, 300.25 + frame


def track_xml(label: str, pid: str, frames, outside=(), bad=(), occ=lambda f: OCC[f % 3],
              occluded=lambda f: int(f % 3 != 0)) -> str:
    out = [f'<track label="{label}">']
    for f in frames:
        x1, y1, x2, y2 = coords(f)
        if f in bad:
            y2 = y1 - 1.0
        attrs = [("id", pid), ("gesture", "__undefined__"), ("action", "walking"), ("cross", "not-crossing"),
                 ("look", "not-looking"), ("occlusion", occ(f))] if label == "pedestrian" else [("id", pid)]
        out.append(f'<box frame="{f}" keyframe="1" occluded="{occluded(f)}" outside="{int(f in outside)}" '
                   f'xbr="{x2:.2f}" xtl="{x1:.2f}" ybr="{y2:.2f}" ytl="{y1:.2f}">'
                   + "".join(f'<attribute name="{k}">{v}</attribute>' for k, v in attrs) + "</box>")
    out.append("</track>")
    return "".join(out)


def video_xml(name: str, tracks: list[str]) -> str:
    meta = (f"<meta><task><name>{name}</name><size>18000</size><original_size><width>1920</width>"
            "<height>1080</height></original_size></task></meta>")
    return "<annotations><version>1.1</version>" + meta + "".join(tracks) + "</annotations>"


def make_pie(root: Path, videos: dict[str, str], zip_name="annotations_partial.zip", attributes=(),
             csv: dict[str, str] | None = None) -> Path:
    """``videos`` maps "setNN/video_NNNN" to XML text; ``attributes`` lists videos with an attributes file."""
    root.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(root / zip_name, "w", zipfile.ZIP_DEFLATED) as zf:
        for video, text in videos.items():
            zf.writestr(f"annotations/{video}_annt.xml", text)
        for s, text in (csv or {}).items():
            zf.writestr(f"annotations/{s}/{s}_annotated_frames.csv", text)
    for video in attributes:
        s, v = video.split("/")
        (root / "annotations_attributes" / s).mkdir(parents=True, exist_ok=True)
        (root / "annotations_attributes" / s / f"{v}_attributes.xml").write_text("<ped_attributes />")
    return root


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    v1 = video_xml("set01_video_0001", [
        track_xml("pedestrian", "1_1_2", range(1000, 1070), outside={1068, 1069}),  # 68 kept -> starts 0, 7
        track_xml("vehicle", "1_1_9v", range(0, 100)),
        track_xml("pedestrian", "1_1_10", range(5, 66), occ=lambda f: "full", occluded=lambda f: 0),  # 61
        track_xml("pedestrian", "1_1_3", range(0, 40)),  # short
    ])
    v4 = video_xml("set04_video_0014", [track_xml("pedestrian", "4_14_1", range(0, 62), bad={30})])
    v3 = video_xml("set03_video_0013", [track_xml("pedestrian", "3_13_1", range(0, 61))])
    return make_pie(tmp_path / "pie", {"set01/video_0001": v1, "set04/video_0014": v4, "set03/video_0013": v3},
                    attributes=["set01/video_0001", "set01/video_0002", "set03/video_0013"],
                    csv={"set01": "video_0001,3,1,2,3\nvideo_0003,2,5,6\n", "set02": "video_0001,1,7\n"})


def test_tracks_outside_dropped_and_occlusion_attribute(tiny):
    tracks = load_pie_tracks(tiny, "train")
    assert [(t.video, t.ped_id, len(t)) for t in tracks] == [
        ("set01/video_0001", "1_1_2", 68), ("set01/video_0001", "1_1_10", 61), ("set01/video_0001", "1_1_3", 40),
        ("set04/video_0014", "4_14_1", 61)]  # vehicle ignored, outside boxes and the bad box dropped
    assert tracks[0].frames[-1] == 1067 and tracks[0].holes == 0
    np.testing.assert_array_equal(tracks[0].boxes[0], coords(1000))
    np.testing.assert_array_equal(tracks[0].occlusion, [f % 3 for f in range(1000, 1068)])
    assert (tracks[1].occlusion == 2).all()  # from `occlusion`="full", not from occluded="0"
    assert 30 not in tracks[3].frames and tracks[3].holes == 1


def test_load_pie_windows_and_meta(tiny):
    w = load_pie(tiny, "train")
    assert list(zip(w.video, w.ped_id, w.frame)) == [
        ("set01/video_0001", "1_1_10", 19), ("set01/video_0001", "1_1_2", 1014), ("set01/video_0001", "1_1_2", 1021),
        ("set04/video_0014", "4_14_1", 14)]
    assert w.obs.shape == (4, 15, 4) and w.fut.shape == (4, 45, 4) and w.occlusion.shape == (4, 60)
    np.testing.assert_allclose(w.fut[2, -1], coords(1007 + 59), atol=0.01)
    m = w.meta
    assert m["source"] == "pie" and m["partial"] is True and m["annotation_file"].endswith("annotations_partial.zip")
    assert m["sets"] == ["set01", "set02", "set04"]
    assert m["videos_present"] == ["set01/video_0001", "set04/video_0014"]
    # listed by the attributes folder (set01/video_0002) and the csv (set01/video_0003, set02/video_0001)
    assert m["videos_without_annotations"] == ["set01/video_0002", "set01/video_0003", "set02/video_0001"]
    assert m["videos"] == 5 and m["tracks_loaded"] == 4 and m["tracks_kept"] == 3 and m["windows"] == 4
    assert m["skipped"] == {"videos_without_annotations": 3, "outside_boxes": 2, "bad_boxes": 1, "empty_tracks": 0,
                            "short_tracks": 1}
    assert set(m["skip_reasons"]) == set(m["skipped"])
    assert m["tracks_with_holes"] == 1 and m["windows_spanning_holes"] == 1
    assert m["boxes"] == 68 + 61 + 40 + 61 and m["occlusion_counts"]["full"] >= 61


def test_test_split_is_set03(tiny):
    w = load_pie(tiny, "test")
    assert w.video.tolist() == ["set03/video_0013"] and w.meta["videos_without_annotations"] == []
    val = load_pie(tiny, "val")
    assert len(val) == 0 and val.meta["videos"] == 0 and val.obs.shape == (0, 15, 4)


def test_full_zip_is_preferred_and_must_be_complete(tmp_path):
    xml = video_xml("set05_video_0002", [track_xml("pedestrian", "5_2_1", range(61))])
    root = make_pie(tmp_path / "pie", {"set05/video_0002": xml})
    make_pie(root, {"set05/video_0002": xml, "set06/video_0001": xml}, zip_name="annotations.zip")
    w = load_pie(root, "val")
    assert w.meta["partial"] is False and w.meta["annotation_file"].endswith("/annotations.zip")
    assert w.meta["videos_present"] == ["set05/video_0002", "set06/video_0001"]
    make_pie(root, {"set05/video_0002": xml}, zip_name="annotations.zip", attributes=["set06/video_0003"])
    with pytest.raises(DataFormatError, match=r"annotations\.zip: no \*_annt\.xml member for 1 video\(s\) of split "
                                              r"'val', e\.g\. set06/video_0003"):
        load_pie(root, "val")


def test_broken_xml_names_member(tmp_path):
    root = make_pie(tmp_path / "pie", {"set03/video_0001": "<annotations><track label='pedestrian'>"})
    with pytest.raises(DataFormatError, match=r"annotations_partial\.zip:annotations/set03/video_0001_annt\.xml: "
                                              r"broken XML"):
        load_pie(root, "test")


def test_missing_occlusion_attribute_names_box(tmp_path):
    xml = video_xml("set03_video_0001", ['<track label="pedestrian"><box frame="7" outside="0" xtl="1" ytl="1" '
                                         'xbr="2" ybr="2"><attribute name="id">3_1_1</attribute></box></track>'])
    root = make_pie(tmp_path / "pie", {"set03/video_0001": xml})
    with pytest.raises(DataFormatError, match=r"video_0001_annt\.xml: track #0 \(id 3_1_1\): <box frame=7>: "
                                              r"occlusion attribute None"):
        load_pie(root, "test")


def test_bad_paths_and_split(tiny, tmp_path):
    with pytest.raises(ValueError, match=r"split='dev': expected one of \('train', 'val', 'test'\)"):
        load_pie(tiny, "dev")
    with pytest.raises(FileNotFoundError, match="nowhere does not exist"):
        load_pie(tmp_path / "nowhere", "test")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty: neither annotations\.zip nor annotations_partial\.zip"):
        load_pie(tmp_path / "empty", "test")


# ---------------------------------------------------------------- real data (BITRAP_DATA)

@pytest.fixture(scope="module")
def real_pie() -> dict[str, BoxWindows]:
    root = os.environ.get("BITRAP_DATA")
    if not root:
        pytest.skip("BITRAP_DATA is not set (set it to the folder holding jaad/ and pie/, e.g. ../shared/data)")
    pie = Path(root) / "pie"
    if not ((pie / "annotations.zip").is_file() or (pie / "annotations_partial.zip").is_file()):
        pytest.skip(f"{pie} has neither annotations.zip nor annotations_partial.zip")
    return {split: load_pie(pie, split) for split in ("train", "val", "test")}


# From the data README ("Which videos have full annotations", "Counts in the 9 annotated videos").
README_PRESENT = {"train": ["set01/video_0001", "set01/video_0004", "set04/video_0014"],
                  "val": ["set05/video_0002", "set06/video_0003", "set06/video_0006"],
                  "test": ["set03/video_0013", "set03/video_0014", "set03/video_0019"]}
README_VIDEOS = {"train": 4 + 3 + 16, "val": 2 + 9, "test": 19}
README_TRACKS = {"train": 21 + 8 + 14, "val": 3 + 15 + 16, "test": 11 + 11 + 14}


def test_real_pie_partial(real_pie):
    for split, w in real_pie.items():
        m = w.meta
        print(f"PIE {split} ({m['annotation_file']}): videos present {m['videos_present']}, "
              f"{len(m['videos_without_annotations'])} of {m['videos']} without annotations, "
              f"{m['tracks_kept']} of {m['tracks_loaded']} tracks kept, {m['windows']} windows")
        assert len(w) == m["windows"] > 0
        assert w.obs.shape == (len(w), 15, 4) and np.isfinite(w.obs).all()
        if m["partial"]:
            assert m["videos_present"] == README_PRESENT[split] and m["videos"] == README_VIDEOS[split]
            assert m["skipped"]["videos_without_annotations"] == README_VIDEOS[split] - 3
            assert m["tracks_loaded"] == README_TRACKS[split]
            assert m["tracks_with_holes"] == 0 and m["skipped"]["bad_boxes"] == 0
    if all(w.meta["partial"] for w in real_pie.values()):
        # README: 26,408 pedestrian boxes, 115 of them outside="1"; dropping those leaves 26,293
        assert sum(w.meta["skipped"]["outside_boxes"] for w in real_pie.values()) == 115
        assert sum(w.meta["boxes"] for w in real_pie.values()) == 26293
