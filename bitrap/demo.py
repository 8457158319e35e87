"""``bitrap demo``: the whole pipeline offline on simulated junction walkers, in a minute or two on a laptop CPU.

Trains BiTraP-NP briefly on the built-in simulator, evaluates best-of-20 ADE/FDE on held-out
walkers against constant velocity, writes ``metrics.json`` and ``samples.png``. Then the shipped
``eth-ucy-np`` model (trained on ETH-UCY only) predicts the same walkers through the
:class:`~bitrap.predictor.Predictor` API, written to ``shipped.png``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from bitrap.config import Config, load_config
from bitrap.data import load_split
from bitrap.evaluate import sample_futures
from bitrap.metrics import ade_fde, constant_velocity
from bitrap.plot import plot_samples
from bitrap.train import fit


def demo_config(seed: int = 0, steps: int = 600, agents: int = 500) -> Config:
    """The demo's config: simulator data, a narrower BiTraP-NP, ``steps`` training steps."""
    return load_config(None, [
        "data.source=simulator", f"data.sim_agents={agents}", f"run.seed={seed}", "data.min_history=8",
        "model.hidden=128", "model.decoder_input=64", "optim.batch_size=64", "optim.epochs=1000",
        f"run.max_steps={steps}", "optim.kl_center=100", "optim.kl_width=30", "optim.lr_decay=0.998",
        "run.val_max_windows=1000",  # validation only picks the checkpoint; all 3500 cost as much as training
    ])


def run_demo(out: str | Path = "runs/demo", seed: int = 0, steps: int = 600, progress: bool = True) -> dict:
    """Train, evaluate against constant velocity, plot; returns the metrics written to metrics.json."""
    out = Path(out)
    if (out / "checkpoints" / "last.json").exists():
        import shutil

        shutil.rmtree(out)  # the demo always starts fresh
    t0 = time.perf_counter()
    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))
    cfg = demo_config(seed, steps)
    fit(cfg, out, progress=progress)
    from bitrap.checkpoint import load_model

    model, cfg, meta = load_model(out)
    test = load_split(cfg.data, "test", seed)
    pred = sample_futures(model, test, 20, seed)
    cv = constant_velocity(test.obs, test.t_fut)
    metrics = {"bitrap_np": ade_fde(pred, test.fut), "constant_velocity": ade_fde(cv, test.fut),
               "n_agents": len(test), "samples": 20, "train_steps": meta["step"], "seed": seed,
               "seconds": round(time.perf_counter() - t0, 1)}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    # Plot windows whose future turns (the multi-modal cases), spread over the test set.
    heading, travel = test.obs[:, -1] - test.obs[:, -2], test.fut[:, -1] - test.obs[:, -1]
    turn = np.abs(heading[:, 0] * travel[:, 1] - heading[:, 1] * travel[:, 0]) > 1.0  # 2-d cross product
    idx = np.flatnonzero(turn)[::max(1, turn.sum() // 6)][:6]
    plot_samples(test.obs[idx], test.fut[idx], pred[idx], out / "samples.png",
                 "BiTraP-NP on simulated junction walkers (held out): 20 samples",
                 baseline=cv[idx, 0])
    shipped = _shipped_on(test, idx, out, seed)
    if shipped is not None:
        metrics["shipped_eth_ucy_np"] = shipped
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    print(f"BiTraP-NP best-of-20  ADE {metrics['bitrap_np']['ade']:.3f} m  FDE {metrics['bitrap_np']['fde']:.3f} m")
    print(f"constant velocity     ADE {metrics['constant_velocity']['ade']:.3f} m  "
          f"FDE {metrics['constant_velocity']['fde']:.3f} m")
    if shipped is not None:
        print(f"shipped eth-ucy-np    ADE {shipped['ade']:.3f} m  FDE {shipped['fde']:.3f} m  (trained on ETH-UCY "
              f"only, never saw the simulator; {out / 'shipped.png'})")
    print(f"{len(test)} held-out windows; {metrics['seconds']:.0f} s; wrote {out / 'metrics.json'} and "
          f"{out / 'samples.png'}")
    return metrics


def _shipped_on(test, idx: np.ndarray, out: Path, seed: int) -> dict | None:
    """Best-of-20 ADE/FDE of the shipped ``eth-ucy-np`` on the simulated test walkers, plus a plot."""
    from bitrap.predictor import Predictor
    from bitrap.shipped import shipped_path

    if shipped_path("eth-ucy-np") is None:
        return None
    res = Predictor.load("eth-ucy-np").predict(test.obs.astype(np.float64), samples=20, seed=seed)
    plot_samples(test.obs[idx], test.fut[idx], res.futures[idx], out / "shipped.png",
                 "shipped eth-ucy-np (trained on ETH-UCY only) on the same walkers: 20 samples")
    return ade_fde(res.futures, test.fut)
