"""Why BiTraP-GMM's most-likely FDE (FDE-ML) is poor: how informative is the prior over components?

For each honest-protocol leave-one-out GMM run (checkpoint chosen on validation), on every n-th test
window (at most ~2000 per scene), compare end-point errors of several single-path readings of the
prior mixture, all with mean feedback in the decoder (as ``BiTraPGMM.mixture``):

- top weight: the highest-weight component's integrated mean (our FDE-ML, Trajectron++'s reading);
- density mode: the component whose mean end point has the highest mixture density;
- mixture mean: the weight-averaged mean end point;
- oracle: the component nearest the truth (a lower bound, uses the ground truth);
- constant velocity.

Also the prior entropy (nats; uniform over 25 components is 3.22) and the ratio of predicted to true
displacement length (top-weight component).

    BITRAP_DATA=../shared/data python benchmarks/gmm_most_likely.py > benchmarks/gmm_most_likely.txt
"""

import sys

import numpy as np
import torch

from bitrap.checkpoint import load_model
from bitrap.data import load_split
from bitrap.models import gaussian as G

RUNS = "runs/reproduce/eth_ucy/bitrap_gmm-honest/seed0"
MAX_WINDOWS = 2000


def scene_test_windows(run_dir: str):
    """(model in eval mode, subsampled test windows, their batch), or None if the run is missing."""
    try:
        model, cfg, _ = load_model(run_dir)
    except FileNotFoundError as err:
        print(f"{run_dir}: skipped ({err})", file=sys.stderr)
        return None
    model.eval()
    w = load_split(cfg.data, "test", seed=cfg.run.seed)
    w = w.subset(np.arange(0, len(w), -(-len(w) // MAX_WINDOWS)))
    return model, w, w.batch(slice(0, len(w)), "cpu")


torch.set_num_threads(2)
print("scene | windows scored | prior entropy | top weight | FDE top weight | FDE density mode | "
      "FDE mixture mean | FDE oracle component | FDE constant velocity | length ratio (top weight)")
for scene in ("eth", "hotel", "univ", "zara1", "zara2"):
    loaded = scene_test_windows(f"{RUNS}/{scene}")
    if loaded is None:
        continue
    model, w, b = loaded
    with torch.no_grad():
        m = model.mixture(b.x, b.obs_len)
    truth = torch.as_tensor(w.fut[:, -1]).float() - b.last_pos.float()  # (N, 2) residual end point
    pi = m.log_pi.exp()  # (N, C)
    ends = m.pos_mu[:, :, -1]  # (N, C, 2)
    rows = torch.arange(len(w))
    top = m.log_pi.argmax(-1)
    mode = G.densest_component(m.log_pi, ends, m.pos_cov[:, :, -1])  # as most_likely(rule="density")

    def fde(points: torch.Tensor, truth: torch.Tensor = truth) -> float:
        return float((points - truth).norm(dim=-1).mean())

    cv = torch.as_tensor((w.obs[:, -1] - w.obs[:, -2]) * w.t_fut).float()
    entropy = float(-(pi * m.log_pi).sum(-1).mean())
    ratio = float(ends[rows, top].norm(dim=-1).mean() / truth.norm(dim=-1).mean())
    oracle = float((ends - truth[:, None]).norm(dim=-1).min(1).values.mean())
    print(f"{scene} | {len(w)} | {entropy:.2f} | {float(pi.max(-1).values.mean()):.3f} | {fde(ends[rows, top]):.3f} | "
          f"{fde(ends[rows, mode]):.3f} | {fde((pi[..., None] * ends).sum(1)):.3f} | {oracle:.3f} | "
          f"{fde(cv):.3f} | {ratio:.2f}", flush=True)

# The same length ratio for BiTraP-NP (mean of 200 samples), to tell a GMM-head effect from a data one.
print("\nBiTraP-NP (honest, seed 0) | windows scored | length ratio (mean of 200 samples) | FDE of that mean")
for scene in ("eth", "hotel", "univ", "zara1", "zara2"):
    loaded = scene_test_windows(f"runs/reproduce/eth_ucy/bitrap_np-honest/seed0/{scene}")
    if loaded is None:
        continue
    model, w, b = loaded
    truth = torch.as_tensor(w.fut[:, -1]).float() - b.last_pos.float()
    with torch.no_grad():
        mean_end = model(b.x, b.obs_len, samples=200, generator=torch.Generator().manual_seed(0)).traj[:, :, -1].mean(1)
    print(f"{scene} | {len(w)} | {float(mean_end.norm(dim=-1).mean() / truth.norm(dim=-1).mean()):.2f} | "
          f"{float((mean_end - truth).norm(dim=-1).mean()):.3f}", flush=True)
