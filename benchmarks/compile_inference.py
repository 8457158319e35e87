"""Does torch.compile speed up BiTraP-NP inference on this CPU? Prints compile time and medians.

    python benchmarks/compile_inference.py > benchmarks/compile_inference.txt
"""

import sys
import time

import torch

from bitrap.bench import _median_ms as median_ms
from bitrap.config import Config
from bitrap.models import build_model


def compare(model, agents: int, samples: int, precision: str) -> str:
    x, ol = torch.randn(agents, 8, 6), torch.full((agents,), 8)
    noise = torch.randn(agents, samples, 32)
    n = 10 if samples < 2000 else 5

    def run(m):
        return m(x, ol, noise=noise).traj.float()

    amp = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")
    with torch.no_grad(), amp:
        eager = median_ms(lambda: run(model), n)
        compiled = torch.compile(model, dynamic=False)
        t0 = time.perf_counter()
        run(compiled)
        t_compile = time.perf_counter() - t0
        fast = median_ms(lambda: run(compiled), n)
        err = (run(compiled) - run(model)).abs().max().item()
    return (f"{agents} agents x {samples} samples {precision}: eager {eager:.1f} ms, compiled {fast:.1f} ms "
            f"(compile {t_compile:.0f} s, max |diff| {err:.2e} m)")


def main(threads: int = 2) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model(Config().model).eval()
    print(f"torch {torch.__version__}, {threads} threads")
    for agents, samples in ((1, 20), (50, 20), (1, 2000)):
        for precision in ("fp32", "bf16"):
            print(compare(model, agents, samples, precision), flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
