"""One-agent latency against the width of the backward decoder GRU (BiTraP-NP and BiTraP-GMM).

Everything else at the paper's width (hidden 256); the backward GRU's input is as wide as its
state. Untrained models (weights do not change the cost), fp32, 2 threads, medians of 40 runs,
each configuration timed twice in a row to show the spread on this noisy machine.

    python benchmarks/backward_width.py > benchmarks/backward_width.txt
"""

import torch

from bitrap.bench import inference_ms
from bitrap.config import Config

WIDTHS = (256, 64, 48, 32)


def main(threads: int = 2) -> None:
    torch.set_num_threads(threads)
    print(f"torch {torch.__version__}, {threads} threads, fp32, ms per call (two medians of 40)")
    for variant in ("bitrap_np", "bitrap_gmm"):
        for width in WIDTHS:
            cfg = Config()
            cfg.model.variant = variant
            cfg.model.backward_hidden = cfg.model.backward_input = width
            cells = []
            for samples in (20, 2000):
                a, b = (inference_ms(cfg, 1, samples, "fp32", 40) for _ in range(2))
                cells.append(f"1x{samples}: {a:6.1f} {b:6.1f}")
            print(f"{variant:10s} backward {width:3d}  " + "   ".join(cells), flush=True)


if __name__ == "__main__":
    main()
