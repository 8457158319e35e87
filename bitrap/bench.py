"""``bitrap bench``: speed figures on this machine, written to docs/benchmarks.md (+ .json).

All timings are medians over ``repeats`` runs after warm-up, with ``threads`` torch threads.
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from bitrap.config import Config
from bitrap.data.batch import TrajBatch
from bitrap.device import autocast
from bitrap.models import build_model


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _median_ms(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def _random_batch(b: int, t_obs: int = 8, t_fut: int = 12) -> TrajBatch:
    g = torch.Generator().manual_seed(0)
    return TrajBatch(torch.randn(b, t_obs, 6, generator=g), torch.randn(b, t_fut, 2, generator=g),
                     torch.full((b,), t_obs), torch.zeros(b, 2), 0.4)


def train_step_ms(cfg: Config, precision: str, repeats: int) -> float:
    """Median ms of one optimiser step (forward, loss, backward, clip, Adam) at cfg's batch and K."""
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    batch = _random_batch(cfg.optim.batch_size)
    dev = torch.device("cpu")
    state = {"step": 0}

    def step():
        with autocast(dev, precision):
            loss = model.loss(batch, state["step"], cfg.optim)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_value_(model.parameters(), 1.0)
        opt.step()
        state["step"] += 1

    return _median_ms(step, repeats)


def inference_ms(cfg: Config, agents: int, samples: int, precision: str, repeats: int) -> float:
    """Median ms to sample ``samples`` futures for each of ``agents`` agents (encoder included)."""
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    batch = _random_batch(agents)
    dev = torch.device("cpu")

    @torch.no_grad()
    def run():
        with autocast(dev, precision):
            model(batch.x, batch.obs_len, samples=samples)

    return _median_ms(run, repeats)


def online_update_ms(threads: int, repeats: int, agents: int = 50) -> float:
    """Median ms of one OnlinePredictor.update for ``agents`` walkers (untrained BiTraP-NP)."""
    from bitrap.predictor import OnlinePredictor, Predictor

    torch.set_num_threads(threads)
    cfg = Config()
    torch.manual_seed(0)
    online = OnlinePredictor(Predictor(build_model(cfg.model), cfg, dt=0.4), samples=20)
    rng = np.random.default_rng(0)
    start, vel = rng.uniform(-10, 10, (agents, 2)), rng.normal(0, 1, (agents, 2))
    state = {"t": 0}

    def update():
        t = 0.4 * state["t"]
        online.update(t, {i: tuple(start[i] + vel[i] * t) for i in range(agents)})
        state["t"] += 1

    for _ in range(8):  # fill the histories
        update()
    return _median_ms(update, repeats, warmup=0)


def run_bench(out: Path = Path("docs/benchmarks.md"), threads: int = 2, repeats: int = 20) -> dict:
    """Measure and write the benchmark tables; returns the raw figures."""
    torch.set_num_threads(threads)
    base = Config()
    results: dict = {"machine": {"cpu": _cpu_name(), "threads": threads, "torch": torch.__version__,
                                 "python": platform.python_version()}, "train_step_ms": {}, "inference_ms": {}}
    rows_train = []
    settings = [("bitrap_np", "goal", "BiTraP-NP, decode only the goal-selected sample (ours; same gradients)"),
                ("bitrap_np", "separate", "BiTraP-NP, decode all K samples (the official cost)"),
                ("bitrap_gmm", "goal", f"BiTraP-GMM, all {base.model.components} components enumerated")]
    for variant, bom, label in settings:
        for precision in ("fp32", "bf16"):
            cfg = Config()
            cfg.model.variant, cfg.model.best_of_many = variant, bom
            ms = train_step_ms(cfg, precision, max(5, repeats // 2))
            results["train_step_ms"][f"{variant}_{bom}_{precision}"] = ms
            rows_train.append(f"| {label} | {precision} | {ms:.0f} |")
    rows_inf = []
    for variant in ("trap_np", "bitrap_np", "bitrap_gmm", "bitrap_d"):
        cfg = Config()
        cfg.model.variant = variant
        for agents, samples in ((1, 20), (1, 2000), (256, 20)):
            if variant == "bitrap_d" and samples != 20:
                continue
            # Small problems can run faster on one thread (less OpenMP overhead): measure both.
            for n_threads in sorted({1, threads}) if agents * samples <= 20 else (threads,):
                torch.set_num_threads(n_threads)
                for precision in ("fp32", "bf16"):
                    reps = repeats if agents * samples <= 2000 else max(5, repeats // 4)
                    ms = inference_ms(cfg, agents, samples, precision, reps)
                    key = f"{variant}_{agents}x{samples}_{precision}_t{n_threads}"
                    results["inference_ms"][key] = ms
                    thr = agents * samples / ms * 1000
                    rows_inf.append(f"| {variant} | {agents} | {samples if variant != 'bitrap_d' else 1} | "
                                    f"{n_threads} | {precision} | {ms:.1f} | {thr:,.0f} |")
            torch.set_num_threads(threads)
    online = online_update_ms(threads, repeats)
    results["online_update_ms"] = online
    m = results["machine"]
    text = "\n".join([
        "# Benchmarks",
        "",
        f"Command: `bitrap bench --threads {threads} --repeats {repeats}`  ",
        f"Machine: {m['cpu']}, {threads} torch threads, torch {m['torch']}, Python {m['python']}. "
        "Medians after warm-up; this machine is noisy (±20–40 %), so compare rows of one run.",
        "",
        f"## Training step (batch {base.optim.batch_size}, K = {base.model.k_train}, hidden {base.model.hidden}, "
        "12 future steps, Adam, clipping)",
        "",
        "| model and training decode | precision | ms / step |",
        "|---|---|---|",
        *rows_train,
        "",
        "## Inference (encoder + prior + goals + decoder, random inputs)",
        "",
        "| model | agents | samples | threads | precision | ms | trajectories / s |",
        "|---|---|---|---|---|---|---|",
        *rows_inf,
        "",
        "## OnlinePredictor update (BiTraP-NP, 50 agents with 8 steps of history, 20 samples each)",
        "",
        f"{online:.1f} ms per `update` (median), {threads} threads, fp32: resampling, features, prediction.",
        "",
    ])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps(results, indent=2))
    print(text)
    return results
