"""Why BiTraP-NP's KDE-NLL is high at the first future steps: spread of its samples against its error.

For each run: about ``--agents`` test windows (every n-th), 2000 samples, fp32, seed 0. Per future
step: the KDE-NLL (as ``bitrap eval --nll``), the share of windows whose log-density is clipped at
-20, the median over windows of the samples' standard deviation (mean of x and y), and the median
distance from the samples' mean to the truth. A step whose spread is far below its error is
over-confident: the KDE puts almost no mass on the truth and the clip decides the score.

    BITRAP_DATA=../shared/data python benchmarks/np_nll_early_steps.py RUN_DIR ... > benchmarks/np_nll_early_steps.txt
"""

import argparse

import numpy as np
import torch

from bitrap.checkpoint import load_model
from bitrap.data import load_split
from bitrap.evaluate import sample_futures
from bitrap.kde import NLL_CLIP, kde_nll_per_agent


def report(run: str, agents: int) -> list[str]:
    model, cfg = load_model(run)[:2]
    windows = load_split(cfg.data, "test", seed=cfg.run.seed)
    stride = max(1, -(-len(windows) // agents))
    windows = windows.subset(np.arange(0, len(windows), stride))
    pred = sample_futures(model, windows, 2000, seed=0)  # (N, 2000, T, 2), world frame
    nll = kde_nll_per_agent(pred, windows.fut)  # (N, T)
    spread = np.median(pred.std(axis=1).mean(-1), axis=0)
    error = np.median(np.linalg.norm(pred.mean(axis=1) - windows.fut, axis=-1), axis=0)
    clipped = (nll >= -NLL_CLIP - 1e-6).mean(0)
    name = f"{cfg.model.variant} {cfg.data.protocol} {cfg.data.scene}"
    head = f"{name} (every {stride}th test window, {len(windows)})"
    rows = [f"{head}: ANLL {nll.mean():.2f}, FNLL {nll[:, -1].mean():.2f}", "",
            "| step | " + " | ".join(str(t + 1) for t in range(nll.shape[1])) + " |",
            "|---|" + "---|" * nll.shape[1]]
    for label, values, fmt in (("KDE-NLL", nll.mean(0), "{:.1f}"), ("share clipped", clipped, "{:.2f}"),
                               ("sample std (m)", spread, "{:.3f}"), ("|mean - truth| (m)", error, "{:.3f}")):
        rows.append(f"| {label} | " + " | ".join(fmt.format(v) for v in values) + " |")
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
