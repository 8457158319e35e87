"""Command line: ``bitrap train|eval|reproduce|demo|bench|plot|predict|export|navsim|data``. Each verb parses its
arguments, calls the Python API and prints; nothing here exists only in the CLI."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

EXAMPLES = {
    "train": "bitrap train configs/eth_ucy/bitrap_np.yaml --set data.scene=hotel --out runs/np_hotel",
    "eval": "bitrap eval runs/np_hotel --split test --samples 20 --report hotel.json --save-samples hotel.npz",
    "reproduce": "bitrap reproduce eth_ucy --model bitrap_np --protocol honest",
    "demo": "bitrap demo --out runs/demo",
    "bench": "bitrap bench --out docs/benchmarks.md",
    "plot": "bitrap plot runs/np_hotel --split test --out plots/",
    "data": "bitrap data download eth-ucy --to data/eth_ucy",
    "predict": "bitrap predict --model runs/np_hotel --tracks tracks.csv --fps 2.5 --out preds.csv --plot preds.png",
    "export": "bitrap export runs/np_hotel --onnx np_hotel.onnx",
    "navsim": "bitrap navsim runs/np_hotel --scene hotel --paths 100 --samples 2000 --repeats 5 --out navsim/",
}


def _checkpoint_arg(name: str) -> str:
    from bitrap.checkpoint import checkpoint_name

    try:
        return checkpoint_name(name)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected a positive integer")
    return value


def _seed_list(text: str) -> tuple[int, ...]:
    """``--seeds 0,1,2`` -> (0, 1, 2); ValueError naming the option otherwise."""
    try:
        return tuple(int(s) for s in text.split(","))
    except ValueError:
        raise ValueError(f"--seeds {text!r}: expected comma-separated integers, e.g. 0,1,2") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bitrap", description="BiTraP trajectory prediction (Yao et al., RA-L 2021)")
    sub = p.add_subparsers(dest="verb", required=True)

    def add(name: str, help_: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_, description=help_, epilog=f"example: {EXAMPLES[name]}",
                              formatter_class=argparse.RawDescriptionHelpFormatter)

    t = add("train", "train a model from a YAML config")
    t.add_argument("config", help="YAML config (configs/...)")
    t.add_argument("--out", help="run directory to write (required unless --print-config)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, repeatable")
    t.add_argument("--max-epochs", type=int, help="shorthand for --set optim.epochs=N --set optim.min_steps=0")
    t.add_argument("--data-root", help="data root (default: $BITRAP_DATA)")
    t.add_argument("--device", help="auto | cpu | cuda | cuda:N (default: the config's run.device)")
    t.add_argument("--resume", action="store_true",
                   help="continue from the run's latest checkpoint (checkpoints/partial inside an epoch, else last)")
    t.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    t.add_argument("--no-progress", action="store_true")

    e = add("eval", "evaluate a run's checkpoint on a split")
    e.add_argument("run_dir")
    e.add_argument("--split", default="test", choices=["train", "val", "test"])
    e.add_argument("--samples", type=_positive_int, default=20)
    e.add_argument("--seed", type=int, default=0, help="sampling seed (stored in the report)")
    e.add_argument("--checkpoint", default="best", type=_checkpoint_arg,
                   help="best (chosen on validation), last, or epoch_NNN (runs trained with run.keep_epochs=true)")
    e.add_argument("--report", help="write the metrics JSON here")
    e.add_argument("--save-samples", help="write obs/gt/pred (world frame) to this .npz")
    e.add_argument("--nll", action="store_true", help="also KDE-NLL (anll, fnll, per step) from --nll-samples")
    e.add_argument("--nll-samples", type=_positive_int, default=2000)
    e.add_argument("--nll-max-agents", type=_positive_int, help="score the NLL on every n-th window, n chosen to keep "
                   "at most this many (default: all)")
    e.add_argument("--precision", choices=["fp32", "bf16"], help="sampling precision (default: the run's)")
    e.add_argument("--data-root")
    e.add_argument("--device", default="auto")
    e.add_argument("--no-progress", action="store_true")

    r = add("reproduce", "train and evaluate a paper setting on every scene, write docs/results.md")
    r.add_argument("benchmark", choices=["eth_ucy", "jaad", "pie"])
    r.add_argument("--model", default="bitrap_np",
                   help="setting = configs/<benchmark>/<model>.yaml, any file stem there; the paper's: "
                        "eth_ucy: bitrap_np, bitrap_gmm, bitrap_gmm_nobiloss, trap_np, bitrap_d; "
                        "jaad / pie: bitrap_np, bitrap_gmm, bitrap_d, lstm")
    r.add_argument("--nll", action="store_true", help="also KDE-NLL from 2000 samples per agent")
    r.add_argument("--nll-max-agents", type=_positive_int, help="per scene, NLL on every n-th test window so that at "
                   "most this many are scored (default: all on eth_ucy, 1000 on jaad / pie)")
    r.add_argument("--nll-precision", choices=["fp32", "bf16"],
                   help="sampling precision for the NLL samples only (default: the run's)")
    r.add_argument("--protocol", default="honest", choices=["honest", "legacy"])
    r.add_argument("--seeds", default="0", help="comma-separated seeds")
    r.add_argument("--scenes", default="eth,hotel,univ,zara1,zara2")
    r.add_argument("--out", default="runs/reproduce")
    r.add_argument("--config", help="config YAML (default configs/<benchmark>/<model>.yaml)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument("--max-epochs", type=int)
    r.add_argument("--results", default="docs/results.md", help="results document to update")
    r.add_argument("--figures", help="eth_ucy with --nll: folder for the per-step KDE-NLL figures "
                   "(default: figures/ next to --results)")
    r.add_argument("--device", default="auto")
    r.add_argument("--no-progress", action="store_true")

    d = add("demo", "train briefly on simulated walkers, compare with constant velocity, plot")
    d.add_argument("--out", default="runs/demo")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--steps", type=_positive_int, default=600, help="training steps")

    b = add("bench", "measure training-step and inference speed")
    b.add_argument("--out", default="docs/benchmarks.md")
    b.add_argument("--threads", type=int, default=2)
    b.add_argument("--repeats", type=_positive_int, default=20)
    b.add_argument("--sections", default="train,inference,online,onnx,predict,kde",
                   help="comma-separated sections to measure; the others keep their figures from --out's .json")

    pl = add("plot", "plot sampled futures of a run on a split")
    pl.add_argument("run_dir")
    pl.add_argument("--split", default="test", choices=["train", "val", "test"])
    pl.add_argument("--out", required=True, help="folder for the PNGs")
    pl.add_argument("--agents", type=_positive_int, default=6)
    pl.add_argument("--samples", type=_positive_int, default=20)
    pl.add_argument("--seed", type=int, default=0)
    pl.add_argument("--data-root")

    pr = add("predict", "predict futures for tracks in a frame,agent,x,y CSV")
    pr.add_argument("--model", required=True, help="shipped model name (eth-ucy-np, eth-ucy-gmm, "
                    "eth-ucy-np-small), run directory or .safetensors checkpoint")
    pr.add_argument("--tracks", required=True, help="CSV with columns frame, agent, x, y")
    pr.add_argument("--fps", type=float, default=2.5, help="frame rate of the 'frame' column (default 2.5)")
    pr.add_argument("--samples", type=_positive_int, default=20)
    pr.add_argument("--seed", type=int, default=0)
    pr.add_argument("--out", required=True, help="preds.csv (frame, agent, sample, x, y) or preds.npz")
    pr.add_argument("--plot", help="also draw past, samples and goals to this PNG")
    pr.add_argument("--device", default="cpu")

    ex = add("export", "export a run's model to ONNX (latent noise as explicit inputs), or ship it as fp16")
    ex.add_argument("run_dir")
    ex.add_argument("--onnx", help="output .onnx path")
    ex.add_argument("--ship", metavar="NAME", help="store as shipped model NAME (fp16 + model card)")
    ex.add_argument("--ship-dir", help="folder for --ship (default: the package's bitrap/weights/)")
    ex.add_argument("--trained-by", help="for --ship: the command that trained the run (default: bitrap train "
                    "RUN/config.yaml, the run's full resolved config)")
    ex.add_argument("--checkpoint", default="best", choices=["best", "last"])

    nv = add("navsim", "robot-navigation simulation: safest-path collision rate, ROC and P-R")
    nv.add_argument("run_dir", nargs="+", help="run directory; several (e.g. the five leave-one-out runs) are "
                    "simulated one after another in one process, each into OUT/<run folder name>/")
    nv.add_argument("--scene", help="ETH-UCY test scene (default: the run's; one run only)")
    nv.add_argument("--paths", type=_positive_int, default=100)
    nv.add_argument("--samples", type=_positive_int, default=2000)
    nv.add_argument("--repeats", type=_positive_int, default=5)
    nv.add_argument("--seed", type=int, default=0)
    nv.add_argument("--kde", default="per-step", choices=["per-step", "pooled"])
    nv.add_argument("--precision", choices=["fp32", "bf16"], help="sampling precision (default: the run's)")
    nv.add_argument("--control", default="box", choices=["box", "corridor"],
                    help="Bezier control points: uniform in the start-goal rectangle (box, default) or within "
                         "+-0.6 path lengths of the straight line (corridor)")
    nv.add_argument("--max-scenes", type=_positive_int,
                    help="simulate every n-th frame group, the smallest n giving at most this many scenes "
                         "(default: all; for univ and zara2, where sampling dominates)")
    nv.add_argument("--results", default="docs/results.md", help="results document whose navsim table gets "
                    "this row ('' to skip)")
    nv.add_argument("--no-compile", action="store_true",
                    help="run the model and the KDE kernels eagerly, not through torch.compile (slower; scores "
                         "equal to ~1e-15)")
    nv.add_argument("--no-progress", action="store_true")
    nv.add_argument("--device", default="auto")
    nv.add_argument("--out", required=True)

    dd = add("data", "data-set utilities")
    dsub = dd.add_subparsers(dest="data_verb", required=True)
    dl = dsub.add_parser("download", help="download and verify a data set")
    dl.add_argument("name", choices=["eth-ucy"])
    dl.add_argument("--to", required=True, help="destination folder")
    dl.add_argument("--url", help="base URL (default: the pinned Trajectron++ commit on GitHub)")
    st = dsub.add_parser("stats", help="window and track counts per split (the protocol's windows)")
    st.add_argument("name", choices=["eth-ucy", "jaad", "pie"])
    st.add_argument("--data-root", help="folder holding eth_ucy/, jaad/, pie/ (default: $BITRAP_DATA)")
    st.add_argument("--protocol", default="honest", choices=["honest", "legacy"])
    return p


def _overrides(a) -> list[str]:
    """--set values, plus --max-epochs N as optim.epochs=N with min_steps off (N epochs means N)."""
    overrides = list(a.set)
    if a.max_epochs is not None:
        overrides += [f"optim.epochs={a.max_epochs}", "optim.min_steps=0"]
    return overrides


def _train(a) -> int:
    from bitrap.config import load_config
    from bitrap.train import fit

    overrides = _overrides(a)
    if a.data_root:
        overrides.append(f"data.root={a.data_root}")
    if a.device:
        overrides.append(f"run.device={a.device}")
    cfg = load_config(a.config, overrides)
    if a.print_config:
        import yaml

        print(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
        return 0
    if not a.out:
        raise ValueError("--out DIR is required (the run directory to write)")
    res = fit(cfg, a.out, resume=a.resume, progress=not a.no_progress)
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"best epoch {res.best_epoch}: val {json.dumps(res.best_val)}; {res.seconds:.0f} s; run in {res.run_dir}")
    return 0


def _eval(a) -> int:
    from bitrap.evaluate import evaluate_run

    rep = evaluate_run(a.run_dir, a.split, a.samples, a.seed, a.checkpoint, a.device, a.data_root,
                       a.report, a.save_samples, nll=a.nll, nll_samples=a.nll_samples,
                       nll_max_agents=a.nll_max_agents, precision=a.precision, progress=not a.no_progress)
    cv = rep["constant_velocity"]
    print(f"{a.split}: {rep['n_agents']} agents, best-of-{rep['samples']} ADE {rep['ade']:.4f} FDE {rep['fde']:.4f} "
          f"(constant velocity {cv['ade']:.4f}/{cv['fde']:.4f})")
    if "fde_ml" in rep:
        print(f"most-likely path: ADE {rep['ade_ml']:.4f} FDE {rep['fde_ml']:.4f}")
    if a.nll:
        print(f"KDE-NLL ({rep['nll_samples']} samples, {rep['nll_agents']} agents): ANLL {rep['anll']:.3f} "
              f"FNLL {rep['fnll']:.3f}, {100 * rep['nll_clipped']:.1f} % of agent-steps at the clip "
              f"({rep['nll_seconds_sampling']} s sampling, {rep['nll_seconds_kde']} s KDE)")
    return 0


def _reproduce(a) -> int:
    from bitrap.reproduce import reproduce_eth_ucy

    overrides = _overrides(a)
    command = "bitrap " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("bitrap") else None
    seeds = _seed_list(a.seeds)
    if a.benchmark in ("jaad", "pie"):
        from bitrap.reproduce import reproduce_boxes

        unused = [opt for opt, given in (("--protocol", a.protocol != "honest"),
                                         ("--scenes", a.scenes != "eth,hotel,univ,zara1,zara2"),
                                         ("--nll-precision", a.nll_precision is not None),
                                         ("--figures", a.figures is not None)) if given]
        if unused:
            raise ValueError(f"{', '.join(unused)}: only for eth_ucy, not {a.benchmark}")

        reproduce_boxes(a.benchmark, a.model, seeds, a.out, a.config, overrides, a.results, a.device, command,
                        progress=not a.no_progress, nll=a.nll, nll_max_agents=a.nll_max_agents or 1000)
    else:
        reproduce_eth_ucy(a.model, a.protocol, seeds, a.out, a.config, overrides, tuple(a.scenes.split(",")),
                          a.results, a.device, command, progress=not a.no_progress, nll=a.nll,
                          nll_max_agents=a.nll_max_agents, nll_precision=a.nll_precision,
                          figures=a.figures)
    print(f"table written to {a.results}")
    return 0


def _demo(a) -> int:
    from bitrap.demo import run_demo

    run_demo(a.out, seed=a.seed, steps=a.steps)
    return 0


def _bench(a) -> int:
    from bitrap.bench import run_bench

    run_bench(Path(a.out), threads=a.threads, repeats=a.repeats, sections=tuple(a.sections.split(",")))
    return 0


def _plot(a) -> int:
    from bitrap.api import plot_run

    paths = plot_run(a.run_dir, a.split, a.out, a.agents, a.samples, a.seed, a.data_root)
    print("\n".join(str(p) for p in paths))
    return 0


def _predict(a) -> int:
    from bitrap.predictor import Predictor, check_output_name, write_predictions

    check_output_name(a.out)  # before loading and predicting

    res = Predictor.load(a.model, device=a.device).predict(a.tracks, samples=a.samples, seed=a.seed, fps=a.fps)
    write_predictions(res, a.out, a.tracks, a.fps, plot=a.plot)
    print(f"{len(res.agent_ids)} agents predicted ({len(res.skipped)} skipped) -> {a.out}")
    for agent, why in res.skipped.items():
        print(f"  skipped {agent}: {why}")
    return 0


def _export(a) -> int:
    if not (a.onnx or a.ship):
        raise ValueError("give --onnx PATH and/or --ship NAME")
    if a.onnx:
        from bitrap.export import export_onnx

        print(f"wrote {export_onnx(a.run_dir, a.onnx, a.checkpoint)}")
    if a.ship:
        import shlex

        from bitrap.shipped import WEIGHTS_DIR, ship_run

        cmd = "bitrap " + shlex.join(sys.argv[1:]) if len(sys.argv) > 2 else None
        path = ship_run(a.run_dir, a.ship, a.ship_dir or WEIGHTS_DIR, a.checkpoint, command=cmd,
                        trained_by=a.trained_by)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB), {path.with_suffix('.json').name}, "
              f"{path.with_suffix('.md').name}")
    return 0


def _navsim(a) -> int:
    from bitrap.navsim import run_navsim, write_table_row

    runs = [Path(r) for r in a.run_dir]
    if len(runs) > 1 and a.scene:
        raise ValueError("--scene works with one run directory only (each run has its own test scene)")
    if len({r.name for r in runs}) < len(runs):
        raise ValueError(f"run directories need distinct folder names (their outputs go to {a.out}/<name>): "
                         f"{', '.join(map(str, runs))}")
    t0 = time.perf_counter()
    for run in runs:
        out = Path(a.out) if len(runs) == 1 else Path(a.out) / run.name
        r = run_navsim(run, out, a.scene, a.paths, a.samples, a.repeats, a.seed, a.kde, a.device,
                       progress=not a.no_progress, precision=a.precision, control=a.control,
                       max_scenes=a.max_scenes, compiled=not a.no_compile)
        if r["scenes"] and a.results:
            write_table_row(Path(a.results), r, "bitrap " + " ".join(sys.argv[1:]))
            print(f"{r['scene']}: row written to {a.results}")
        if r["scenes"]:
            print(f"{r['scene']}: {r['scenes']} scenes; SPCR {100 * r['spcr']['mean']:.1f} ± "
                  f"{100 * r['spcr']['std']:.1f} % (random {100 * r['spcr_random']['mean']:.1f} ± "
                  f"{100 * r['spcr_random']['std']:.1f} %), AUC {100 * r['auc']['mean']:.1f}, "
                  f"AP {100 * r['ap40']['mean']:.1f}; collided:free {r['collided_to_free']}; "
                  f"{r['seconds_total']:.0f} s")
        else:
            print(f"{r['scene']}: no scene with more than one pedestrian")
    if len(runs) > 1:
        print(f"{len(runs)} runs in {time.perf_counter() - t0:.0f} s")
    return 0


def _data(a) -> int:
    if a.data_verb == "stats":
        from bitrap.api import data_stats

        for line in data_stats(a.name, a.data_root, a.protocol):
            print(line)
        return 0
    from bitrap.data.download import download_dataset

    files = download_dataset(a.name, Path(a.to), base_url=a.url)
    print(f"{len(files)} files verified under {a.to}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bitrap`` command; returns the exit status (2 on bad input)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    for h in logging.getLogger().handlers:  # run logs go to <run>/log.txt; the console gets warnings
        h.setLevel(logging.WARNING)
    a = _parser().parse_args(argv)
    handler = {"train": _train, "eval": _eval, "reproduce": _reproduce, "demo": _demo, "bench": _bench,
               "plot": _plot, "data": _data, "navsim": _navsim, "predict": _predict, "export": _export}[a.verb]
    from bitrap.config import ConfigError
    from bitrap.data.download import DownloadError
    from bitrap.data.eth_ucy import DataFormatError

    try:
        return handler(a)
    except (ConfigError, DataFormatError, DownloadError, FileNotFoundError, FileExistsError, ValueError) as e:
        print(f"bitrap {a.verb}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
