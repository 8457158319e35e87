"""Speed of the navsim path scorer, in ms per scene, on real univ scenes; no training needed.

Draws 2000 futures for the windows of the univ test frames kept by ``--max-scenes`` with the
shipped models (``eth-ucy-np``, ``eth-ucy-gmm``: trained on every scene's train part, so the
numbers are timings, not results), then runs :func:`bitrap.navsim.simulate` (100 paths x 5
repeats per scene, per-step KDE) with eager and with compiled kernels, and optionally with an
older copy of the module (``--reference``) to compare against. The last column is the largest
difference in AUC or AP-40 (fractions), over the repeats, between this module's compiled and eager
kernels: their scores agree to ~1e-15, so only paths whose scores tie to rounding can rank
differently (SPCR can move where the lowest scores tie). An older module that drew its tie-breaks from the paths'
generators draws other paths after the first tie, so its metrics are another realisation; its
exactness is checked instead on the same paths: the largest score difference over the first 30
scenes' 500 paths each.

    git show 6ed00fb:bitrap/navsim.py > /tmp/navsim_6ed00fb.py
    BITRAP_DATA=../shared/data python benchmarks/navsim_scorer.py --reference /tmp/navsim_6ed00fb.py \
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
      "| largest AUC / AP-40 difference from eager")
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
        metrics = np.array([[rep[k] for k in ("auc", "ap40")] for rep in r["per_repeat"]])
        same = "–"
        if module is navsim:
            first = metrics if first is None else first
            same = f"{np.abs(metrics - first).max():.1e}"
        neighbours = np.mean([len(s.neighbours) for s in scenes])
        means = " | ".join(f"{100 * r[k]['mean']:.2f}" for k in ("spcr", "auc", "ap40"))
        print(f"{name} | {label} | {len(scenes)} | {neighbours:.1f} | {ms:.1f} | {means} | {same}")
    if args.reference:  # the same paths through both scorers
        worst = 0.0
        for sc in scenes[:30]:
            start, goal = windows.obs[sc.robot, -1].astype(float), windows.fut[sc.robot, -1].astype(float)
            paths = navsim.bezier_paths(start, goal, 500, np.random.default_rng(sc.robot), windows.t_fut)
            new, old = (m.Clouds(pred[sc.neighbours]).scores(paths) for m in (navsim, reference))
            worst = max(worst, float(np.abs(new - old).max()))
        print(f"# {name}: largest |score difference| between this scorer and the reference, same paths "
              f"(30 scenes x 500 paths): {worst:.1e}")
