"""Checkpoints: safetensors weights plus a JSON sidecar (config, step, metrics). Never unpickles.

``<run>/checkpoints/<name>.safetensors``  model weights
``<run>/checkpoints/<name>.json``         {"config": ..., "epoch": ..., "step": ..., ...}
``<run>/checkpoints/<name>.optim.safetensors``  optimiser moments (``last`` only, for resuming)
Files are written to a temporary name and renamed, so a killed run never leaves half a file. The
files of one save share a stamp (``save_stamp`` in the JSON, safetensors metadata ``bitrap_save``),
so a run killed between two renames is caught on load instead of pairing weights with another
save's step counter or optimiser moments.
"""

from __future__ import annotations

import json
import os
import re
import uuid
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from bitrap.atomic import atomic_path
from bitrap.config import Config
from bitrap.models import BiTraP, BiTraPGMM, build_model

STAMP_KEY = "bitrap_save"
_EPOCH_NAME = re.compile(r"epoch_\d{3,}")


def epoch_checkpoint_name(epoch: int) -> str:
    """Name of the per-epoch checkpoint kept under ``run.keep_epochs`` (``epoch_007`` for epoch 7)."""
    return f"epoch_{epoch:03d}"


def checkpoint_name(name: str) -> str:
    """``name`` if it names a checkpoint a run can hold (best, last, epoch_NNN); else ValueError."""
    if name in ("best", "last") or _EPOCH_NAME.fullmatch(name):
        return name
    raise ValueError(f"checkpoint {name!r}: expected best, last or epoch_NNN (kept with run.keep_epochs=true)")


def _atomic(path: Path, write) -> None:
    with atomic_path(path) as tmp:
        write(tmp)


def save_checkpoint(folder: Path, name: str, model: torch.nn.Module, cfg: Config, meta: dict,
                    optimizer: torch.optim.Optimizer | None = None) -> Path:
    """Write ``name``.safetensors/.json (and optimiser state) under ``folder``; returns the weights path."""
    folder.mkdir(parents=True, exist_ok=True)
    stamp = {STAMP_KEY: uuid.uuid4().hex}
    weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if optimizer is not None:
        tensors, groups = {}, []
        params = [p for g in optimizer.param_groups for p in g["params"]]
        for i, p in enumerate(params):
            for key, value in optimizer.state.get(p, {}).items():
                tensors[f"{i}.{key}"] = torch.as_tensor(value).detach().cpu().contiguous()
        for g in optimizer.param_groups:
            groups.append({k: v for k, v in g.items() if k != "params"})
        meta = {**meta, "optimizer_groups": groups}
        _atomic(folder / f"{name}.optim.safetensors", lambda p: save_file(tensors, str(p), metadata=stamp))
    _atomic(folder / f"{name}.safetensors", lambda p: save_file(weights, str(p), metadata=stamp))
    body = json.dumps({"config": cfg.to_dict(), **meta, "save_stamp": stamp[STAMP_KEY]}, indent=2, default=float)
    _atomic(folder / f"{name}.json", lambda p: p.write_text(body))
    return folder / f"{name}.safetensors"


def resolve_checkpoint(source: str | os.PathLike, name: str = "best") -> Path:
    """Weights file for a run directory (its ``checkpoints/<name>``), a ``.safetensors`` path, or the
    name of a model shipped in the package (``eth-ucy-np``; see :mod:`bitrap.shipped`)."""
    from bitrap.shipped import shipped_names, shipped_path

    p = Path(source)
    if not p.exists() and shipped_path(str(source)) is not None:
        return shipped_path(str(source))
    if p.is_dir():
        p = p / "checkpoints" / f"{name}.safetensors"
    if p.suffix != ".safetensors":
        p = p.with_suffix(".safetensors")
    if not p.is_file() or not p.with_suffix(".json").is_file():
        bare = os.sep not in str(source) and not Path(source).suffix
        hint = f"; shipped models: {', '.join(shipped_names()) or 'none installed'}" if bare else ""
        raise FileNotFoundError(f"{p}: no checkpoint (expected {p.name} and {p.with_suffix('.json').name}){hint}")
    return p


def read_meta(weights: Path, with_optimizer: bool = False) -> dict:
    """The JSON sidecar of a safetensors checkpoint (config, epoch, step, metrics), checked to come
    from the same save as the weights (and, ``with_optimizer``, as the optimiser state)."""
    try:
        meta = json.loads(weights.with_suffix(".json").read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{weights.with_suffix('.json')}: invalid JSON ({e})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise ValueError(f"{weights.with_suffix('.json')}: no 'config' mapping (not a bitrap checkpoint sidecar)")
    _check_stamp(weights, meta)
    if with_optimizer:
        _check_stamp(weights.with_name(weights.stem + ".optim.safetensors"), meta)
    return meta


def _check_stamp(tensors: Path, meta: dict) -> None:
    """Raise if ``tensors`` and the JSON sidecar were written by different saves: their stamps differ,
    or one has a stamp and the other none (checkpoints from before stamps carry none in both)."""
    expected = meta.get("save_stamp")
    try:
        with safe_open(str(tensors), "pt") as f:
            found = (f.metadata() or {}).get(STAMP_KEY)
    except SafetensorError as e:  # truncated file, a Git LFS pointer, not safetensors at all
        raise ValueError(f"{tensors}: not a readable safetensors file ({e})") from None
    if found != expected:
        sidecar = tensors.with_name(tensors.name.split(".")[0] + ".json")  # last.optim.safetensors -> last.json
        raise ValueError(f"{tensors}: written by another save than {sidecar} (stamp {found!r}, sidecar "
                         f"{expected!r}): the run was killed while saving this checkpoint; its files do not "
                         "belong together")


def load_model(source: str | os.PathLike, name: str = "best") -> tuple[BiTraP | BiTraPGMM, Config, dict]:
    """Rebuild a model from its checkpoint alone: (model in eval mode, config, sidecar metadata)."""
    weights = resolve_checkpoint(source, name)
    meta = read_meta(weights)
    cfg = Config.from_dict(meta["config"], origin=str(weights.with_suffix(".json")))
    model = build_model(cfg.model, cfg.data.t_fut, dt=float(meta.get("dt", 0.4)))
    state = load_file(str(weights))
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as e:  # shape mismatch: weights from another architecture or code version
        raise ValueError(f"{weights}: weights do not fit model.variant={cfg.model.variant!r}: "
                         f"{str(e).splitlines()[-1].strip()}") from None
    if missing or unexpected:
        raise ValueError(f"{weights}: weights do not fit model.variant={cfg.model.variant!r} "
                         f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    return model.float().eval(), cfg, meta


def load_optimizer_state(weights: Path, optimizer: torch.optim.Optimizer, meta: dict) -> None:
    """Restore optimiser moments and group settings saved by :func:`save_checkpoint`."""
    path = weights.with_name(weights.stem + ".optim.safetensors")
    _check_stamp(path, meta)
    tensors = load_file(str(path))
    params = [p for g in optimizer.param_groups for p in g["params"]]
    for key, value in tensors.items():
        i, name = key.split(".", 1)
        optimizer.state[params[int(i)]][name] = value
    for g, saved in zip(optimizer.param_groups, meta.get("optimizer_groups", [])):
        g.update({k: (tuple(v) if isinstance(v, list) else v) for k, v in saved.items()})
