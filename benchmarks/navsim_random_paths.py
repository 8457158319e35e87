"""Share of random candidate paths that collide, per scene and control-point reading (no model).

The collision labels of the navigation simulation depend only on the paths and the neighbours'
ground truth, so this share can be compared with the paper's "random" SPCR without predicting.

    BITRAP_DATA=../shared/data python benchmarks/navsim_random_paths.py > benchmarks/navsim_random_paths.txt
"""

import numpy as np

from bitrap.config import DataConfig
from bitrap.data import load_split
from bitrap.navsim import bezier_paths, collision_labels, find_scenes

PAPER_RANDOM = {"eth": 0.6, "hotel": 0.4, "univ": 8.5, "zara1": 2.4, "zara2": 6.1}

print("scene | scenes | control | colliding random paths | collided : free | paper random SPCR")
for scene in ("eth", "hotel", "zara1", "zara2"):
    w = load_split(DataConfig(scene=scene), "test")
    scenes = find_scenes(w)
    for control in ("box", "corridor"):
        rng = np.random.default_rng(0)
        labels = np.concatenate([collision_labels(bezier_paths(w.obs[s.robot, -1].astype(float),
                                                               w.fut[s.robot, -1].astype(float), 100, rng,
                                                               w.t_fut, control=control), w.fut[s.neighbours])
                                 for s in scenes])
        free = (~labels).sum() / max(labels.sum(), 1)
        print(f"{scene} | {len(scenes)} | {control} | {100 * labels.mean():.2f} % | 1 : {free:.0f} | "
              f"{PAPER_RANDOM[scene]} %")
