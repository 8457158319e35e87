"""Where one OnlinePredictor update goes: 50 agents x 20 samples of BiTraP-NP on this CPU.

The issue's target is 10 ms per update on 2 threads. This prints medians (2 threads) of the
whole update and of its parts: turning detections into windows, the encoder, the decoder, and
one step of the backward decoder's GRU cell over the 50 x 20 = 1000 rows (times 12 steps, the
part no implementation that keeps hidden 256 can skip). It also prints what was tried to get
under the cell's cost: bf16 weights instead of autocast, int8 dynamic quantisation, and a cell
with bf16 matrix products and fp32 gate arithmetic.

    python benchmarks/online_update.py > benchmarks/online_update.txt
"""

import copy
import warnings

import numpy as np
import torch
from torch.nn import functional as F

from bitrap.bench import _median_ms as median_ms
from bitrap.bench import online_update_ms
from bitrap.config import Config
from bitrap.device import autocast
from bitrap.models import build_model
from bitrap.predictor import _histories_from_rows, windows_from_histories

AGENTS, SAMPLES, H, REPEATS = 50, 20, 256, 50
CPU = torch.device("cpu")


def line(name: str, ms: float, note: str = "") -> str:
    return f"{name:46s} {ms:6.2f} ms{note}"


def main(threads: int = 2) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = Config()
    model = build_model(cfg.model).eval()
    rng = np.random.default_rng(0)
    hist = [np.cumsum(rng.normal(0, 0.5, (8, 2)), 0) for _ in range(AGENTS)]
    rows = [(0.4 * t, a, *hist[a][t]) for a in range(AGENTS) for t in range(8)]
    batch = windows_from_histories(hist, 0.4, 8, 12).batch(slice(0, AGENTS), "cpu")
    h = torch.randn(AGENTS, H)
    goal = torch.randn(AGENTS, SAMPLES, 2)
    out = [f"torch {torch.__version__}, {threads} threads, {AGENTS} agents x {SAMPLES} samples, hidden {H}; "
           f"medians of {REPEATS} runs"]
    out.append(line("whole OnlinePredictor.update, bf16", online_update_ms(threads, REPEATS, AGENTS, "bf16")))
    out.append(line("whole OnlinePredictor.update, fp32", online_update_ms(threads, REPEATS, AGENTS, "fp32")))

    def prep():
        ids, hh, _ = _histories_from_rows(rows, 0.4, 8, 2, 0.8)
        return windows_from_histories(hh, 0.4, 8, 12)

    out.append(line("detections -> windows (numpy)", median_ms(prep, REPEATS)))
    with torch.no_grad():
        def run(fn):
            def timed():
                with autocast(CPU, "bf16"):
                    fn()
            return median_ms(timed, REPEATS)

        out.append(line("model forward, bf16 autocast", run(lambda: model(batch.x, batch.obs_len, samples=SAMPLES))))
        out.append(line("  encoder (50 rows)", run(lambda: model.encoder(batch.x, batch.obs_len))))
        out.append(line("  decoder (forward per agent, backward per sample)", run(lambda: model.decoder(h, goal))))
        cell = copy.deepcopy(model.decoder.bwd_cell).to(torch.bfloat16)
        x, hx = torch.randn(AGENTS * SAMPLES, H).bfloat16(), torch.randn(AGENTS * SAMPLES, H).bfloat16()
        ms = median_ms(lambda: cell(x, hx), 4 * REPEATS)
        out.append(line("    one GRU cell step, 1000 rows, bf16", ms, f"   x12 = {12 * ms:5.1f} ms"))
        wi, bi, wh, bh = (t.to(torch.bfloat16) for t in (cell.weight_ih, cell.bias_ih, cell.weight_hh, cell.bias_hh))
        xf, hf = x.float(), hx.float()

        def mixed():
            gi = F.linear(xf.bfloat16(), wi, bi).float()
            gh = F.linear(hf.bfloat16(), wh, bh).float()
            rz = torch.sigmoid(gi[:, :2 * H] + gh[:, :2 * H])
            n = torch.tanh(torch.addcmul(gi[:, 2 * H:], rz[:, :H], gh[:, 2 * H:]))
            return torch.lerp(n, hf, rz[:, H:])

        ms = median_ms(mixed, 4 * REPEATS)
        out.append(line("    same, bf16 products + fp32 gates", ms, f"   x12 = {12 * ms:5.1f} ms"))
        mb = copy.deepcopy(model).to(torch.bfloat16)
        hb, gb = h.bfloat16(), goal.bfloat16()
        out.append(line("  decoder with bf16 weights (no autocast)", median_ms(lambda: mb.decoder(hb, gb), REPEATS)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            q = torch.ao.quantization.quantize_dynamic(copy.deepcopy(model), {torch.nn.Linear, torch.nn.GRUCell},
                                                       dtype=torch.qint8)
            out.append(line("model forward, int8 dynamic quantisation", median_ms(
                lambda: q(batch.x, batch.obs_len, samples=SAMPLES), REPEATS)))
    print("\n".join(out))


if __name__ == "__main__":
    main()
