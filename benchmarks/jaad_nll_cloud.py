"""Why BiTraP-NP's KDE-NLL on JAAD sits near the clip: the shape of its 4-d sample cloud.

For each run: about ``--agents`` test windows (every n-th), 2000 samples, the run's precision,
seed 0. At a few future frames: the KDE-NLL (as ``bitrap eval --nll``), the share of windows
clipped at -20, the median over windows of the square roots of the sample covariance's
eigenvalues (px, smallest first), and the median / 90th percentile of the ground truth's squared
Mahalanobis distance from the samples' mean under that covariance (a calibrated 4-d Gaussian
gives a median of about 3.4 and a 90th percentile of about 7.8). A cloud that is thin in some
direction of the 4-d box space puts almost no density on a truth that is off that thin direction,
and the clip decides its score however close the truth is in pixels.

    BITRAP_DATA=../shared/data python benchmarks/jaad_nll_cloud.py RUN_DIR ... > benchmarks/jaad_nll_cloud.txt
"""

import argparse

import numpy as np
import torch

from bitrap.checkpoint import load_model
from bitrap.data import load_split
from bitrap.evaluate import every_nth, sample_futures
from bitrap.kde import kde_nll_per_agent, nll_summary

FRAMES = (1, 5, 15, 30, 45)


def report(run: str, agents: int) -> list[str]:
    model, cfg = load_model(run)[:2]
    stride, windows = every_nth(load_split(cfg.data, "test", seed=cfg.run.seed), agents)
    pred = sample_futures(model, windows, 2000, seed=0, batch_size=16, precision=cfg.run.precision)  # (N, 2000, T, 4)
    nll = kde_nll_per_agent(pred, windows.fut)  # (N, T)
    summary = nll_summary(nll)
    head = (f"{cfg.model.variant} ({run}; every {stride}th test window, {len(windows)}): "
            f"ANLL {summary['anll']:.2f}, FNLL {summary['fnll']:.2f}, share clipped {summary['nll_clipped']:.3f}")
    rows = [head, "", "| frame | KDE-NLL | share clipped | sqrt eigenvalues (px) | Mahalanobis^2 median / 90 % |",
            "|---|---|---|---|---|"]
    for frame in FRAMES:
        t = frame - 1
        x = pred[:, :, t].astype(np.float64)  # (N, K, 4)
        centred = x - x.mean(1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", centred, centred) / (x.shape[1] - 1)  # (N, 4, 4)
        roots = np.sqrt(np.clip(np.linalg.eigvalsh(cov), 0, None))  # (N, 4), ascending
        off = windows.fut[:, t] - x.mean(1)  # (N, 4)
        maha = np.einsum("ni,ni->n", off, np.linalg.solve(cov, off[..., None])[..., 0])
        rows.append(f"| {frame} | {nll[:, t].mean():.1f} | {summary['nll_clipped_per_step'][t]:.2f} | "
                    + " / ".join(f"{v:.2f}" for v in np.median(roots, 0))
                    + f" | {np.median(maha):.1f} / {np.percentile(maha, 90):.1f} |")
    return rows + [""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--agents", type=int, default=100)
    args = parser.parse_args()
    torch.manual_seed(0)
    for run in args.runs:
        print("\n".join(report(run, args.agents)), flush=True)


if __name__ == "__main__":
    main()
