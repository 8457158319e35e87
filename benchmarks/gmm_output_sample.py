"""BiTraP-GMM sampling: the fed-back velocity draw against a fresh draw per step (same checkpoints).

At test time the GMM's backward GRU is fed a sampled velocity at every step. Which velocity goes
into the integrated path is a choice (``model.gmm_sample``):

- ``feedback``: the draw that was fed back (our tables before 2026-12-14);
- ``fresh``: a new draw from each step's Gaussian, independent of the one fed back (the official
  code's test-time ``rsample`` of the per-step distributions).

The loss does not depend on it (training enumerates the components with their Gaussians), so this
re-scores saved runs: best-of-20 ADE / FDE on the validation split first, then on test, seed 0
sampling. Each run's checkpoint was chosen on validation ADE with ``feedback`` sampling. Both
readings start from one seeded generator, but ``fresh`` takes a fourth noise tensor per batch, so
the two are paired on the first batch only; later batches also draw other components. For box runs
(JAAD, PIE) ADE / FDE are in pixels and each cell also gives box MSE 0.5 / 1.0 / 1.5 s, C-MSE, CF-MSE.

    BITRAP_DATA=../shared/data python benchmarks/gmm_output_sample.py RUN_DIR ... > benchmarks/gmm_output_sample.txt
"""

import sys
import time

from bitrap.checkpoint import load_model
from bitrap.data import BoxWindows, load_split
from bitrap.evaluate import sample_futures
from bitrap.metrics import ade_fde, box_errors
from bitrap.reproduce import BOX_KEYS


def main(runs: list[str]) -> None:
    print("| run | protocol | split | windows | feedback ADE / FDE | fresh ADE / FDE | seconds |")
    print("|---|---|---|---|---|---|---|")
    for run in runs:
        model, cfg, _ = load_model(run)
        for split in ("val", "test"):
            windows = load_split(cfg.data, split, seed=cfg.run.seed)
            t0 = time.perf_counter()
            cells = []
            for mode in ("feedback", "fresh"):
                model.cfg.gmm_sample = mode
                pred = sample_futures(model, windows, 20, seed=0, precision=cfg.run.precision)
                m = ade_fde(pred, windows.fut)
                cell = f"{m['ade']:.3f} / {m['fde']:.3f}"
                if isinstance(windows, BoxWindows):
                    b = box_errors(pred, windows.fut)
                    cell += "; " + " / ".join(f"{b[k]:.0f}" for k in BOX_KEYS)
                cells.append(cell)
            print(f"| {run} | {cfg.data.protocol} | {split} | {len(windows)} | {cells[0]} | {cells[1]} | "
                  f"{time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
