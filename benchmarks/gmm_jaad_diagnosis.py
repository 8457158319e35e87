"""What a BiTraP-GMM checkpoint on JAAD predicts, on every 14th validation window (never test).

For each run directory and checkpoint: best-of-20 box ADE, the ADE of the most-likely path (top
component, mean velocities) against predicting no motion, how the most-likely displacement at 1.5 s
follows the true one (correlation and slope on x1), the spread of the 20 samples, the prior's
entropy, the velocity sigmas (and the share at the floor) and how far apart the components' mean
end points are.

    BITRAP_DATA=../shared/data python benchmarks/gmm_jaad_diagnosis.py RUN[:CHECKPOINT] ... \\
        > benchmarks/gmm_jaad_diagnosis.txt
"""

import sys

import numpy as np
import torch

from bitrap.checkpoint import load_model
from bitrap.data import load_split
from bitrap.evaluate import most_likely_paths, sample_futures

torch.set_num_threads(1)
for arg in sys.argv[1:]:
    run, _, name = arg.partition(":")
    model, cfg, meta = load_model(run, name or "best")
    model.eval()
    windows = load_split(cfg.data, "val", 0)
    w = windows.subset(np.arange(0, len(windows), 14))
    gt, last = w.fut, w.obs[:, -1]
    pred = sample_futures(model, w, 20, 0, batch_size=32, precision="fp32", progress=False)  # (N, 20, 45, 4) px
    ml = most_likely_paths(model, w)[:, 0]  # (N, 45, 4) px
    ade = np.linalg.norm(pred - gt[:, None], axis=-1).mean(-1)  # (N, 20)
    d_gt, d_ml = gt[:, -1, 0] - last[:, 0], ml[:, -1, 0] - last[:, 0]
    with torch.no_grad():
        b = w.batch(slice(0, len(w)))
        m = model.mixture(b.x, b.obs_len)  # model units (image fractions)
        pi = m.log_pi.exp()
        entropy = float((-(pi * m.log_pi).sum(1)).mean())
        sigma = torch.sqrt(torch.diagonal(m.vel_cov, dim1=-2, dim2=-1)) / cfg.model.output_unit  # mixture unit
        at_floor = float((sigma.log() < cfg.model.log_sigma_min + 1e-3).float().mean())
        ends = (m.pos_mu[:, :, -1, 0] * 1920).std(1)  # px across components
    print(f"{run}:{name or 'best'} (epoch {meta.get('epoch')}, {len(w)} val windows, input {cfg.data.box_features}, "
          f"unit {cfg.model.output_unit}, log-sigma floor {cfg.model.log_sigma_min})")
    ade_ml, ade_still = np.linalg.norm(ml - gt, axis=-1).mean(), np.linalg.norm(gt - last[:, None], axis=-1).mean()
    print(f"  best-of-20 box ADE {ade.min(1).mean():.1f} px | most-likely path ADE {ade_ml:.1f} px "
          f"| no motion {ade_still:.1f} px")
    print(f"  most-likely x1 displacement at 1.5 s against the truth: correlation {np.corrcoef(d_gt, d_ml)[0, 1]:.2f}, "
          f"slope {np.polyfit(d_gt, d_ml, 1)[0]:.2f}")
    spread = np.median(pred[:, :, -1, 0].std(1))
    print(f"  sample spread at 1.5 s (median std of centre x over 20 samples) {spread:.1f} px "
          f"| prior entropy {entropy:.2f} (uniform {np.log(pi.shape[1]):.2f}) | velocity sigmas at the floor "
          f"{100 * at_floor:.0f} % | spread of component end points (median std, x) {float(ends.median()):.1f} px")
