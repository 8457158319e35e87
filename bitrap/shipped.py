"""Models shipped inside the package: fp16 safetensors + JSON sidecar + model card, by name.

    Predictor.load("eth-ucy-np")      # works offline right after install

``bitrap/weights/<name>.safetensors``  fp16 weights (converted to fp32 on load)
``bitrap/weights/<name>.json``         the sidecar of the training checkpoint plus a ``card`` block
``bitrap/weights/<name>.md``           the model card (data, protocol, commands, validation metrics)

:func:`ship_run` makes all three from a run directory (``bitrap export RUN --ship NAME``).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

from safetensors.torch import save_file

from bitrap.atomic import atomic_path, write_text_atomic

if TYPE_CHECKING:
    from bitrap.config import Config

WEIGHTS_DIR = Path(__file__).parent / "weights"

LICENCE_NOTE = (
    "The code and these weights are MIT-licensed. The weights were trained on ETH-UCY: the BIWI Walking "
    "Pedestrians recordings (Pellegrini et al., ICCV 2009) and the UCY 'Crowds by Example' recordings "
    "(Lerner et al., Eurographics 2007), as distributed in the Trajectron++ repository. Their authors give "
    "no separate licence; they are used for research, citing the original papers. Treat these weights "
    "as research artefacts under the same terms."
)


def shipped_names() -> list[str]:
    """Names of the models shipped in this installation."""
    return sorted(p.stem for p in WEIGHTS_DIR.glob("*.safetensors"))


def shipped_path(name: str) -> Path | None:
    """The weights file of shipped model ``name``, or None if there is none of that name."""
    p = WEIGHTS_DIR / f"{name}.safetensors"
    return p if p.is_file() and p.with_suffix(".json").is_file() else None


def _round(metrics: dict) -> dict:
    return {k: round(float(v), 4) for k, v in metrics.items()}


def ship_run(run_dir: str | os.PathLike, name: str, out_dir: str | os.PathLike = WEIGHTS_DIR,
             checkpoint: str = "best", command: str | None = None, trained_by: str | None = None) -> Path:
    """Store a run's checkpoint as shipped model ``name`` (fp16) with its model card; returns the weights path.

    The card records the validation metrics of the stored fp16 weights, re-measured here on the
    run's validation split, beside those the training run logged in fp32.
    """
    from bitrap.checkpoint import load_model, resolve_checkpoint
    from bitrap.data import load_split
    from bitrap.evaluate import sample_futures
    from bitrap.metrics import ade_fde

    src = resolve_checkpoint(run_dir, checkpoint)
    model, cfg, meta = load_model(src)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    weights = {k: (v.detach().half() if v.is_floating_point() else v.detach()).contiguous()
               for k, v in model.state_dict().items()}
    path = out_dir / f"{name}.safetensors"
    with atomic_path(path) as tmp:
        save_file(weights, str(tmp))
        tmp.chmod(0o644)  # package data: readable by everyone

    # Re-measure on validation with the fp16 weights (a temporary sidecar makes the file loadable).
    train_cfg_cmd = trained_by or f"bitrap train {Path(run_dir) / 'config.yaml'} --out {run_dir}"
    card = {"name": name, "variant": cfg.model.variant, "protocol": cfg.data.protocol, "source": cfg.data.source,
            "scene": cfg.data.scene, "weights_dtype": "float16", "trained_by": train_cfg_cmd,
            "shipped_by": command or f"bitrap export {run_dir} --ship {name}",
            "checkpoint": checkpoint, "checkpoint_epoch": meta.get("epoch"), "checkpoint_step": meta.get("step"),
            "checkpoint_why": f"lowest validation {cfg.run.select_metric.upper()} over epochs",
            "val_fp32": _round(meta.get("val", {})), "licence": LICENCE_NOTE,
            "date": time.strftime("%Y-%m-%d")}
    side = {**{k: v for k, v in meta.items() if k != "save_stamp"}, "card": card}  # new weights, no stamp
    write_text_atomic(path.with_suffix(".json"), json.dumps(side, indent=2, default=float))
    half, _, _ = load_model(path)
    val = load_split(cfg.data, "val", cfg.run.seed)
    card["val_fp16"] = _round(ade_fde(sample_futures(half, val, cfg.run.eval_samples, seed=0), val.fut))
    card["val_fp32_seed0"] = _round(ade_fde(sample_futures(model, val, cfg.run.eval_samples, seed=0), val.fut))
    card["val_windows"] = len(val)
    card["train_windows"] = len(load_split(cfg.data, "train", cfg.run.seed))
    card["val_files"] = list(val.meta.get("files", []))
    side["card"] = card
    write_text_atomic(path.with_suffix(".json"), json.dumps(side, indent=2, default=float))
    write_text_atomic(out_dir / f"{name}.md", model_card(card, cfg))
    return path


def model_card(card: dict, cfg: Config) -> str:
    """The model card as Markdown."""
    v16, v32, v32s = card.get("val_fp16", {}), card.get("val_fp32", {}), card.get("val_fp32_seed0", {})
    latent = {"bitrap_gmm": f"{cfg.model.components}-way categorical latent",
              "bitrap_np": f"{cfg.model.latent}-d Gaussian latent",
              "trap_np": f"{cfg.model.latent}-d Gaussian latent"}.get(card["variant"], "no latent")
    nan = float("nan")
    return "\n".join([
        f"# {card['name']}",
        "",
        f"**Model.** `{card['variant']}` (BiTraP, Yao et al., RA-L 2021): hidden {cfg.model.hidden}, {latent}, "
        f"{cfg.data.t_obs} observed and {cfg.data.t_fut} predicted steps of 0.4 s. Weights stored as "
        f"{card['weights_dtype']} and converted to float32 on load.",
        "",
        f"**Data.** ETH-UCY, all five scenes. Training: the train part of every recording (`raw/train`, "
        f"{card.get('train_windows')} windows, histories of at least {cfg.data.min_history} steps, random "
        f"rotations). Checkpoint choice: the val part (`raw/val`, {card.get('val_windows')} windows with the full "
        f"{cfg.data.t_obs}-step history). No test file was read, but the leave-one-out test files are whole "
        "recordings whose first ~80 % is in `raw/train`, so do not score this model on the ETH-UCY benchmark: "
        "`bitrap reproduce eth_ucy` trains leave-one-out models for that.",
        "",
        f"**Protocol.** `{card['protocol']}`: positions relative to the last observed one, velocity and "
        "acceleration by backward differences of the observed steps only (no future leak). Inputs in metres at "
        "0.4 s steps; `Predictor.predict` resamples tables at other frame rates.",
        "",
        "**Commands.**",
        f"- trained: `{card['trained_by']}`",
        f"- shipped: `{card['shipped_by']}`",
        "",
        f"**Checkpoint.** `{card['checkpoint']}` (epoch {card['checkpoint_epoch']}, step {card['checkpoint_step']}): "
        f"{card['checkpoint_why']}.",
        "",
        f"**Validation** (best of {cfg.run.eval_samples}, {card.get('val_windows')} val windows, sampling seed 0): "
        f"ADE {v16.get('ade', nan):.3f} m, FDE {v16.get('fde', nan):.3f} m with the stored fp16 weights; "
        f"{v32s.get('ade', nan):.3f} / {v32s.get('fde', nan):.3f} m with the fp32 weights and the same draws; "
        f"{v32.get('ade', nan):.3f} / {v32.get('fde', nan):.3f} m in the training run's own validation pass.",
        "",
        f"**Licence.** {card['licence']}",
        "",
        f"Made {card['date']}.",
        "",
    ])
