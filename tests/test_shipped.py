"""Shipped fp16 models: the packaging round trip, and the two models that ship with bitrap."""

import json

import numpy as np
import pytest
from safetensors.torch import load_file

from bitrap import shipped
from bitrap.checkpoint import load_model
from bitrap.config import DataConfig
from bitrap.data import load_split
from bitrap.evaluate import sample_futures
from bitrap.predictor import Predictor

SHIPPED = ("eth-ucy-np", "eth-ucy-gmm", "eth-ucy-np-small")


@pytest.fixture
def tiny_run(tiny_np_run):
    return tiny_np_run


def test_ship_run_writes_fp16_weights_card_and_loads_by_name(tiny_run, tmp_path, monkeypatch):
    path = shipped.ship_run(tiny_run, "tiny", tmp_path, trained_by="bitrap train X")
    assert {v.dtype for v in load_file(str(path)).values()} == {__import__("torch").float16}
    card = json.loads(path.with_suffix(".json").read_text())["card"]
    assert card["trained_by"] == "bitrap train X" and card["weights_dtype"] == "float16"
    assert card["val_windows"] > 0 and 0 < card["val_fp16"]["ade"] < 10
    assert "research" in (tmp_path / "tiny.md").read_text()

    monkeypatch.setattr(shipped, "WEIGHTS_DIR", tmp_path)
    assert shipped.shipped_names() == ["tiny"]
    by_name = Predictor.load("tiny")
    full = Predictor.load(tiny_run)
    obs = load_split(full.cfg.data, "test", 0).obs[:16].astype(np.float64)
    a = by_name.predict(obs, samples=5, seed=1).futures
    b = full.predict(obs, samples=5, seed=1).futures
    assert np.abs(a - b).max() < 0.05  # fp16 rounding of the weights only


def test_unknown_model_name_lists_the_shipped_ones():
    with pytest.raises(FileNotFoundError, match="shipped models: .*eth-ucy-np"):
        Predictor.load("no-such-model")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_model_loads_offline_and_predicts_forward(name):
    p = Predictor.load(name)
    card = json.loads(shipped.shipped_path(name).with_suffix(".json").read_text())["card"]
    assert card["protocol"] == "honest" and card["scene"] == "all" and "research" in card["licence"]
    # A walker at 1.2 m/s along +x for 8 steps: the sampled futures keep going roughly that way.
    t = np.arange(8) * p.dt
    obs = np.stack([1.2 * t + 3.0, np.full(8, -2.0)], -1)[None]
    out = p.predict(obs, samples=20, seed=0)
    assert out.futures.shape == (1, 20, 12, 2) and np.isfinite(out.futures).all()
    end = out.goals[0].mean(0) - obs[0, -1]
    assert 2.0 < end[0] < 9.0 and abs(end[1]) < 2.0, end  # 12 steps x 0.48 m = 5.8 m straight ahead


def test_shipped_models_fit_the_size_budget():
    total = sum(shipped.shipped_path(n).stat().st_size for n in SHIPPED)
    assert total <= 8 * 1024 * 1024, total


def test_predictor_equals_eval_on_real_eth_ucy_test_windows(data_root):
    model, cfg, _ = load_model("eth-ucy-np")
    w = load_split(DataConfig(root=str(data_root), scene="hotel"), "test")
    w = w.subset(np.arange(0, len(w), 7))
    ref = sample_futures(model, w, 20, seed=5)
    out = Predictor.load("eth-ucy-np").predict(w.obs.astype(np.float64), samples=20, seed=5)
    np.testing.assert_allclose(out.futures, ref, atol=1e-4)
