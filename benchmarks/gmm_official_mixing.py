"""BiTraP-GMM: what the official code's cross-agent mixing of the categorical draws does to the scores.

The official test code draws the K categorical z of a batch as a (K, B) tensor, each column from
agent b's prior, and then reshapes it to (B, K) without a transpose. Row b' then holds the flat
draws b'K ... b'K + K - 1, i.e. column (b'K + k') mod B: agent b' decodes its K samples with
components drawn from the priors of up to K *other* agents of its batch (with K >= B, from every
agent of the batch in turn). The issue asks us not to reproduce this, and ``bitrap`` does not
(``BiTraPGMM._draw_components`` reads each agent's uniforms against its own prior; tested in
``tests/models/test_gmm.py``). This script only measures how much the bug moves best-of-20 ADE /
FDE and the KDE-NLL, because the paper's GMM numbers were produced with it.

For each run directory: the test split (and validation first), best-of-20 ADE / FDE at sampling
seed 0 with our per-agent draws and with the official mixing, at several batch sizes (the mixing
depends on which agents share a batch). Our loader orders a file's windows by agent, then frame, so
a batch mostly holds one pedestrian's consecutive windows; the official loader (Trajectron++'s
dataset index, no shuffling at test, batch 128) orders them by scene, then timestep, then node, so a
batch holds the different pedestrians of neighbouring timesteps. ``--order time`` sorts the windows
by (file, frame, agent) before batching to mimic that; ``--order file`` keeps ours. Both readings
use the same noise tensors, so they differ only in which prior each uniform is read against.
``--nll N`` also scores the KDE-NLL (2000 samples, batch 24 as the official code) on every n-th
test window, at most N agents (the subsample of ``bitrap reproduce --nll-max-agents``).

    BITRAP_DATA=../shared/data python benchmarks/gmm_official_mixing.py RUN_DIR ... > benchmarks/gmm_official_mixing.txt
"""

import argparse
import time
import types

import numpy as np
import torch
from torch import Tensor

from bitrap.checkpoint import load_model
from bitrap.data import TrajWindows, load_split
from bitrap.evaluate import every_nth, kde_nll_of_model, sample_futures
from bitrap.metrics import ade_fde


def official_mixing(self, log_pi: Tensor, u: Tensor) -> Tensor:
    """The official draw: (K, B) from each column's own prior, then reshaped (not transposed) to (B, K)."""
    b, k = u.shape
    u_kb = u.reshape(k, b)  # the same iid uniforms, laid out as the official (K, B) tensor
    comp_kb = type(self)._draw_components(self, log_pi, u_kb.T).T  # (K, B): column b from agent b's prior
    return comp_kb.reshape(b, k)


def ordered(windows: TrajWindows, order: str) -> TrajWindows:
    """The windows as loaded (``file``) or sorted by (file, frame, agent) (``time``)."""
    if order == "file":
        return windows
    return windows.subset(np.lexsort((windows.agent_id, windows.frame, windows.file)))


def prior_entropy(model, windows: TrajWindows, batch: int = 128) -> tuple[float, float]:
    """(mean entropy of each agent's prior, mean entropy of the average prior of each batch of ``batch``
    consecutive windows) in nats; 25 uniform components give 3.22. With the official mixing an agent's
    draws follow its batch neighbours' priors, so the gap between the two says how much it can matter."""
    own, pooled = [], []
    with torch.no_grad():
        for s in range(0, len(windows), batch):
            b = windows.batch(slice(s, s + batch), "cpu")
            log_pi = model._log_pi(model.prior(model.encoder(b.x, b.obs_len)), model._predict_clip())  # (B, C)
            own.append(-(log_pi.exp() * log_pi).sum(-1))
            mean_pi = log_pi.exp().mean(0)
            pooled.append(-(mean_pi * mean_pi.clamp_min(1e-30).log()).sum().expand(len(log_pi)))
    return float(torch.cat(own).mean()), float(torch.cat(pooled).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--batch-sizes", default="256", help="comma-separated test batch sizes (default 256)")
    ap.add_argument("--nll", type=int, default=0, help="also score KDE-NLL on at most this many test agents")
    ap.add_argument("--splits", default="val,test")
    ap.add_argument("--order", choices=("file", "time"), default="file",
                    help="window order before batching: ours (file, agent, frame) or by (file, frame, agent)")
    ap.add_argument("--unclipped-prior", action="store_true",
                    help="read the prior without the training-time logit bound (the official test; ours clips)")
    args = ap.parse_args()
    sizes = [int(s) for s in args.batch_sizes.split(",")]
    print(f"# torch threads {torch.get_num_threads()}, window order {args.order}, "
          f"prior {'unclipped' if args.unclipped_prior else 'as configured (model.test_logit_clip)'}")
    print("| run | protocol | split | windows | batch | prior entropy, own / batch mean | per-agent ADE / FDE | "
          "official mixing ADE / FDE | seconds |")
    print("|---|---|---|---|---|---|---|---|---|")
    nll_rows = []
    for run in args.runs:
        model, cfg, _ = load_model(run)
        if args.unclipped_prior:
            model.cfg.test_logit_clip = False
        own = model._draw_components
        for split in filter(None, args.splits.split(",")):
            windows = ordered(load_split(cfg.data, split, seed=cfg.run.seed), args.order)
            for bs in sizes:
                t0 = time.perf_counter()
                h_own, h_pool = prior_entropy(model, windows, bs)
                cells = []
                for draw in (own, types.MethodType(official_mixing, model)):
                    model._draw_components = draw
                    pred = sample_futures(model, windows, 20, seed=0, batch_size=bs, precision=cfg.run.precision)
                    m = ade_fde(pred, windows.fut)
                    cells.append(f"{m['ade']:.3f} / {m['fde']:.3f}")
                model._draw_components = own
                print(f"| {run} | {cfg.data.protocol} | {split} | {len(windows)} | {bs} | {h_own:.2f} / {h_pool:.2f} | "
                      f"{cells[0]} | {cells[1]} | "
                      f"{time.perf_counter() - t0:.0f} |", flush=True)
        if args.nll:
            every, sub = every_nth(load_split(cfg.data, "test", seed=cfg.run.seed), args.nll)  # as `reproduce`
            sub = ordered(sub, args.order)
            cells = []
            t0 = time.perf_counter()
            for draw in (own, types.MethodType(official_mixing, model)):
                model._draw_components = draw
                r = kde_nll_of_model(model, sub, 2000, seed=0, batch_size=24, precision=cfg.run.precision)
                cells.append(f"{r['anll']:.2f} / {r['fnll']:.2f}")
            model._draw_components = own
            nll_rows.append(f"| {run} | {cfg.data.protocol} | {len(sub)} (every {every}) | {cells[0]} | {cells[1]} | "
                            f"{time.perf_counter() - t0:.0f} |")
    if nll_rows:
        print("\nKDE-NLL, 2000 samples, batch 24 (the official KDE_BATCH_SIZE), seed 0:\n")
        print("| run | protocol | test agents | per-agent ANLL / FNLL | official mixing ANLL / FNLL | seconds |")
        print("|---|---|---|---|---|---|")
        print("\n".join(nll_rows))


if __name__ == "__main__":
    main()
