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


def reproduce_eth_ucy(model: str = "bitrap_np", protocol: str = "honest", seeds: tuple[int, ...] = (0,),
                      out: str | Path = "runs/reproduce", config: str | Path | None = None,
                      overrides: list[str] | None = None, scenes: tuple[str, ...] = SCENES,
                      results: str | Path | None = "docs/results.md", device: str = "auto",
                      command: str | None = None, progress: bool = True) -> list[dict]:
    """Train + evaluate ``model`` on each leave-one-out scene; returns one row per (seed, scene)."""
    config = Path(config) if config else Path("configs/eth_ucy") / f"{model}.yaml"
    rows = []
    for seed in seeds:
        for scene in scenes:
            run_dir = Path(out) / "eth_ucy" / f"{model}-{protocol}" / f"seed{seed}" / scene
            report_path = run_dir / "test_report.json"
            if report_path.exists():
                report = json.loads(report_path.read_text())
                log.info("%s: done already (%s)", scene, report_path)
            else:
                cfg = load_config(config, [*(overrides or []), f"data.scene={scene}",
                                           f"data.protocol={protocol}", f"run.seed={seed}",
                                           f"run.device={device}", f"model.variant={model}"])
                fit(cfg, run_dir, resume=True, progress=progress)
                report = evaluate_run(run_dir, "test", samples=20, seed=seed, device=device,
                                      report=None, save_samples=run_dir / "test_samples.npz",
                                      progress=progress)
                report["train_seconds"] = round(training_seconds(run_dir), 1)
                report_path.write_text(json.dumps(report, indent=2))
            rows.append({"seed": seed, "scene": scene, **report})
            if progress:
                print(f"{model} {protocol} seed {seed} {scene}: ADE {report['ade']:.3f} FDE {report['fde']:.3f} "
                      f"(constant velocity {report['constant_velocity']['ade']:.3f}/"
                      f"{report['constant_velocity']['fde']:.3f})", file=sys.stderr)
    if results is not None:
        command = command or "bitrap reproduce eth_ucy " + shlex.join(
            ["--model", model, "--protocol", protocol, "--seeds", ",".join(map(str, seeds))])
        write_table(Path(results), model, protocol, rows, command)
    return rows


def training_seconds(run_dir: Path) -> float:
    """Seconds spent in training steps over all epochs of a run, resumed parts included (metrics.jsonl)."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return 0.0
    return sum(json.loads(line)["train_seconds"] for line in path.read_text().splitlines() if line.strip())


def _mean(rows: list[dict], key: str, sub: str | None = None) -> float:
    return sum((r[sub][key] if sub else r[key]) for r in rows) / len(rows)


def table_markdown(model: str, protocol: str, rows: list[dict], command: str) -> str:
    """Markdown section: per scene model and constant-velocity ADE/FDE, then the average."""
    paper = PAPER_NP if protocol == "legacy" else OFFICIAL_FIXED_NP
    paper_name = "paper (legacy)" if protocol == "legacy" else "official code, leak fixed"
    lines = [
        f"Command: `{command}`  ",
        f"Protocol: `{protocol}`; best-of-20 ADE/FDE in metres on every full 8+12 test window; "
        "checkpoint chosen on validation ADE; evaluation sampling seed = training seed.",
        "",
        f"| scene | seed | windows | {model} ADE | FDE | const. vel. ADE | FDE | {paper_name} ADE/FDE "
        "| train s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = paper.get(r["scene"]) if model == "bitrap_np" else None
        ref = f"{p[0]:.2f}/{p[1]:.2f}" if p else "–"
        lines.append(f"| {r['scene']} | {r['seed']} | {r['n_agents']} | {r['ade']:.3f} | {r['fde']:.3f} | "
                     f"{r['constant_velocity']['ade']:.3f} | {r['constant_velocity']['fde']:.3f} | {ref} | "
                     f"{r.get('train_seconds', '–')} |")
    seeds = sorted({r["seed"] for r in rows})
    for s in seeds:
        rs = [r for r in rows if r["seed"] == s]
        if len(rs) == len(SCENES):
            ref = ""
            if model == "bitrap_np":
                ref = (f"{sum(v[0] for v in paper.values()) / 5:.2f}/"
                       f"{sum(v[1] for v in paper.values()) / 5:.2f}")
            lines.append(f"| **average** | {s} | | **{_mean(rs, 'ade'):.3f}** | **{_mean(rs, 'fde'):.3f}** | "
                         f"{_mean(rs, 'ade', 'constant_velocity'):.3f} | {_mean(rs, 'fde', 'constant_velocity'):.3f} | "
                         f"{ref} | {sum(r.get('train_seconds', 0) for r in rs):.0f} |")
    return "\n".join(lines)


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
