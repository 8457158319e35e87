import numpy as np
import pytest

from bitrap.data.eth_ucy import DataFormatError, load_eth_ucy, read_track_file, split_files


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def straight_track_file(tmp_path, n=25, agent=1, start=0, name="a.txt", sep="\t"):
    rows = [f"{start + 10 * i}{sep}{agent}.0{sep}{0.5 * i:.2f}{sep}{1.0:.2f}" for i in range(n)]
    return write(tmp_path, name, "\n".join(rows) + "\n")


def test_reads_tabs_spaces_and_float_ids(tmp_path):
    p = write(tmp_path, "x.txt", "0.0\t1.0\t1.5\t2.5\n10   1   2.5   3.5\n20.0 1.0 3.0 4.0\n")
    (tr,) = read_track_file(p)
    assert tr.agent_id == 1 and tr.frames.tolist() == [0, 10, 20]
    np.testing.assert_allclose(tr.positions, [[1.5, 2.5], [2.5, 3.5], [3.0, 4.0]])


def test_frame_hole_splits_track(tmp_path):
    p = write(tmp_path, "x.txt", "0 1 0 0\n10 1 1 0\n30 1 3 0\n40 1 4 0\n")
    tracks = read_track_file(p)
    assert [t.frames.tolist() for t in tracks] == [[0, 10], [30, 40]]


@pytest.mark.parametrize("text, needle", [
    ("0 1 0 0\n10 1 1\n", "x.txt:2: expected 4 numbers"),
    ("0 1 0 0\n10 1 a 0\n", "x.txt:2: non-numeric"),
    ("0 1 0 0\n10 1 nan 0\n", "x.txt:2: NaN"),
    ("0 1 0 0\n0 1 1 0\n", "x.txt:2: duplicate row for frame 0, agent 1 (first at line 1)"),
    ("0 1.5 0 0\n", "x.txt:1: frame and agent id must be whole numbers"),
    ("\n\n", "x.txt: empty file"),
])
def test_bad_rows_name_file_and_line(tmp_path, text, needle):
    p = write(tmp_path, "x.txt", text)
    with pytest.raises(DataFormatError, match=None) as e:
        read_track_file(p)
    assert needle in str(e.value)


def test_missing_scene_and_folder(tmp_path):
    with pytest.raises(ValueError, match="data.scene='mars'"):
        split_files(tmp_path, "mars", "train")
    with pytest.raises(FileNotFoundError, match="hotel/test: missing ETH-UCY folder"):
        split_files(tmp_path, "hotel", "test")
    with pytest.raises(ValueError, match="split='dev'"):
        split_files(tmp_path, "hotel", "dev")
    with pytest.raises(ValueError, match="no held-out test split"):
        split_files(tmp_path, "all", "test")
    (tmp_path / "hotel" / "val").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="hotel/val: no .txt files"):
        split_files(tmp_path, "hotel", "val")
    (tmp_path / "dir.txt").mkdir()
    with pytest.raises(DataFormatError, match="dir.txt: cannot read"):
        read_track_file(tmp_path / "dir.txt")
    (tmp_path / "latin1.txt").write_bytes(b"0\t1\t0.5\t1.0\n10\t1\t0.6\xe9\t1.1\n")
    with pytest.raises(DataFormatError, match=r"latin1\.txt: not a UTF-8 text file \(byte 20"):
        read_track_file(tmp_path / "latin1.txt")


def test_no_data_root_says_how_to_give_one(monkeypatch):
    from bitrap.data.eth_ucy import data_root

    monkeypatch.delenv("BITRAP_DATA", raising=False)
    with pytest.raises(FileNotFoundError, match="pass --data-root / data.root or set BITRAP_DATA"):
        data_root()


def test_window_counts_and_ids(tmp_path):
    folder = tmp_path / "hotel" / "test"
    folder.mkdir(parents=True)
    straight_track_file(folder, n=25, agent=3, start=100)
    w = load_eth_ucy(tmp_path, "hotel", "test")
    # 25 steps, 8 observed + 12 future, stride 1 -> 25 - 20 + 1 windows
    assert len(w) == 6
    assert w.obs.shape == (6, 8, 2) and w.fut.shape == (6, 12, 2) and w.feat.shape == (6, 8, 6)
    assert set(w.agent_id) == {3} and set(w.file) == {"a.txt"}
    assert w.frame.tolist() == [100 + 10 * (7 + i) for i in range(6)]
    np.testing.assert_allclose(w.fut[0, 0], [0.5 * 8, 1.0])
    partial = load_eth_ucy(tmp_path, "hotel", "test", min_history=2)
    assert len(partial) == 25 - 12 - 1  # last observed index 1..12
    assert partial.obs_len.min() == 2 and (partial.obs_len == 8).sum() == 6


def test_scene_origin_is_the_file_mean_and_follows_subsets_and_batches(tmp_path):
    folder = tmp_path / "hotel" / "test"
    folder.mkdir(parents=True)
    straight_track_file(folder, n=25, agent=3, name="a.txt")  # x = 0.5 i, y = 1: mean (6, 1)
    straight_track_file(folder, n=21, agent=1, name="b.txt")  # x = 0.5 i, y = 1: mean (5, 1)
    w = load_eth_ucy(tmp_path, "hotel", "test")
    want = np.where((w.file == "a.txt")[:, None], [6.0, 1.0], [5.0, 1.0])
    np.testing.assert_allclose(w.scene_origin, want, atol=1e-6)
    sub = w.subset(np.array([0, len(w) - 1]))
    np.testing.assert_allclose(sub.scene_origin, want[[0, -1]], atol=1e-6)
    b = w.batch(np.arange(len(w)))
    np.testing.assert_allclose(b.scene_pos.numpy(), w.obs[:, -1] - want, atol=1e-5)


def test_real_test_window_counts(data_root):
    # Standard full-history 8+12 test windows of the Trajectron++ split.
    expected = {"eth": 364, "hotel": 1197, "univ": 24334, "zara1": 2356, "zara2": 5910}
    for scene, count in expected.items():
        assert len(load_eth_ucy(data_root / "eth_ucy", scene, "test")) == count, scene
