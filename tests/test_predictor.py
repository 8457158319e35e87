from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bitrap.checkpoint import load_model
from bitrap.data import load_split
from bitrap.evaluate import sample_futures
from bitrap.predictor import Predictor


@pytest.fixture
def run(tiny_np_run):
    return tiny_np_run


def test_predictor_equals_eval_on_the_same_windows(run):
    model, cfg, _ = load_model(run)
    w = load_split(cfg.data, "test", cfg.run.seed)
    ref = sample_futures(model, w, 7, seed=3)
    out = Predictor.load(run).predict(w.obs.astype(np.float64), samples=7, seed=3)
    assert out.futures.shape == ref.shape and out.agent_ids == list(range(len(w)))
    np.testing.assert_allclose(out.futures, ref, atol=1e-4)
    np.testing.assert_allclose(out.goals, ref[:, :, -1], atol=1e-4)  # the end points, against eval's


def test_table_input_is_resampled_and_short_tracks_are_skipped(run, tmp_path):
    p = Predictor.load(run)
    model, cfg, _ = load_model(run)
    w = load_split(cfg.data, "test", cfg.run.seed)
    rows = []
    # Agent "a": window 0 observed at 10 fps (4 frames per 0.4 s step, linear in between).
    obs = w.obs[0].astype(np.float64)
    for i in range(len(obs) - 1):
        for j in range(4):
            x = obs[i] + (obs[i + 1] - obs[i]) * j / 4
            rows.append((4 * i + j, "a", x[0], x[1]))
    rows.append((4 * (len(obs) - 1), "a", *obs[-1]))
    rows.append((0, "b", 0.0, 0.0))  # one detection only: cannot be predicted (min_history 2)
    table = pd.DataFrame(rows, columns=["frame", "agent", "x", "y"])
    csv = tmp_path / "tracks.csv"
    table.to_csv(csv, index=False)
    out = p.predict(csv, samples=5, seed=1, fps=10.0)
    assert out.agent_ids == ["a"] and "b" in out.skipped
    ref = p.predict(obs[None], samples=5, seed=1)
    np.testing.assert_allclose(out.futures, ref.futures, atol=1e-4)


def test_bad_inputs_give_clear_errors(run, tmp_path, caplog):
    p = Predictor.load(run)
    with pytest.raises(ValueError, match=r"expected \(N, T, 2\)"):
        p.predict(np.zeros((3, 8)))
    with pytest.raises(ValueError, match="fps is required"):
        p.predict(pd.DataFrame({"frame": [0], "agent": [1], "x": [0.0], "y": [0.0]}))
    with pytest.raises(ValueError, match=r"missing column\(s\) \['y'\]"):
        p.predict(pd.DataFrame({"frame": [0], "agent": [1], "x": [0.0]}), fps=2.5)
    bad = pd.DataFrame({"frame": [0, 1], "agent": [1, 1], "x": [0.0, float("nan")], "y": [0.0, 1.0]})
    with pytest.raises(ValueError, match="row 3: column 'x' is not a finite number"):
        p.predict(bad, fps=2.5)
    back = pd.DataFrame({"frame": [2, 1], "agent": [1, 1], "x": [0.0, 1.0], "y": [0.0, 1.0]})
    with pytest.raises(ValueError, match="not strictly increasing"):
        p.predict(back, fps=2.5)
    for fps in (0.0, -2.5, float("nan")):
        with pytest.raises(ValueError, match="expected a positive frame rate"):
            p.predict(back, fps=fps)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ValueError, match=r"empty\.csv: not a readable frame,agent,x,y CSV"):
        p.predict(empty, fps=2.5)
    pixels = np.cumsum(np.full((2, 8, 2), 40.0), axis=1)  # 100 px/s-like steps
    p.predict(pixels, samples=2, seed=0)
    assert "look like pixel coordinates" in caplog.text


def test_online_predictor_follows_and_drops_agents(run):
    from bitrap.predictor import OnlinePredictor

    online = OnlinePredictor(Predictor.load(run), samples=4, timeout=1.0)
    out = None
    for step in range(10):
        t = 0.4 * step
        dets = {"walker": (0.5 * step, 0.0)}
        if step < 3:
            dets["leaver"] = (0.0, 0.3 * step)
        out = online.update(t, dets)
        if step == 0:
            assert out.agent_ids == [] and set(out.skipped) == {"walker", "leaver"}
    assert out.agent_ids == ["walker"] and "leaver" not in online.agents  # dropped after the timeout
    assert out.futures.shape == (1, 4, 12, 2)
    with pytest.raises(ValueError, match="not after its last detection"):
        online.update(0.0, {"walker": (0.0, 0.0)})


def test_cli_predict_csv_npz_and_plot(run, tmp_path, capsys):
    from bitrap.cli import main

    rng = np.random.default_rng(0)
    rows = [(f, a, 0.5 * f + a, 0.1 * f * a + rng.normal(0, 0.01)) for a in range(5) for f in range(10)]
    csv = tmp_path / "tracks.csv"
    pd.DataFrame(rows, columns=["frame", "agent", "x", "y"]).to_csv(csv, index=False)
    out = tmp_path / "preds.csv"
    assert main(["predict", "--model", str(run), "--tracks", str(csv), "--fps", "2.5", "--samples", "3",
                 "--out", str(out), "--plot", str(tmp_path / "p.png")]) == 0
    pred = pd.read_csv(out)
    assert list(pred.columns) == ["frame", "agent", "sample", "x", "y"] and len(pred) == 5 * 3 * 12
    assert pred["frame"].min() == 10 and pred["frame"].max() == 21  # continues after the last frame 9
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert main(["predict", "--model", str(run), "--tracks", str(csv), "--out", str(tmp_path / "p.npz")]) == 0
    z = np.load(tmp_path / "p.npz")
    assert z["futures"].shape == (5, 20, 12, 2) and list(z["agent_ids"]) == ["0", "1", "2", "3", "4"]
    assert main(["predict", "--model", str(run), "--tracks", str(csv), "--out", str(tmp_path / "p.txt")]) == 2
    assert "expected a .csv or .npz" in capsys.readouterr().err
    # the output name is checked before the model is even looked for
    assert main(["predict", "--model", str(tmp_path / "nowhere"), "--tracks", str(csv), "--out", "p.txt"]) == 2
    assert "expected a .csv or .npz" in capsys.readouterr().err
    assert main(["predict", "--model", str(run), "--tracks", str(csv), "--out", str(out), "--device", "gpu"]) == 2
    assert "--device 'gpu': expected auto, cpu, cuda or cuda:N" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["predict", "--model", str(run), "--tracks", str(csv), "--out", str(out), "--samples", "0"])
    assert "--samples: 0: expected a positive integer" in capsys.readouterr().err


def test_box_models_are_refused_by_the_bird_eye_predictor(tmp_path):
    from bitrap.checkpoint import save_checkpoint
    from bitrap.config import load_config
    from bitrap.models import build_model

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "jaad" / "bitrap_np.yaml",
                      ["model.hidden=16", "model.decoder_input=16", "model.latent=4", "model.future_hidden=8",
                       "model.mlp=[8]"])
    save_checkpoint(tmp_path / "checkpoints", "best", build_model(cfg.model, cfg.data.t_fut), cfg, {"dt": 1 / 30})
    with pytest.raises(ValueError, match=r"a first-person box model \(data.source='jaad'\)"):
        Predictor.load(tmp_path)
