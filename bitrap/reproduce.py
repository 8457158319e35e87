"""``bitrap reproduce``: train and evaluate a paper setting on every scene, write the table.

Runs live under ``<out>/eth_ucy/<model>-<protocol>/seed<seed>/<scene>``; a finished scene (its
``test_report.json`` exists) is skipped and an unfinished one resumes from its last checkpoint,
so the command can be re-run after an interruption. The best-of-20 report is written before the
KDE-NLL draws, so a run stopped during them needs only the NLL on the next call.
"""

from __future__ import annotations

import json
import logging
import re
import shlex
import statistics
import sys
from pathlib import Path

from bitrap.atomic import write_text_atomic
from bitrap.config import load_config
from bitrap.data.eth_ucy import SCENES
from bitrap.evaluate import evaluate_run, nll_of_run
from bitrap.evaluate import ordinal as _ordinal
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
PAPER_NLL["bitrap_gmm_zdec"] = PAPER_NLL["bitrap_gmm"]  # the same model, closer to the official code
REFERENCES = {("bitrap_np", "legacy"): ("paper", PAPER_NP),
              ("bitrap_np", "honest"): ("official code, leak fixed", OFFICIAL_FIXED_NP),
              ("bitrap_gmm", "legacy"): ("paper", PAPER_GMM),
              ("bitrap_gmm_zdec", "legacy"): ("paper", PAPER_GMM),
              ("bitrap_np_separate", "legacy"): ("paper", PAPER_NP),
              ("bitrap_np_separate", "honest"): ("official code, leak fixed", OFFICIAL_FIXED_NP),
              ("bitrap_np_bwd32_distill", "honest"): ("official code, leak fixed", OFFICIAL_FIXED_NP)}


