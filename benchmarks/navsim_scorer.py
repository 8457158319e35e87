"""Speed of the navsim path scorer, in ms per scene, on real univ scenes; no training needed.

Draws 2000 futures for the windows of the univ test frames kept by ``--max-scenes`` with the
shipped models (``eth-ucy-np``, ``eth-ucy-gmm``: trained on every scene's train part, so the
numbers are timings, not results), then runs :func:`bitrap.navsim.simulate` (100 paths x 5
repeats per scene, per-step KDE) with eager and with compiled kernels, and optionally with an
older copy of the module (``--reference``) to compare against. Each variant must give the same
SPCR, AUC and AP on every repeat as the first one run.

    git show c1a9a88:bitrap/navsim.py > /tmp/navsim_c1a9a88.py
    BITRAP_DATA=../shared/data python benchmarks/navsim_scorer.py --reference /tmp/navsim_c1a9a88.py \
        > benchmarks/navsim_scorer.txt
"""

import argparse
import importlib.util
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from bitrap import navsim
from bitrap.checkpoint import load_model
from bitrap.data import load_split
from bitrap.evaluate import sample_futures

parser = argparse.ArgumentParser()
parser.add_argument("--models", default="eth-ucy-np,eth-ucy-gmm")
parser.add_argument("--scene", default="univ")
parser.add_argument("--max-scenes", type=int, default=300)
parser.add_argument("--reference", help="path of an older bitrap/navsim.py to time beside this one")
args = parser.parse_args()
torch.set_num_threads(2)

variants = [("this module, eager", navsim, {}), ("this module, torch.compile", navsim, {"compiled": True})]
if args.reference:
    spec = importlib.util.spec_from_file_location("navsim_reference", args.reference)
    reference = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = reference  # its dataclasses look themselves up there
    spec.loader.exec_module(reference)
    variants.insert(0, (f"reference ({args.reference})", reference, {}))

cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")),
           platform.machine()) if Path("/proc/cpuinfo").exists() else platform.machine()
print(f"# navsim scorer, {args.scene}, {cpu}, {torch.get_num_threads()} torch threads, torch {torch.__version__}")
print("model | scorer | scenes | neighbours per scene | ms per scene | SPCR % | AUC | AP-40 "
      "| same metrics, every repeat, as the first")
for name in args.models.split(","):
    model, cfg, _ = load_model(name)
    cfg.data.scene = args.scene
    windows = load_split(cfg.data, "test", 0)
    scenes = navsim.find_scenes(windows, args.max_scenes)
    key = np.char.add(np.char.add(windows.file.astype(str), "#"), windows.frame.astype(str))
    groups = [m for m in (np.flatnonzero(key == k) for k in np.unique(key)) if len(m) > 1]
    print(f"# {name}: every {navsim.group_stride(groups, args.max_scenes)}th of {len(groups)} frame groups")
    needed = np.unique(np.concatenate([[s.robot for s in scenes]] + [s.neighbours for s in scenes]))
    pred = np.zeros((len(windows), 2000, windows.t_fut, 2), np.float32)
    pred[needed] = sample_futures(model, windows.subset(needed), 2000, 0, batch_size=16, precision="bf16")
    if any(kw.get("compiled") for _, _, kw in variants):  # compile outside the timing
        navsim.simulate(windows, pred, n_paths=5, repeats=1, progress=False, scenes=scenes[:2], compiled=True)
    first = None
    for label, module, kw in variants:
        t0 = time.perf_counter()
        r = module.simulate(windows, pred, progress=False, scenes=scenes, **kw)
        ms = 1000 * (time.perf_counter() - t0) / len(scenes)
        metrics = [rep[k] for rep in r["per_repeat"] for k in ("spcr", "spcr_random", "auc", "ap40")]
        first = first or metrics
        neighbours = np.mean([len(s.neighbours) for s in scenes])
        means = " | ".join(f"{100 * r[k]['mean']:.2f}" for k in ("spcr", "auc", "ap40"))
        print(f"{name} | {label} | {len(scenes)} | {neighbours:.1f} | {ms:.1f} | {means} | {metrics == first}")
