"""Where one agent x 2000 samples goes: a cost breakdown of one backward-decoder step on this CPU.

BiTraP-NP's forward rollout runs once per agent, so at 1 x 2000 nearly all the time is the backward
rollout: 12 steps of a GRU cell (hidden 256, input 256) over 2000 rows. This prints, per step,
the two matrix products alone (the floor of any GRU implementation that keeps these sizes), the
gate arithmetic alone, and whole cells (torch's GRUCell and a hand-fused one), fp32 and bf16;
then the same times 12, beside the bench's whole-model figure. Medians of 200 runs, 2 threads.

    python benchmarks/decoder_step.py > benchmarks/decoder_step.txt
"""

import sys

import torch
from torch.nn import functional as F

from bitrap.bench import _median_ms as median_ms

ROWS, H, STEPS = 2000, 256, 12


def gates(gi, gh, h):
    """GRU gate arithmetic with the fewest elementwise passes (same result as nn.GRUCell)."""
    rz = torch.sigmoid(gi[:, :2 * H] + gh[:, :2 * H])
    n = torch.tanh(torch.addcmul(gi[:, 2 * H:], rz[:, :H], gh[:, 2 * H:]))
    return torch.lerp(n, h, rz[:, H:])


def step_rows(dtype: torch.dtype, x: torch.Tensor, h: torch.Tensor) -> list[str]:
    """Per-step medians in one precision: products only, gates only, whole cells."""
    c = torch.nn.GRUCell(H, H).to(dtype)
    xd, hd = x.to(dtype), h.to(dtype)
    wi, bi, wh, bh = c.weight_ih, c.bias_ih, c.weight_hh, c.bias_hh
    with torch.no_grad():
        gi, gh = F.linear(xd, wi, bi), F.linear(hd, wh, bh)
        rows = {
            "2 matrix products only": lambda: (F.linear(xd, wi, bi), F.linear(hd, wh, bh)),
            "gate arithmetic only": lambda: gates(gi, gh, hd),
            "nn.GRUCell": lambda: c(xd, hd),
            "hand-fused cell": lambda: gates(F.linear(xd, wi, bi), F.linear(hd, wh, bh), hd),
        }
        out = []
        for name, fn in rows.items():
            median_ms(fn, 20)  # warm-up (oneDNN primitive creation) before the timed runs
            ms = median_ms(fn, 200)
            prec = str(dtype).removeprefix("torch.")
            out.append(f"{prec:8s} {name:24s} {ms:6.3f} ms/step  x{STEPS} = {STEPS * ms:5.1f} ms")
    return out


def main(threads: int = 2) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cell = torch.nn.GRUCell(H, H)
    x, h = torch.randn(ROWS, H), torch.randn(ROWS, H)
    with torch.no_grad():
        fused = gates(F.linear(x, cell.weight_ih, cell.bias_ih), F.linear(h, cell.weight_hh, cell.bias_hh), h)
        err = (fused - cell(x, h)).abs().max().item()
    print(f"torch {torch.__version__}, {threads} threads, {ROWS} rows, hidden {H}; "
          f"hand-fused cell vs nn.GRUCell max |diff| {err:.1e}")
    for dtype in (torch.float32, torch.bfloat16):
        print("\n".join(step_rows(dtype, x, h)))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
