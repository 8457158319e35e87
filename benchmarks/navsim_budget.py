"""Time of the five-scene robot-navigation simulation per model, from the runs' own navsim.json.

Sums ``seconds_predict`` (drawing 2000 futures for every needed test window) and
``seconds_simulate`` (paths, KDE scores, labels, metrics) of the per-step, box-reading rows of the
results table, and extrapolates the scenes run on every n-th frame group (``--max-scenes``) to all
their scenes, both parts by the share of scenes run (every window of a frame group with two or more
windows is one scene and is predicted once; windows alone in their frame are not predicted).

    python benchmarks/navsim_budget.py runs/navsim > benchmarks/navsim_budget.txt

Models whose five navsim.json are not all under the folder are skipped with a note. The last
column, where present, is the command's own wall time (``seconds_total``: checkpoint and data
loading, sampling, simulation and plots).

Each navsim.json is written by ``bitrap navsim`` (the command is in its docs/results.md row).
"""

import json
import sys
from pathlib import Path

BUDGET_S = 15 * 60  # the target for all five scenes, one model
SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
ROWS = {"bitrap_np": ["np_honest_eth_box", "np_honest_hotel", "np_honest_univ", "np_honest_zara1", "np_honest_zara2"],
        "bitrap_gmm": [f"gmm_honest_{s}" for s in SCENES],
        "bitrap_np_bwd32, one command per scene (previous scorer, sampling eager)":
            [f"np_bwd32_honest_{s}" for s in SCENES],
        "bitrap_np_bwd32, one command for all five (previous scorer)": [f"np_bwd32_honest_6ed00fb/{s}" for s in SCENES],
        "bitrap_np_bwd32, the same command again (previous scorer)": [f"np_bwd32_honest_run2/{s}" for s in SCENES],
        "bitrap_gmm_bwd32, one command for all five (previous scorer)":
            [f"gmm_bwd32_honest_6ed00fb/{s}" for s in SCENES],
        "bitrap_np_bwd32, one command for all five (this scorer)": [f"np_bwd32_honest/{s}" for s in SCENES],
        "bitrap_gmm_bwd32, one command for all five (this scorer)": [f"gmm_bwd32_honest/{s}" for s in SCENES],
        "bitrap_gmm_bwd32, the same command again (this scorer)": [f"gmm_bwd32_honest_run2/{s}" for s in SCENES]}

root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/navsim")
print("model | scene | scenes run | all scenes | windows predicted | test windows | predict s | simulate s "
      "| full scene, estimated s | command wall s")
for model, dirs in ROWS.items():
    missing = [d for d in dirs if not (root / d / "navsim.json").is_file()]
    if missing:
        print(f"{model} | not all five run under {root} (missing {', '.join(missing)})")
        continue
    run_total = full_total = wall_total = 0.0
    for d in dirs:
        r = json.loads((root / d / "navsim.json").read_text())
        if r["kde"] != "per-step" or r.get("control") != "box":
            raise SystemExit(f"{d}: expected the per-step, box reading, got {r['kde']}, {r.get('control')}")
        spent = r["seconds_predict"] + r["seconds_simulate"]
        windows, needed = r.get("test_windows"), r.get("windows_predicted")
        full = spent * r["all_scenes"] / r["scenes"]
        run_total, full_total = run_total + spent, full_total + full
        wall = r.get("seconds_total")
        wall_total += wall or 0.0
        print(f"{model} | {r['scene']} | {r['scenes']} | {r['all_scenes']} | {needed} | {windows} "
              f"| {r['seconds_predict']:.0f} | {r['seconds_simulate']:.0f} | {full:.0f} | {wall or '–'}")
    print(f"{model} | all five | as run: {run_total:.0f} s ({run_total / 60:.1f} min) | every scene, estimated: "
          f"{full_total:.0f} s ({full_total / 60:.1f} min) | commands' wall time: {wall_total:.0f} s "
          f"({wall_total / 60:.1f} min) | budget {BUDGET_S} s")