def reproduce_eth_ucy(model: str = "bitrap_np", protocol: str = "honest", seeds: tuple[int, ...] = (0,),
                      out: str | Path = "runs/reproduce", config: str | Path | None = None,
                      overrides: list[str] | None = None, scenes: tuple[str, ...] = SCENES,
                      results: str | Path | None = "docs/results.md", device: str = "auto",
                      command: str | None = None, progress: bool = True, nll: bool = False,
                      nll_max_agents: int | None = None, nll_precision: str | None = None,
                      figures: str | Path | None = None) -> list[dict]:
    """Train + evaluate a setting on each leave-one-out scene; returns one row per (seed, scene).

    ``model`` names the setting: the config ``configs/eth_ucy/<model>.yaml`` (its ``model.variant``
    picks the architecture, e.g. ``bitrap_gmm_nobiloss`` is BiTraP-GMM without the backward NLL).
    ``nll`` adds KDE-NLL (2000 samples) to each scene's report, on every n-th test window where
    the scene has more than ``nll_max_agents`` (see :func:`bitrap.evaluate.evaluate_run`), sampled
    in ``nll_precision`` (default: the run's; best-of-20 always uses the run's precision).
    With ``nll``, the per-step figures (:func:`nll_figures`) go to ``figures``, by default the folder
    ``figures/`` next to ``results``; none are drawn when both are None.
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
            else:
                cfg = load_config(config, [*(overrides or []), f"data.scene={scene}",
                                           f"data.protocol={protocol}", f"run.seed={seed}",
                                           f"run.device={device}"])
                fit(cfg, run_dir, resume=True, progress=progress)
                report = evaluate_run(run_dir, "test", samples=20, seed=seed, device=device,
                                      report=None, save_samples=run_dir / "test_samples.npz",
                                      progress=progress)
                report["train_seconds"] = round(training_seconds(run_dir), 1)
                report["commands"] = [command]
                _write_report(report_path, report)
            if nll and "anll" not in report:  # best-of-20 in the run's precision, NLL in nll_precision
                _add_nll(report, report_path, command, seed, device, progress, nll_precision, nll_max_agents)
            rows.append({"seed": seed, "scene": scene, **report})
            if progress:
                print(f"{model} {protocol} seed {seed} {scene}: ADE {report['ade']:.3f} FDE {report['fde']:.3f} "
                      f"(constant velocity {report['constant_velocity']['ade']:.3f}/"
                      f"{report['constant_velocity']['fde']:.3f})", file=sys.stderr)
    if nll and (figures is not None or results is not None):
        nll_figures(Path(out), protocol, Path(figures) if figures is not None else Path(results).parent / "figures")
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


def _write_report(path: Path, report: dict) -> None:
    write_text_atomic(path, json.dumps(report, indent=2))


def _add_nll(report: dict, report_path: Path, command: str, seed: int, device: str, progress: bool,
             precision: str | None, max_agents: int | None) -> None:
    """Score KDE-NLL on the test split (sampled in ``precision``; None: the run's), put its keys into
    ``report`` and rewrite ``report_path``.

    The best-of-20 report is on disk before this starts, so a run stopped while the 2000-sample
    draws are made keeps it; the next ``bitrap reproduce --nll`` scores the NLL alone.
    """
    report.update(nll_of_run(report_path.parent, "test", seed=seed, device=device, progress=progress,
                             precision=precision, nll_max_agents=max_agents))
    if command not in report.get("commands", []):
        report["commands"] = [*report.get("commands", []), command]
    _write_report(report_path, report)


def nll_figures(out: Path, protocol: str, folder: Path) -> list[Path]:
    """Per-step KDE-NLL curves, one PNG per scene, for every setting of ``protocol`` scored with --nll.

    The curves are also kept in a JSON next to each PNG, so that a model whose run folder is gone
    (another machine, a pruned ``runs/``) keeps its line when the figure is redrawn, as its table row does.
    Each model is drawn from seed 0; a model scored only on other seeds is drawn from its lowest seed,
    labelled "model (seed N)", until a seed-0 curve replaces it.
    """
    from bitrap.plot import plot_nll_curves

    paths = []
    for scene in SCENES:
        stem = folder / f"nll_per_step_{protocol}_{scene}"
        curves = _kept_curves(stem.with_suffix(".json"))
        found = False
        for model, seed, values in _scored_curves(out, protocol, scene):
            label = model if seed == 0 else f"{model} (seed {seed})"
            if seed != 0 and model in curves:
                continue  # a seed-0 curve, kept from an earlier call, stays the model's line
            if seed == 0:
                curves = {k: v for k, v in curves.items() if not k.startswith(f"{model} (seed ")}
            curves[label] = values
            found = True
        if found:
            curves = dict(sorted(curves.items()))
            write_text_atomic(stem.with_suffix(".json"), json.dumps(curves, indent=1) + "\n")
            paths.append(plot_nll_curves(curves, stem.with_suffix(".png"),
                                         f"ETH-UCY {scene}, protocol {protocol}: KDE-NLL per step"))
    return paths


def _scored_curves(out: Path, protocol: str, scene: str) -> list[tuple[str, int, list[float]]]:
    """(model, seed, per-step NLL) of each model scored with --nll on ``scene``: its lowest such seed."""
    found: dict[str, tuple[int, list[float]]] = {}
    for report in (out / "eth_ucy").glob(f"*-{protocol}/seed*/{scene}/test_report.json"):
        model = report.parents[2].name.removesuffix(f"-{protocol}")
        seed_name = report.parents[1].name.removeprefix("seed")
        if not seed_name.isdigit():
            continue
        r = json.loads(report.read_text())
        seed = int(seed_name)
        if "nll_per_step" in r and (model not in found or seed < found[model][0]):
            found[model] = (seed, [float(v) for v in r["nll_per_step"]])
    return [(model, seed, values) for model, (seed, values) in sorted(found.items())]


def _kept_curves(path: Path) -> dict[str, list[float]]:
    """Curves saved by an earlier :func:`nll_figures` call ({model: per-step NLL}); empty when there are none."""
    if not path.exists():
        return {}
    try:
        curves = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); delete it to redraw the figure from runs on disk") from None
    if not isinstance(curves, dict) or not all(
            isinstance(v, list) and all(isinstance(x, (int, float)) for x in v) for v in curves.values()):
        raise ValueError(f"{path}: expected {{model: [per-step NLL, ...]}}; delete it to redraw from runs on disk")
    return curves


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
            mark = "*" if r.get("nll_stride", 1) > 1 else ""
            out += f" {r['anll']:.2f}{mark} | {r['fnll']:.2f}{mark} |" if "anll" in r else " – | – |"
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
    averages = _seed_averages(rows)
    for seed, avg in averages.items():
        lines.append(f"| **average** | {seed} | |{cells(avg, None)} {avg['train_seconds']:.0f} |")
    strided = [f"{r['scene']} every {_ordinal(r['nll_stride'])} window ({r['nll_agents']} agents)"
               for r in rows if r.get("nll_stride", 1) > 1]
    if strided:
        lines += ["", "\\* NLL on a regular subsample of the test windows: " + "; ".join(dict.fromkeys(strided)) + "."]
    return "\n".join(lines + _seed_summary(rows, averages, has_nll) + _unrounded_line(rows))


#: Measures of a scene row kept unrounded in the section (key, digits of the table cell).
_ROW_MEASURES = (("ade", 3), ("fde", 3), ("cv_ade", 3), ("cv_fde", 3), ("fde_ml", 3), ("anll", 2), ("fnll", 2))
#: The hidden line that carries them: ``<!-- bitrap:unrounded {"<scene>:<seed>": {measure: value}} -->``.
_UNROUNDED_LINE = re.compile(r"^<!-- bitrap:unrounded (\{.*\}) -->$", re.M)


def _row_measures(r: dict) -> dict[str, float]:
    flat = {**r, "cv_ade": r["constant_velocity"]["ade"], "cv_fde": r["constant_velocity"]["fde"]}
    return {k: float(flat[k]) for k, _ in _ROW_MEASURES if k in flat}


def _unrounded_line(rows: list[dict]) -> list[str]:
    """A hidden (HTML comment) line with the unrounded measures of every row that has them, so that
    rows read back from the document (:func:`_rows_from_table`) give the same means as the reports.
    Rows that were themselves read back from rounded cells (``rounded``) are left out."""
    values = {f"{r['scene']}:{r['seed']}": _row_measures(r) for r in rows if not r.get("rounded")}
    return ["", f"<!-- bitrap:unrounded {json.dumps(values, separators=(',', ':'))} -->"] if values else []


def _seed_averages(rows: list[dict]) -> dict[int, dict]:
    """Per seed whose five scenes all have a row: the mean over scenes of each measure that every row
    has (constant velocity as ``cv_ade`` / ``cv_fde``) and the summed ``train_seconds``."""
    averages = {}
    for seed in sorted({r["seed"] for r in rows}):
        rs = [r for r in rows if r["seed"] == seed]
        if {r["scene"] for r in rs} != set(SCENES):
            continue
        avg = {k: _mean(rs, k) for k in ("ade", "fde", "fde_ml", "anll", "fnll") if all(k in r for r in rs)}
        avg["cv_ade"] = _mean(rs, "ade", "constant_velocity")
        avg["cv_fde"] = _mean(rs, "fde", "constant_velocity")
        avg["train_seconds"] = sum(r.get("train_seconds", 0) for r in rs)
        averages[seed] = avg
    return averages


def _seed_summary(rows: list[dict], averages: dict[int, dict], has_nll: bool) -> list[str]:
    """Lines of a mean ± sample-standard-deviation table over seeds, for the scenes that have two
    or more seeds, plus a row over ``averages`` (:func:`_seed_averages`) when two or more seeds have
    all five scenes (none of these: no lines).
    A measure that only some of a group's seeds have (NLL scored on fewer seeds) is summarised over
    those seeds, named after the cell ("1.20 ± 0.10 (0,2)"); one such seed or none gives "–"."""
    keys = ["ade", "fde"] + (["anll", "fnll"] if has_nll else [])
    groups: list[tuple[str, list[dict]]] = []
    for scene in SCENES:
        rs = sorted((r for r in rows if r["scene"] == scene), key=lambda r: r["seed"])
        if len(rs) > 1:
            groups.append((scene, rs))
    if len(averages) > 1:
        groups.append(("**average**", [{"seed": seed, **avg} for seed, avg in averages.items()]))
    if not groups:
        return []

    def stat(rs: list[dict], key: str, digits: int) -> str:
        having = [r for r in rs if key in r]
        if len(having) < 2:
            return "–"
        values = [r[key] for r in having]
        cell = f"{statistics.mean(values):.{digits}f} ± {statistics.stdev(values):.{digits}f}"
        return cell if len(having) == len(rs) else f"{cell} ({','.join(str(r['seed']) for r in having)})"

    head = "| scene | seeds | ADE | FDE |" + (" ANLL | FNLL |" if has_nll else "")
    out = ["", "Over seeds: mean ± sample standard deviation (n − 1) over the listed seeds, or over the seeds "
           "named in brackets where only those have the measure; the average row takes the per-seed averages "
           "of the seeds that have all five scenes.", "",
           head, "|" + "---|" * (head.count("|") - 1)]
    for name, rs in groups:
        cells = [stat(rs, k, 3 if k in ("ade", "fde") else 2) for k in keys]
        out.append(f"| {name} | {','.join(str(r['seed']) for r in rs)} | " + " | ".join(cells) + " |")
    return out


def _avg_ref(ref: dict) -> tuple[float, float]:
    return (sum(v[0] for v in ref.values()) / len(ref), sum(v[1] for v in ref.values()) / len(ref))


#: A table_markdown average row; group 1 is its seed.
_AVERAGE_LINE = re.compile(r"^\| \*\*average\*\* \| (\d+) \|.*$", re.M)
#: A row of the over-seeds summary; group 1 is the scene (or **average**), group 2 its seeds ("0,1").
_SUMMARY_LINE = re.compile(r"^\| (\w+|\*\*average\*\*) \| (\d+(?:,\d+)+) \|.*$", re.M)


def _markers(model: str, protocol: str) -> tuple[str, str]:
    """The start and end comments of one ETH-UCY setting's section of the results document."""
    return f"<!-- bitrap:eth_ucy:{model}:{protocol}:start -->", f"<!-- bitrap:eth_ucy:{model}:{protocol}:end -->"


def write_table(path: Path, model: str, protocol: str, rows: list[dict], command: str) -> None:
    """Replace (or append) this setting's section of the results document.

    Scene rows of the section's earlier version whose runs are no longer on disk are read back
    from it and kept (with their commands and NLL footnote; a logged note names them), so running
    some scenes never drops the others, and the average covers all five once all have a row.
    Kept rows take their unrounded values from the section's hidden ``bitrap:unrounded`` line, so
    averages and over-seeds rows come out as from the reports; a row the line lacks (a document
    written before it existed, or a cell edited by hand) uses its rounded cells, within 0.0005.
    """
    start, end = _markers(model, protocol)
    old_averages: dict[str, str] = {}
    old_summaries: dict[tuple[str, str], str] = {}
    if path.exists() and (old := _section_pattern(start, end).search(path.read_text())):
        if not rows:
            return  # nothing on disk: the section stays exactly as it is
        kept, old_commands = _rows_from_table(old.group(0), {(r["scene"], r["seed"]) for r in rows})
        if kept:
            log.info("%s: kept the rows of %s from the document (no report on disk)", path,
                     ", ".join(f"{r['scene']} seed {r['seed']}" for r in kept))
            command = "`, `".join(sorted({c for c in (*command.split("`, `"), *old_commands) if c}))
            order = {s: i for i, s in enumerate(SCENES)}
            # A seed with no report on disk keeps its average line, and a scene (or the average) whose
            # seeds all lack one keeps its over-seeds line: an older document may lack the unrounded
            # values, and those lines were computed from them.
            fresh = {(r["scene"], str(r["seed"])) for r in rows}
            fresh_seeds = {seed for _, seed in fresh}
            old_averages = {m[1]: m[0] for m in _AVERAGE_LINE.finditer(old.group(0)) if m[1] not in fresh_seeds}
            old_summaries = {(m[1], m[2]): m[0] for m in _SUMMARY_LINE.finditer(old.group(0))
                             if not any((m[1], s) in fresh or (m[1] == "**average**" and s in fresh_seeds)
                                        for s in m[2].split(","))}
            rows = sorted([*rows, *kept], key=lambda r: (r["seed"], order.get(r["scene"], 99)))
    table = table_markdown(model, protocol, rows, command)
    table = _AVERAGE_LINE.sub(lambda m: old_averages.get(m[1], m[0]), table)
    table = _SUMMARY_LINE.sub(lambda m: _same_columns(old_summaries.get((m[1], m[2])), m[0]), table)
    body = f"{start}\n### ETH-UCY, {model}, protocol `{protocol}`\n\n{table}\n{end}"
    _write_section(path, start, end, body)


def _same_columns(old: str | None, new: str) -> str:
    """``old`` where it has ``new``'s columns (a table that gained NLL columns recomputes its lines), else ``new``."""
    return old if old is not None and old.count("|") == new.count("|") else new


def _rows_from_table(section: str, on_disk: set[tuple[str, int]]) -> tuple[list[dict], list[str]]:
    """Read back the scene rows of a :func:`table_markdown` section that are not in ``on_disk``.

    Returns the rows (as report-like dicts: ade, fde, constant_velocity, and fde_ml, anll, fnll,
    nll_stride, nll_agents, train_seconds where the table has them) and the section's commands.
    A row's measures are the unrounded ones of the hidden line (:func:`_unrounded_line`) when every
    cell agrees with them; otherwise the cells, and the row is marked ``rounded``.
    """
    unrounded = _read_unrounded(section)
    lines = section.splitlines()
    header = next((x for x in lines if x.startswith("| scene | seed |")), None)
    if header is None:
        return [], []
    names = [c.strip() for c in header.strip("|").split("|")]
    strides = {m[1]: (int(m[2]), int(m[3])) for line in lines if line.startswith("\\* NLL on")
               for m in re.finditer(r"(\w+) every (\d+)\w\w window \((\d+) agents\)", line)}
    commands = next((x.removeprefix("Command(s): `").rstrip().removesuffix("`").split("`, `")
                     for x in lines if x.startswith("Command(s): `")), [])
    kept = []
    for line in lines:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != len(names) or cells[0] not in SCENES or not cells[1].isdigit():
            continue
        scene, seed = cells[0], int(cells[1])
        if (scene, seed) in on_disk:
            continue
        col = dict(zip(names[7:], cells[7:]))  # optional columns by name, after the fixed seven
        row = {"scene": scene, "seed": seed, "n_agents": int(cells[2]), "ade": float(cells[3]),
               "fde": float(cells[4]), "constant_velocity": {"ade": float(cells[5]), "fde": float(cells[6])}}
        if col.get("FDE-ML", "–") != "–":
            row["fde_ml"] = float(col["FDE-ML"])
        if col.get("ANLL", "–") != "–":
            row["anll"], row["fnll"] = float(col["ANLL"].rstrip("*")), float(col["FNLL"].rstrip("*"))
            if col["ANLL"].endswith("*") and scene in strides:
                row["nll_stride"], row["nll_agents"] = strides[scene]
        if col.get("train s", "–") != "–":
            row["train_seconds"] = float(col["train s"])
        exact = unrounded.get(f"{scene}:{seed}")
        cells_of = _row_measures(row)
        if exact is not None and exact.keys() == cells_of.keys() and all(
                f"{exact[k]:.{digits}f}" == f"{cells_of[k]:.{digits}f}" for k, digits in _ROW_MEASURES if k in exact):
            row.update({k: exact[k] for k in ("ade", "fde", "fde_ml", "anll", "fnll") if k in exact})
            row["constant_velocity"] = {"ade": exact["cv_ade"], "fde": exact["cv_fde"]}
        else:
            if exact is not None:
                log.warning("%s seed %d: the table's cells differ from its unrounded values; using the cells",
                            scene, seed)
            row["rounded"] = True
        kept.append(row)
    return kept, commands


def read_table_rows(path: Path, model: str, protocol: str) -> list[dict]:
    """The scene rows of one ETH-UCY section of a results document (``write_table``'s format), as
    report-like dicts with unrounded values where the section's hidden line has them.

    Raises ``ValueError`` naming the file and the section when the document has no such section.
    """
    start, end = _markers(model, protocol)
    section = _section_pattern(start, end).search(Path(path).read_text())
    if section is None:
        raise ValueError(f"{path}: no section {start} ... {end}")
    rows, _ = _rows_from_table(section.group(0), set())
    return rows


def _read_unrounded(section: str) -> dict[str, dict[str, float]]:
    """The ``{"<scene>:<seed>": {measure: value}}`` of a section's hidden line; empty when it has none."""
    m = _UNROUNDED_LINE.search(section)
    if m is None:
        return {}
    try:
        values = json.loads(m[1])
    except json.JSONDecodeError:
        values = None
    if not isinstance(values, dict) or not all(
            isinstance(v, dict) and all(isinstance(x, (int, float)) for x in v.values()) for v in values.values()):
        log.warning("the bitrap:unrounded line is not {scene:seed: {measure: number}}; using the table's cells")
        return {}
    return values


def _section_pattern(start: str, end: str) -> re.Pattern:
    return re.compile(re.escape(start) + ".*?" + re.escape(end), re.S)


def _write_section(path: Path, start: str, end: str, body: str) -> None:
    """Replace the document's start..end section by ``body`` (or append it), atomically."""
    text = path.read_text() if path.exists() else "# Results\n"
    pattern = _section_pattern(start, end)
    text = pattern.sub(lambda _: body, text) if pattern.search(text) else text.rstrip() + "\n\n" + body + "\n"
    write_text_atomic(path, text)


# -- first-person view (JAAD, PIE): Table I ---------------------------------------------------------
#: Table I of Yao et al. (RA-L 2021), JAAD: MSE 0.5/1.0/1.5 s, C-MSE, CF-MSE (squared pixels), KDE-NLL.
PAPER_JAAD = {"bitrap_np": (38, 94, 222, 177, 565, 18.9), "bitrap_gmm": (153, 250, 585, 501, 998, 16.0),
              "bitrap_d": (93, 378, 1206, 1105, 4565, None), "lstm": (289, 569, 1558, None, None, None),
              "linear": (233, 857, 2303, None, None, None)}
BOX_KEYS = ("mse_15", "mse_30", "mse_45", "cmse", "cfmse")
BOX_MODELS = ("bitrap_np", "bitrap_np_velocity", "bitrap_gmm", "bitrap_d", "bitrap_d_velocity", "lstm")


def reproduce_boxes(benchmark: str = "jaad", model: str = "bitrap_np", seeds: tuple[int, ...] = (0,),
                    out: str | Path = "runs/reproduce", config: str | Path | None = None,
                    overrides: list[str] | None = None, results: str | Path | None = "docs/results.md",
                    device: str = "auto", command: str | None = None, progress: bool = True, nll: bool = False,
                    nll_max_agents: int | None = 1000) -> list[dict]:
    """Train + evaluate ``configs/<benchmark>/<model>.yaml`` (JAAD or PIE boxes) per seed; resumable.

    Runs live under ``<out>/<benchmark>/<model>/seed<seed>``. The table in ``results`` gathers every
    model of the benchmark that has a report (and keeps, as they were, the rows of runs no longer on
    disk), with the Kalman and constant-velocity baselines measured on the same windows and the
    paper's Table I for JAAD.
    """
    if benchmark not in ("jaad", "pie"):
        raise ValueError(f"benchmark={benchmark!r}: expected jaad or pie")
    config = Path(config) if config else Path("configs") / benchmark / f"{model}.yaml"
    command = command or f"bitrap reproduce {benchmark} --model {model} --seeds {','.join(map(str, seeds))}"
    rows = []
    for seed in seeds:
        run_dir = Path(out) / benchmark / model / f"seed{seed}"
        report_path = run_dir / "test_report.json"
        if report_path.exists():
            report = json.loads(report_path.read_text())
        else:
            cfg = load_config(config, [*(overrides or []), f"run.seed={seed}", f"run.device={device}"])
            fit(cfg, run_dir, resume=True, progress=progress)
            report = evaluate_run(run_dir, "test", samples=20, seed=seed, device=device, progress=progress)
            report["train_seconds"] = round(training_seconds(run_dir), 1)
            report["commands"] = [command]
            _write_report(report_path, report)
        if nll and "anll" not in report:
            _add_nll(report, report_path, command, seed, device, progress, None, nll_max_agents)
        rows.append({"seed": seed, "model": model, **report})
        if progress:
            b = report["box"]
            print(f"{benchmark} {model} seed {seed}: MSE {b['mse_15']:.0f}/{b['mse_30']:.0f}/{b['mse_45']:.0f} "
                  f"C-MSE {b['cmse']:.0f} CF-MSE {b['cfmse']:.0f}", file=sys.stderr)
    if results is not None:
        reports = sorted(Path(out, benchmark).glob("*/seed*/test_report.json"))
        table = [{"model": p.parents[1].name, "seed": int(p.parent.name[4:]), **json.loads(p.read_text())}
                 for p in reports]
        write_box_table(Path(results), benchmark, table)
    return rows


def box_table_markdown(benchmark: str, rows: list[dict], kept: dict[tuple[str, int], str] | None = None,
                       kept_notes: list[str] | None = None) -> str:
    """Per model and seed: box MSEs, C-MSE, CF-MSE (and NLL); baselines; the paper's Table I.

    ``kept`` maps (model, seed) to a finished row line of an earlier table whose run is no longer
    on disk; it is shown as it was, with its ``kept_notes`` (its NLL-subsampling footnote items).
    """
    head = "| model | seed | samples | MSE 0.5 s | MSE 1.0 s | MSE 1.5 s | C-MSE | CF-MSE | NLL | train s | command |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    order = {m: i for i, m in enumerate(BOX_MODELS)}
    entries = [((r["model"], r["seed"]), r) for r in rows] + list((kept or {}).items())
    for (model, seed), r in sorted(entries, key=lambda e: (order.get(e[0][0], 99), e[0][1])):
        if isinstance(r, str):
            lines.append(r)
            continue
        b = r["box"]
        nll = f"{r['anll']:.1f}" + ("*" if r.get("nll_stride", 1) > 1 else "") if "anll" in r else "–"
        cells = " | ".join(f"{b[k]:.0f}" for k in BOX_KEYS)
        lines.append(f"| {model} | {seed} | {r['samples']} | {cells} | {nll} | "
                     f"{r.get('train_seconds', '–')} | `{'`, `'.join(r.get('commands', []))}` |")
    if rows:
        first = rows[0]
        for name, res in (("Kalman filter, constant velocity (ours)", first["kalman"]["box"]),
                          ("constant velocity, last step (ours)", first["constant_velocity"]["box"])):
            lines.append(f"| {name} | – | 1 | " + " | ".join(f"{res[k]:.0f}" for k in BOX_KEYS) + " | – | – | – |")
    if benchmark == "jaad":
        for name, ref in PAPER_JAAD.items():
            cells = " | ".join("–" if v is None else str(v) for v in ref[:5])
            lines.append(f"| paper: {name} | – | {20 if name in ('bitrap_np', 'bitrap_gmm') else 1} | {cells} | "
                         f"{ref[5] if ref[5] is not None else '–'} | – | Yao et al. 2021, Table I |")
    strided = sorted({f"{r['model']}: every {_ordinal(r['nll_stride'])} test window ({r['nll_agents']} windows)"
                      for r in rows if r.get("nll_stride", 1) > 1} | set(kept_notes or []))
    notes = ["", "Squared pixels on x1, y1, x2, y2 (MSE over the first 15/30/45 frames) and box centres "
             "(C-MSE over 45 frames, CF-MSE at the last); best of 20 samples per window for the stochastic "
             "models (minimum of the window's averaged error), then the mean over windows. NLL: KDE-NLL of the "
             "4-d pixel box from 2000 samples per window, averaged over the 45 steps, clipped at -20."]
    if strided:
        notes += ["", "\\* NLL on a regular subsample of the test windows: " + "; ".join(dict.fromkeys(strided)) + "."]
    return "\n".join(lines + notes)


def write_box_table(path: Path, benchmark: str, rows: list[dict]) -> None:
    """Replace (or append) the benchmark's Table-I section of the results document.

    Rows of the section's earlier version whose runs are no longer on disk are kept as they were
    (a logged note names them), so re-running one model never drops another model's row.
    """
    start, end = f"<!-- bitrap:{benchmark}:start -->", f"<!-- bitrap:{benchmark}:end -->"
    name = {"jaad": "JAAD", "pie": "PIE"}[benchmark]
    kept, kept_notes = {}, []
    if path.exists() and (old := _section_pattern(start, end).search(path.read_text())):
        on_disk = {(r["model"], r["seed"]) for r in rows}
        for line in old.group(0).splitlines():
            m = re.match(r"\| (\w+) \| (\d+) \| ", line)
            if m and (m[1], int(m[2])) not in on_disk:
                kept[(m[1], int(m[2]))] = line
            if line.startswith("\\* NLL on a regular subsample"):
                items = line.split(": ", 1)[1].rstrip(".").split("; ")
                kept_notes = [i for i in items if i.split(":")[0] in {k[0] for k in kept}]
        if kept:
            log.info("%s: kept the rows of %s from the document (no report on disk)", path,
                     ", ".join(f"{m} seed {s}" for m, s in sorted(kept)))
    body = (f"{start}\n### {name}: box prediction (Table I)\n\n"
            f"{box_table_markdown(benchmark, rows, kept, kept_notes)}\n{end}")
    _write_section(path, start, end, body)
