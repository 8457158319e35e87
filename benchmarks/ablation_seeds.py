"""Compare two ETH-UCY settings over seeds, from the tables of a results document.

    python benchmarks/ablation_seeds.py docs/results.md --full bitrap_np --ablated trap_np --protocol honest

For each scene and for the five-scene average, and for each of ADE, FDE, ANLL and FNLL that both
settings report: mean ± sample standard deviation over the seeds of each setting, the full model's
gain (ablated minus full, so positive means the full model has the lower error or NLL) and that
gain in standard errors of the difference of the two means, se = sqrt(sd_a² / n_a + sd_b² / n_b)
(none with a single seed on both sides). The average takes, per seed whose five scenes all have the
measure, the mean over scenes. Values are the tables' unrounded ones where the document keeps them (its hidden
``bitrap:unrounded`` line), else the printed cells.
"""

from __future__ import annotations

import argparse
import math
import statistics
from pathlib import Path

from bitrap.data.eth_ucy import SCENES
from bitrap.reproduce import read_table_rows

MEASURES = {"ade": 3, "fde": 3, "anll": 2, "fnll": 2}  # measure: decimals


def per_scene(rows: list[dict], measure: str) -> dict[str, dict[int, float]]:
    """{scene or "average": {seed: value}} over the rows that have ``measure``; the average takes,
    per seed whose five scenes all have it, the mean over scenes."""
    out: dict[str, dict[int, float]] = {}
    for scene in SCENES:
        values = {r["seed"]: r[measure] for r in rows if r["scene"] == scene and measure in r}
        if values:
            out[scene] = dict(sorted(values.items()))
    seeds = sorted(s for s in {r["seed"] for r in rows} if all(s in out.get(scene, {}) for scene in SCENES))
    if seeds:
        out["average"] = {s: statistics.mean(out[scene][s] for scene in SCENES) for s in seeds}
    return out


def _stat(values: list[float]) -> tuple[float, float]:
    return statistics.mean(values), (statistics.stdev(values) if len(values) > 1 else float("nan"))


def _cell(values: list[float], digits: int) -> str:
    mean, sd = _stat(values)
    return f"{mean:.{digits}f}" if len(values) == 1 else f"{mean:.{digits}f} ± {sd:.{digits}f}"


def compare(full: list[dict], ablated: list[dict]) -> list[str]:
    """Markdown table lines: per scene and measure, both settings' mean ± sd and the full model's gain."""
    lines = ["| scene | measure | seeds full / ablated | full | ablated | gain (se) |", "|---|---|---|---|---|---|"]
    tables = {m: (per_scene(full, m), per_scene(ablated, m)) for m in MEASURES}
    for scene in [*SCENES, "average"]:
        for measure, digits in MEASURES.items():
            a, b = (t.get(scene) for t in tables[measure])
            if not a or not b:
                continue
            (ma, sa), (mb, sb) = _stat(list(a.values())), _stat(list(b.values()))
            se = math.sqrt(sa ** 2 / len(a) + sb ** 2 / len(b))
            ratio = f" ({(mb - ma) / se:.1f} se)" if se > 0 else ""  # nan (a single seed) is not > 0
            seeds = f"{','.join(map(str, a))} / {','.join(map(str, b))}"
            lines.append(f"| {scene} | {measure.upper()} | {seeds} | {_cell(list(a.values()), digits)} | "
                         f"{_cell(list(b.values()), digits)} | {mb - ma:+.{digits}f}{ratio} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("document", type=Path)
    parser.add_argument("--full", default="bitrap_np")
    parser.add_argument("--ablated", default="trap_np")
    parser.add_argument("--protocol", default="honest", choices=("honest", "legacy"))
    args = parser.parse_args()
    full = read_table_rows(args.document, args.full, args.protocol)
    ablated = read_table_rows(args.document, args.ablated, args.protocol)
    print(f"{args.full} (full) against {args.ablated} (ablated), protocol {args.protocol}, from {args.document}")
    print("\n".join(compare(full, ablated)))
    for name, rows in ((args.full, full), (args.ablated, ablated)):
        rounded = sum(bool(r.get("rounded")) for r in rows)
        if rounded:
            print(f"{name}: {rounded} of {len(rows)} rows from the printed cells (rounded as printed, 0.001 m and "
                  "0.01 nats; the document keeps no unrounded values for them), so means and sds can differ "
                  "in the last digit from the table's own over-seeds lines")


if __name__ == "__main__":
    main()
