"""One-agent latency against the width of the backward decoder GRU (BiTraP-NP and BiTraP-GMM).

Everything else at the paper's width (hidden 256); the backward GRU's input is as wide as its
state. Untrained models (weights do not change the cost), fp32, 2 threads, medians of 40 runs,
each configuration timed twice in a row to show the spread on this noisy machine. ``--compiled``
adds the same timings through torch.compile (``Predictor(..., compile=True)``).

    python benchmarks/backward_width.py > benchmarks/backward_width.txt                  # Intel Xeon
    python benchmarks/backward_width.py --compiled > benchmarks/backward_width_amd.txt   # AMD EPYC
"""

import sys

import torch

from bitrap.bench import _cpu_name, inference_ms
from bitrap.config import Config

WIDTHS = (256, 64, 48, 32)


def main(threads: int = 2, compiled: bool = False) -> None:
    torch.set_num_threads(threads)
    print(f"{_cpu_name()}, torch {torch.__version__}, {threads} threads, fp32, ms per call (two medians of 40"
          f"{'; eager, then torch.compile' if compiled else ''})")
    for variant in ("bitrap_np", "bitrap_gmm"):
        for width in WIDTHS:
            cfg = Config()
            cfg.model.variant = variant
            cfg.model.backward_hidden = cfg.model.backward_input = width
            cells = []
            for samples in (20, 2000):
                a, b = (inference_ms(cfg, 1, samples, "fp32", 40) for _ in range(2))
                cells.append(f"1x{samples}: {a:6.1f} {b:6.1f}")
                if compiled:
                    a, b = (inference_ms(cfg, 1, samples, "fp32", 40, compiled=True) for _ in range(2))
                    cells[-1] += f" | compiled {a:6.1f} {b:6.1f}"
            print(f"{variant:10s} backward {width:3d}  " + "   ".join(cells), flush=True)


if __name__ == "__main__":
    main(compiled="--compiled" in sys.argv[1:])
