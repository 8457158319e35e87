"""How many exact KDE evaluations the navsim scorer needs per path, this module against an older one.

The same univ scenes as ``navsim_scorer.py`` (every n-th frame group, ``--max-scenes``), the
shipped models' 2000 futures per window, 100 paths x 5 repeats per scene. Counts the rows passed
to ``Clouds._log_density`` (one row = one KDE at one way-point); a count, not a timing, so the
machine's load does not matter.

    git show 6ed00fb:bitrap/navsim.py > /tmp/navsim_6ed00fb.py
    BITRAP_DATA=../shared/data python benchmarks/navsim_exact_count.py --reference /tmp/navsim_6ed00fb.py \\
        > benchmarks/navsim_exact_count.txt
"""

import argparse
import importlib.util
import sys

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
parser.add_argument("--reference", help="path of an older bitrap/navsim.py")
args = parser.parse_args()
torch.set_num_threads(2)

modules = [("this module", navsim)]
if args.reference:
    spec = importlib.util.spec_from_file_location("navsim_reference", args.reference)
    reference = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = reference
    spec.loader.exec_module(reference)
    modules.insert(0, (f"reference ({args.reference})", reference))

print("model | scorer | scenes | paths scored | exact evaluations per path")
for name in args.models.split(","):
    model, cfg, _ = load_model(name)
    cfg.data.scene = args.scene
    windows = load_split(cfg.data, "test", 0)
    scenes = navsim.find_scenes(windows, args.max_scenes)
    needed = np.unique(np.concatenate([[s.robot for s in scenes]] + [s.neighbours for s in scenes]))
    pred = np.zeros((len(windows), 2000, windows.t_fut, 2), np.float32)
    pred[needed] = sample_futures(model, windows.subset(needed), 2000, 0, batch_size=16, precision="bf16")
    for label, module in modules:
        count = [0]
        exact = module.Clouds._log_density

        def counted(self, cloud, white_at, _exact=exact, _count=count):
            _count[0] += len(cloud)
            return _exact(self, cloud, white_at)

        module.Clouds._log_density = counted
        try:
            r = module.simulate(windows, pred, progress=False, scenes=scenes)
        finally:
            module.Clouds._log_density = exact
        paths = len(scenes) * r["paths_per_scene"] * r["repeats"]
        print(f"{name} | {label} | {len(scenes)} | {paths} | {count[0] / paths:.2f}")
