"""Where a distilled student departs from its teacher, on validation windows only.

For each scene with both runs (``bitrap reproduce eth_ucy --model bitrap_np`` and
``--model bitrap_np_bwd32_distill``), the two models get the same 20 prior draws on every 10th
validation window; printed: the mean student-teacher distance per future step, how far each
model's decoded end point lies from its goal, and both models' best-of-20 FDE and goal FDE.

    python benchmarks/distill_gap.py > benchmarks/distill_gap.txt
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from bitrap.checkpoint import load_model
from bitrap.data import load_split


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="runs/reproduce/eth_ucy")
    ap.add_argument("--every", type=int, default=10, help="use every n-th validation window")
    a = ap.parse_args()
    torch.set_num_threads(2)
    print(f"# every {a.every}th validation window, 20 shared prior draws (seed 0); metres")
    print("| scene | windows | student-teacher distance at steps 1, 4, 8, 12 | mean | |end - goal| teacher / student "
          "| FDE teacher / student | goal FDE (both) |")
    print("|---|---|---|---|---|---|---|")
    for scene in ("eth", "hotel", "univ", "zara1", "zara2"):
        student_dir = Path(a.runs) / "bitrap_np_bwd32_distill-honest" / "seed0" / scene
        teacher_dir = Path(a.runs) / "bitrap_np-honest" / "seed0" / scene
        if not all((d / "checkpoints/best.json").is_file() for d in (student_dir, teacher_dir)):
            continue
        student, cfg, _ = load_model(student_dir)
        teacher, _, _ = load_model(teacher_dir)
        val = load_split(cfg.data, "val", 0)
        batch = val.batch(list(range(0, len(val), a.every)), torch.device("cpu"))
        noise = torch.randn(batch.x.shape[0], 20, cfg.model.latent, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            ps, pt = student(batch.x, batch.obs_len, noise=noise), teacher(batch.x, batch.obs_len, noise=noise)
        gap = torch.linalg.norm(ps.traj - pt.traj, dim=-1).mean((0, 1))  # (T,)
        end_goal = [float(torch.linalg.norm(p.traj[:, :, -1] - p.goal, dim=-1).mean()) for p in (pt, ps)]
        fde = [float(torch.linalg.norm(p.traj[:, :, -1] - batch.y[:, None, -1], dim=-1).min(1).values.mean())
               for p in (pt, ps)]
        goal_fde = float(torch.linalg.norm(pt.goal - batch.y[:, None, -1], dim=-1).min(1).values.mean())
        steps = ", ".join(f"{float(gap[t]):.3f}" for t in (0, 3, 7, 11))
        print(f"| {scene} | {batch.x.shape[0]} | {steps} | {float(gap.mean()):.3f} | {end_goal[0]:.3f} / "
              f"{end_goal[1]:.3f} | {fde[0]:.3f} / {fde[1]:.3f} | {goal_fde:.3f} |")


if __name__ == "__main__":
    main()
