"""``bitrap reproduce``: train and evaluate a paper setting on every scene, write the table.

Runs live under ``<out>/eth_ucy/<model>-<protocol>/seed<seed>/<scene>``; a finished scene (its
``test_report.json`` exists) is skipped and an unfinished one resumes from its last checkpoint,
so the command can be re-run after an interruption.
"""

from __future__ import annotations

import json
import logging
import re
import shlex
import sys
from pathlib import Path

from bitrap.config import load_config
from bitrap.data.eth_ucy import SCENES
from bitrap.evaluate import evaluate_run
from bitrap.train import fit

log = logging.getLogger("bitrap.reproduce")

# BiTraP-NP, Table II of Yao et al. (RA-L 2021): best-of-20 ADE/FDE (m), legacy preprocessing.
PAPER_NP = {"eth": (0.37, 0.69), "hotel": (0.12, 0.21), "univ": (0.17, 0.37), "zara1": (0.13, 0.29),
            "zara2": (0.10, 0.21)}
# BiTraP-NP with the Trajectron++ leak fixed, from the official repository's issue #16.
OFFICIAL_FIXED_NP = {"eth": (0.55, 0.95), "hotel": (0.17, 0.28), "univ": (0.25, 0.47),
                     "zara1": (0.22, 0.44), "zara2": (0.16, 0.33)}
# BiTraP-GMM, Table II of the paper (legacy preprocessing).
PAPER_GMM = {"eth": (0.40, 0.74), "hotel": (0.13, 0.22), "univ": (0.19, 0.40), "zara1": (0.14, 0.28),
             "zara2": (0.11, 0.22)}
# KDE ANLL/FNLL, Table III of the paper (legacy preprocessing).
PAPER_NLL = {
    "bitrap_gmm": {"eth": (0.96, 3.55), "hotel": (-1.60, 0.51), "univ": (-1.19, 2.03), "zara1": (-1.51, 1.56),
                   "zara2": (-2.54, 0.38)},
    "bitrap_np": {"eth": (3.80, 3.79), "hotel": (-0.41, 1.26), "univ": (-0.84, 2.15), "zara1": (-0.81, 1.85),
                  "zara2": (-1.89, 1.31)},
}
REFERENCES = {("bitrap_np", "legacy"): ("paper", PAPER_NP),
              ("bitrap_np", "honest"): ("official code, leak fixed", OFFICIAL_FIXED_NP),
              ("bitrap_gmm", "legacy"): ("paper", PAPER_GMM)}


def reproduce_eth_ucy(model: str = "bitrap_np", protocol: str = "honest", seeds: tuple[int, ...] = (0,),
                      out: str | Path = "runs/reproduce", config: str | Path | None = None,
                      overrides: list[str] | None = None, scenes: tuple[str, ...] = SCENES,
                      results: str | Path | None = "docs/results.md", device: str = "auto",
                      command: str | None = None, progress: bool = True, nll: bool = False) -> list[dict]:
    """Train + evaluate a setting on each leave-one-out scene; returns one row per (seed, scene).

    ``model`` names the setting: the config ``configs/eth_ucy/<model>.yaml`` (its ``model.variant``
    picks the architecture, e.g. ``bitrap_gmm_nobiloss`` is BiTraP-GMM without the backward NLL).
    ``nll`` adds KDE-NLL (2000 samples) to each scene's report.
    """
    config = Path(config) if config else Path("configs/eth_ucy") / f"{model}.yaml"
    command = command or "bitrap reproduce eth_ucy " + shlex.join(
        ["--model", model, "--protocol", protocol, "--seeds", ",".join(map(str, seeds))])
    rows = []
    for seed in seeds:
        for scene in scenes:
            run_dir = Path(out) / "eth_ucy" / f"{model}-{protocol}" / f"seed{seed}" / scene
            report_path = run_dir / "test_report.json"
            if report_path.exists():
                report = json.loads(report_path.read_text())
                log.info("%s: done already (%s)", scene, report_path)
                if nll and "anll" not in report:  # trained and scored before: add the NLL only
                    extra = evaluate_run(run_dir, "test", samples=20, seed=seed, device=device, nll=True,
                                         progress=progress)
                    report.update({k: v for k, v in extra.items() if "nll" in k})
                    report["commands"] = [*report.get("commands", []), command]
                    report_path.write_text(json.dumps(report, indent=2))
            else:
                cfg = load_config(config, [*(overrides or []), f"data.scene={scene}",
                                           f"data.protocol={protocol}", f"run.seed={seed}",
                                           f"run.device={device}"])
                fit(cfg, run_dir, resume=True, progress=progress)
                report = evaluate_run(run_dir, "test", samples=20, seed=seed, device=device,
                                      report=None, save_samples=run_dir / "test_samples.npz",
                                      progress=progress, nll=nll)
                report["train_seconds"] = round(training_seconds(run_dir), 1)
                report["commands"] = [command]
                report_path.write_text(json.dumps(report, indent=2))
            rows.append({"seed": seed, "scene": scene, **report})
            if progress:
                print(f"{model} {protocol} seed {seed} {scene}: ADE {report['ade']:.3f} FDE {report['fde']:.3f} "
                      f"(constant velocity {report['constant_velocity']['ade']:.3f}/"
                      f"{report['constant_velocity']['fde']:.3f})", file=sys.stderr)
    if nll and results is not None:
        nll_figures(Path(out), protocol, Path(results).parent / "figures")
    if results is not None:
        # The table shows every scene of these seeds that has a report, also from earlier invocations.
        table_rows = []
        for seed in seeds:
            for scene in SCENES:
                path = Path(out) / "eth_ucy" / f"{model}-{protocol}" / f"seed{seed}" / scene / "test_report.json"
                if path.exists():
                    table_rows.append({"seed": seed, "scene": scene, **json.loads(path.read_text())})
        commands = sorted({c for r in table_rows for c in r.get("commands", [])}) or [command]
        write_table(Path(results), model, protocol, table_rows, "`, `".join(commands))
    return rows


