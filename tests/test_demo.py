"""The embedded default: a real short training on simulated walkers, then its evaluation."""

import json
import os

import pytest
import torch

from bitrap.demo import run_demo


@pytest.fixture
def demo_threads():
    """The demo's own thread count (up to 2) instead of the suite's single thread (conftest.py)."""
    before = torch.get_num_threads()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    yield
    torch.set_num_threads(before)


def test_demo_trains_and_beats_constant_velocity(tmp_path, demo_threads):
    out = tmp_path / "demo"
    m = run_demo(out, seed=0, steps=400, progress=False)
    losses = [json.loads(line)["train_loss"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert losses[-1] < 0.5 * losses[0], losses  # the loss must fall
    ours, cv = m["bitrap_np"], m["constant_velocity"]
    assert ours["ade"] < 0.75 * cv["ade"] and ours["fde"] < 0.65 * cv["fde"], m  # by a wide margin
    assert json.loads((out / "metrics.json").read_text()) == m
    assert (out / "samples.png").stat().st_size > 20_000
    log = (out / "log.txt").read_text()
    assert "875 validation windows (every 4th of 3500)" in log  # run.val_max_windows=1000 of the demo
