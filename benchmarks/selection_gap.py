"""How much could picking the checkpoint on *test* move the numbers? (a diagnostic, never a selection)

The official BiTraP code evaluates the test split after every epoch, so a published number may come
from the epoch that did best on test. We choose on validation ADE. This script measures the gap
between the two rules on runs trained with ``run.keep_epochs=true`` (every epoch's weights kept):

- ``val-chosen``: the epoch our rule picked (lowest validation ADE; the ``best`` checkpoint);
- ``test-best ADE`` / ``test-best FDE``: the epoch with the lowest test ADE (FDE), read from test —
  an optimistic bound that no honest protocol may report as a result;
- the spread of test ADE / FDE over the last half of training.

Every epoch is scored with best-of-20 on all full 8+12 test windows, sampling seed = training seed,
as ``bitrap reproduce`` does. Nothing here changes a checkpoint or a results table.

    bitrap reproduce eth_ucy --model bitrap_np --protocol legacy --set run.keep_epochs=true \
        --out runs/selection_gap --results runs/selection_gap/results.md --figures runs/selection_gap/figures
    BITRAP_DATA=../shared/data python benchmarks/selection_gap.py \
        runs/selection_gap/eth_ucy/bitrap_np-legacy/seed0 > benchmarks/selection_gap.txt
"""

import json
import sys
from pathlib import Path

import torch

from bitrap.evaluate import evaluate_run

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")


def score_epochs(run: Path) -> list[dict]:
    """Per kept epoch: validation ADE/FDE (from metrics.jsonl, as used for selection) and test ADE/FDE."""
    val = {r["epoch"]: r for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())}
    seed = json.loads((run / "checkpoints/best.json").read_text())["seed"]
    rows = []
    for weights in sorted((run / "checkpoints").glob("epoch_*.safetensors")):
        name = weights.stem
        rep = evaluate_run(run, "test", samples=20, seed=seed, checkpoint=name, device="cpu", progress=False)
        epoch = rep["protocol"]["checkpoint_epoch"]
        rows.append({"epoch": epoch, "val_ade": val[epoch]["val_ade"], "val_fde": val[epoch]["val_fde"],
                     "test_ade": rep["ade"], "test_fde": rep["fde"], "windows": rep["n_agents"]})
    return rows


def main(root: str) -> None:
    torch.set_num_threads(2)
    print(f"runs: {root}/<scene>; best-of-20, sampling seed = training seed, all full test windows\n")
    summary = []
    for scene in SCENES:
        run = Path(root) / scene
        if not (run / "metrics.jsonl").is_file():
            print(f"{scene}: skipped (no run at {run})\n", file=sys.stderr)
            continue
        rows = score_epochs(run)
        if not rows:
            print(f"{scene}: skipped (no epoch_NNN checkpoints: trained without run.keep_epochs)\n",
                  file=sys.stderr)
            continue
        print(f"{scene} ({rows[0]['windows']} test windows)")
        print("epoch | val ADE | val FDE | test ADE | test FDE")
        for r in rows:
            print(f"{r['epoch']} | {r['val_ade']:.4f} | {r['val_fde']:.4f} | {r['test_ade']:.3f} | {r['test_fde']:.3f}")
        chosen = min(rows, key=lambda r: r["val_ade"])
        best_ade = min(rows, key=lambda r: r["test_ade"])
        best_fde = min(rows, key=lambda r: r["test_fde"])
        late = rows[len(rows) // 2:]
        summary.append((scene, chosen, best_ade, best_fde,
                        max(r["test_ade"] for r in late) - min(r["test_ade"] for r in late),
                        max(r["test_fde"] for r in late) - min(r["test_fde"] for r in late)))
        print(flush=True)
    print("scene | val-chosen epoch: test ADE / FDE | test-best-ADE epoch: ADE / FDE | test-best-FDE epoch: "
          "ADE / FDE | gain ADE / FDE (val-chosen minus test-best) | spread over last half ADE / FDE")
    for scene, c, a, f, sa, sf in summary:
        print(f"{scene} | {c['epoch']}: {c['test_ade']:.3f} / {c['test_fde']:.3f} | "
              f"{a['epoch']}: {a['test_ade']:.3f} / {a['test_fde']:.3f} | "
              f"{f['epoch']}: {f['test_ade']:.3f} / {f['test_fde']:.3f} | "
              f"{c['test_ade'] - a['test_ade']:.3f} / {c['test_fde'] - f['test_fde']:.3f} | {sa:.3f} / {sf:.3f}")
    if summary:
        def mean(column: int, key: str) -> float:
            return sum(row[column][key] for row in summary) / len(summary)

        print(f"average ({len(summary)} scenes) | " + " | ".join(
            f"{mean(c, 'test_ade'):.3f} / {mean(c, 'test_fde'):.3f}" for c in (1, 2, 3)))

if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python benchmarks/selection_gap.py RUNS_ROOT   (holding <scene>/ run directories)")
    main(sys.argv[1])