def nll_figures(out: Path, protocol: str, folder: Path) -> list[Path]:
    """Per-step KDE-NLL curves, one PNG per scene, for every setting of ``protocol`` scored with --nll."""
    from bitrap.plot import plot_nll_curves

    paths = []
    for scene in SCENES:
        curves = {}
        for report in sorted((out / "eth_ucy").glob(f"*-{protocol}/seed0/{scene}/test_report.json")):
            r = json.loads(report.read_text())
            if "nll_per_step" in r:
                curves[report.parents[2].name.removesuffix(f"-{protocol}")] = r["nll_per_step"]
        if curves:
            paths.append(plot_nll_curves(curves, folder / f"nll_per_step_{protocol}_{scene}.png",
                                         f"ETH-UCY {scene}, protocol {protocol}: KDE-NLL per step (seed 0)"))
    return paths


def training_seconds(run_dir: Path) -> float:
    """Seconds spent in training steps over all epochs of a run, resumed parts included (metrics.jsonl)."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return 0.0
    return sum(json.loads(line)["train_seconds"] for line in path.read_text().splitlines() if line.strip())


def _mean(rows: list[dict], key: str, sub: str | None = None) -> float:
    return sum((r[sub][key] if sub else r[key]) for r in rows) / len(rows)


def table_markdown(model: str, protocol: str, rows: list[dict], command: str) -> str:
    """Markdown section: per scene the model's and constant velocity's ADE/FDE (and, when measured,
    KDE-NLL and most-likely FDE), the published reference, then the average over scenes."""
    ref_name, ref = REFERENCES.get((model, protocol), ("", {}))
    nll_ref = PAPER_NLL.get(model, {}) if protocol == "legacy" else {}
    has_nll = any("anll" in r for r in rows)
    has_ml = any("fde_ml" in r for r in rows)
    head = f"| scene | seed | windows | {model} ADE | FDE | const. vel. ADE | FDE |"
    if has_ml:
        head += " FDE-ML |"
    if has_nll:
        head += " ANLL | FNLL |"
    if ref:
        head += f" {ref_name} ADE/FDE |"
    if nll_ref and has_nll:
        head += " paper ANLL/FNLL |"
    head += " train s |"
    lines = [
        f"Command(s): `{command}`  ",
        f"Protocol: `{protocol}`; best-of-20 ADE/FDE in metres on every full 8+12 test window; "
        "checkpoint chosen on validation ADE; evaluation sampling seed = training seed"
        + ("; KDE-NLL from 2000 samples per agent, clipped at -20." if has_nll else "."),
        "",
        head,
        "|" + "---|" * (head.count("|") - 1),
    ]

    def cells(r: dict, scene: str | None) -> str:
        out = (f" {r['ade']:.3f} | {r['fde']:.3f} | {r['cv_ade']:.3f} | {r['cv_fde']:.3f} |")
        if has_ml:
            out += f" {r['fde_ml']:.3f} |" if "fde_ml" in r else " – |"
        if has_nll:
            out += f" {r['anll']:.2f} | {r['fnll']:.2f} |" if "anll" in r else " – | – |"
        if ref:
            v = ref.get(scene) if scene else _avg_ref(ref)
            out += f" {v[0]:.2f}/{v[1]:.2f} |" if v else " – |"
        if nll_ref and has_nll:
            v = nll_ref.get(scene) if scene else _avg_ref(nll_ref)
            out += f" {v[0]:.2f}/{v[1]:.2f} |" if v else " – |"
        return out

    for r in rows:
        flat = {**r, "cv_ade": r["constant_velocity"]["ade"], "cv_fde": r["constant_velocity"]["fde"]}
        lines.append(f"| {r['scene']} | {r['seed']} | {r['n_agents']} |{cells(flat, r['scene'])} "
                     f"{r.get('train_seconds', '–')} |")
    for seed in sorted({r["seed"] for r in rows}):
        rs = [r for r in rows if r["seed"] == seed]
        if {r["scene"] for r in rs} != set(SCENES):
            continue
        keys = ["ade", "fde", "fde_ml", "anll", "fnll"]
        avg = {k: _mean(rs, k) for k in keys if all(k in r for r in rs)}
        avg["cv_ade"] = _mean(rs, "ade", "constant_velocity")
        avg["cv_fde"] = _mean(rs, "fde", "constant_velocity")
        lines.append(f"| **average** | {seed} | |{cells(avg, None)} {sum(r.get('train_seconds', 0) for r in rs):.0f} |")
    return "\n".join(lines)


def _avg_ref(ref: dict) -> tuple[float, float]:
    return (sum(v[0] for v in ref.values()) / len(ref), sum(v[1] for v in ref.values()) / len(ref))


def write_table(path: Path, model: str, protocol: str, rows: list[dict], command: str) -> None:
    """Replace (or append) this setting's section of the results document."""
    start = f"<!-- bitrap:eth_ucy:{model}:{protocol}:start -->"
    end = f"<!-- bitrap:eth_ucy:{model}:{protocol}:end -->"
    body = (f"{start}\n### ETH-UCY, {model}, protocol `{protocol}`\n\n"
            f"{table_markdown(model, protocol, rows, command)}\n{end}")
    text = path.read_text() if path.exists() else "# Results\n"
    pattern = re.compile(re.escape(start) + ".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _: body, text) if pattern.search(text) else text.rstrip() + "\n\n" + body + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
