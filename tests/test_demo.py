"""The embedded default: a real short training on simulated walkers, then its evaluation."""

import json

from bitrap.demo import run_demo


def test_demo_trains_and_beats_constant_velocity(tmp_path):
    out = tmp_path / "demo"
    m = run_demo(out, seed=0, steps=400, progress=False)
    losses = [json.loads(line)["train_loss"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert losses[-1] < 0.5 * losses[0], losses  # the loss must fall
    ours, cv = m["bitrap_np"], m["constant_velocity"]
    assert ours["ade"] < 0.75 * cv["ade"] and ours["fde"] < 0.65 * cv["fde"], m  # by a wide margin
    assert json.loads((out / "metrics.json").read_text()) == m
    assert (out / "samples.png").stat().st_size > 20_000
