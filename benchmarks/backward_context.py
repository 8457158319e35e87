"""One-agent latency of the narrow backward decoders with and without ``model.backward_context``.

BiTraP-NP at the paper's width except the backward GRU (32 or 48 wide, input as wide). Untrained
models (weights do not change the cost), fp32, 2 threads, medians of 40 calls; the plain and the
context model are timed alternately, three times each, so that a slow spell of this noisy machine
hits both. Eager and through torch.compile (``Predictor(..., compile=True)``).

    python benchmarks/backward_context.py > benchmarks/backward_context.txt
"""

import torch

from bitrap.bench import _cpu_name, inference_ms
from bitrap.config import Config


def _cfg(width: int, context: bool) -> Config:
    cfg = Config()
    cfg.model.backward_hidden = cfg.model.backward_input = width
    cfg.model.backward_context = context
    return cfg


def main(threads: int = 2, repeats: int = 40) -> None:
    torch.set_num_threads(threads)
    print(f"{_cpu_name()}, torch {torch.__version__}, {threads} threads, fp32, ms per call "
          f"(three medians of {repeats}, plain and context alternating)")
    for width in (32, 48):
        for samples in (20, 2000):
            for compiled in (False, True):
                times: dict[bool, list[float]] = {False: [], True: []}
                for _ in range(3):
                    for context in (False, True):
                        times[context].append(inference_ms(_cfg(width, context), 1, samples, "fp32", repeats,
                                                           compiled=compiled))
                mode = "compiled" if compiled else "eager   "
                cells = "   ".join(f"{'context' if c else 'plain  '} " + " ".join(f"{t:5.1f}" for t in times[c])
                                   for c in (False, True))
                print(f"backward {width}  1x{samples:<5d} {mode}  {cells}", flush=True)


if __name__ == "__main__":
    main()
