import pytest

from bitrap.config import load_config
from bitrap.data.csv_tracks import load_csv_split
from bitrap.data.eth_ucy import DataFormatError
from bitrap.data.simulator import simulate_tracks
from bitrap.train import fit


def write_split(root, split, seed, step=3):
    (root / split).mkdir(parents=True)
    rows = ["frame,agent,x,y"]
    for tr in simulate_tracks(6, seed):
        rows += [f"{(f // 10) * step},{tr.agent_id},{x:.4f},{y:.4f}" for f, (x, y) in zip(tr.frames, tr.positions)]
    (root / split / "walkers.csv").write_text("\n".join(rows) + "\n")


def test_csv_source_trains_end_to_end(tmp_path, tiny_overrides):
    root = tmp_path / "mine"
    for i, split in enumerate(("train", "val", "test")):
        write_split(root, split, i)
    w = load_csv_split(root, "test", frame_step=3, dt=0.4)
    assert len(w) == 6 * (26 - 20 + 1) and w.meta["files"] == ["walkers.csv"]
    overrides = [o for o in tiny_overrides if not o.startswith("data.")]
    cfg = load_config("configs/csv/bitrap_np.yaml", [*overrides, f"data.root={root}", "data.frame_step=3",
                                                    "optim.epochs=1"])
    assert fit(cfg, tmp_path / "run", progress=False).best_epoch == 0


def test_csv_errors_name_file_and_line(tmp_path):
    (tmp_path / "test").mkdir()
    bad = tmp_path / "test" / "a.csv"
    bad.write_text("frame,agent,x,y,z\n0,1,0,0,0\n")
    with pytest.raises(DataFormatError, match=r"a.csv:1: expected the header frame,agent,x,y"):
        load_csv_split(tmp_path, "test", 1, 0.1)
    bad.write_bytes(b"fr\xe2me,agent,x,y\n0,1,0,0\n")
    with pytest.raises(DataFormatError, match=r"a.csv: not a UTF-8 text file"):
        load_csv_split(tmp_path, "test", 1, 0.1)
    bad.write_text("frame,agent,x,y\n0,1,0,0\n1,1,nan,0\n")
    with pytest.raises(DataFormatError, match=r"a.csv:3: NaN"):
        load_csv_split(tmp_path, "test", 1, 0.1)
    with pytest.raises(FileNotFoundError, match="val: missing folder"):
        load_csv_split(tmp_path, "val", 1, 0.1)
    with pytest.raises(ValueError, match=r"split='dev': expected one of \('train', 'val', 'test'\)"):
        load_csv_split(tmp_path, "dev", 1, 0.1)
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "notes.txt").write_text("not a csv")
    with pytest.raises(FileNotFoundError, match="train: no .csv files"):
        load_csv_split(tmp_path, "train", 1, 0.1)
