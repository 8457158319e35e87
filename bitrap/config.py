"""Run configuration: nested dataclasses, YAML files that set what differs, dotted overrides.

An unknown key or a value of the wrong type is an error naming the key; all errors of one file
are reported together. The resolved config travels with every run directory and checkpoint.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """Invalid configuration; the message names every offending key."""


BOX_FEATURES = {"box": 4, "box_velocity": 8}  # data.box_features -> model input size


@dataclass
class DataConfig:
    """Where the windows come from and how they are cut (data.* keys)."""
    source: str = "eth_ucy"  # eth_ucy | simulator | jaad | pie | csv (your own frame,agent,x,y files)
    root: str | None = None  # data root (folder holding eth_ucy/); None -> $BITRAP_DATA
    scene: str = "eth"  # ETH-UCY held-out test scene: eth | hotel | univ | zara1 | zara2 | all (no test)
    protocol: str = "honest"  # honest (backward differences) | legacy (Trajectron++ central differences)
    t_obs: int = 8  # observed steps
    t_fut: int = 12  # predicted steps
    min_history: int = 2  # training windows need >= this many observed steps (val/test always t_obs)
    rotate: bool = True  # training augmentation: rotate each window by one of 24 angles (15 deg apart)
    box_features: str = "box"  # jaad / pie only, the model input per observed frame: box (centre/size
    # divided by the image size, 4-d) | box_velocity (8-d: also its backward difference per second x 10)
    sim_agents: int = 600  # simulator only: walkers per split
    frame_step: int = 10  # csv only: frame ids per annotated step
    dt: float = 0.4  # csv only: seconds per annotated step


@dataclass
class ModelConfig:
    """Architecture and training-loss choices (model.* keys); ``variant`` picks the model."""
    variant: str = "bitrap_np"  # bitrap_np | bitrap_gmm | bitrap_d | trap_np | lstm (baseline)
    input_dim: int = 6  # position, velocity, acceleration
    output_dim: int = 2
    hidden: int = 256  # encoder and decoder GRU width
    latent: int = 32  # Gaussian latent size
    mlp: tuple[int, ...] = (128, 64)  # hidden sizes of the prior, recognition and goal MLPs
    future_hidden: int = 32  # hidden size of the future (recognition) bi-GRU
    decoder_input: int = 256  # width of the decoder GRU-cell inputs
    backward_hidden: int = 0  # width of the backward decoder GRU, the part that runs once per sample
    # (0 = hidden); a narrow one makes many-sample prediction cheap (configs/eth_ucy/bitrap_np_bwd32.yaml)
    backward_input: int = 0  # width of the backward GRU's input (0 = decoder_input)
    goal_skip: bool = False  # NP only: add a learned per-step multiple of the goal to each way-point
    # (starting as the straight line to it), for narrow backward decoders; not in the paper
    backward_context: bool = False  # NP only: add a per-agent projection of the forward decoder's state
    # at each step to the backward GRU's input at that step (computed once per agent), so that a narrow
    # backward GRU sees the wide agent context along the whole rollout; not in the paper
    dropout: float = 0.25  # on the recognition net's encoding of the true future (official)
    encoder_dropout: float = 0.0  # on the encoder's agent state h in training; the official code applies
    # its DROPOUT (0.25 in the ETH configs) there too. 0 keeps the models trained before this option
    k_train: int = 20  # latent samples per agent in the best-of-many training loss
    best_of_many: str = "goal"  # goal: the sample nearest the true goal scores goal and path (official);
    # separate: minimum goal error and minimum path error taken independently (the paper's equation)
    select_precision: str = "bf16"  # separate only: precision of the no-gradient pass that finds each
    # agent's best path (fp32 | bf16; the loss and its gradients are in run.precision), or "all":
    # decode all K paths with gradients (the official code's way; same loss, several times the step time:
    # docs/benchmarks.md)
    components: int = 25  # GMM only: categorical latent size (official: 25)
    bi_loss: bool = True  # GMM only: add the backward NLL (False = the paper's "without bi-loss" ablation)
    mi_weight: float = 1.0  # GMM only: weight of the batch mutual information subtracted from the loss
    mi_on: str = "posterior"  # GMM only: whose batch mutual information: prior p(z|x) (the official code's
    # mutual_inf_mc of p_z_x) or posterior q(z|x,y) (ours; every config and table uses it)
    gmm_sample: str = "feedback"  # GMM only, sampling: each step's velocity is the draw fed back to the
    # backward GRU (feedback; bitrap_gmm.yaml and the tables made with it) or a fresh draw from that
    # step's Gaussian (fresh; the official code's test-time rsample; configs/eth_ucy/bitrap_gmm_zdec.yaml)
    forward_z: bool = False  # GMM only: start the forward decoder from [h, one-hot z] as the official code
    # (DEC_WITH_Z), so it runs once per component; False: from h alone, once per agent
    backward_cond: bool = False  # GMM only: add a linear map of [h, one-hot z] to the backward GRU's input
    # at every step (the official code concatenates [h, z] to that input); computed once per component
    log_sigma_min: float = -7.0  # GMM only: floor of the goal and velocity log-sigmas, in model units
    # (-7: 9e-4 m or m/s on ETH-UCY; JAAD boxes in image fractions per second need a higher floor)
    output_unit: float = 1.0  # GMM only: the mixture lives in model units / output_unit, so that its
    # velocities are O(1) (1 on ETH-UCY: metres; JAAD: 0.01 image fractions, ~19 px across)
    goal_log_prob_max: float = 6.0  # GMM only: the goal log-likelihood is clamped at most this (official
    # code: 6 for 2-d metres; 4-d boxes in image fractions exceed it once the goal sigmas are < ~100 px)
    logit_center: bool = False  # GMM only: subtract each agent's mean logit before the |logit| clip
    # (the official code); False: clip the raw logits
    test_logit_clip: bool = True  # GMM only: clip the prior's logits at optim.zclip_max when predicting;
    # False: unclipped when predicting (the official code clips in training only)
    traj_log_prob_max: float | None = None  # GMM only: clamp each step's forward and backward position
    # log-likelihood at most this (the official code clamps them at 6, as the goal's); None: no clamp
    recognition_frame: str = "relative"  # the true future the recognition net reads: relative to the last
    # observed position / 3 (ours), or "scene": in the file-centred scene frame, metres (the official code
    # reads its unnormalised targets; needs a source with a scene origin: eth_ucy)
    recognition_init: str = "hidden"  # the recognition GRU's first state: a map of the encoder state h
    # (ours, both directions), or "state": of the last normalised input step x[-1], forward direction only
    # (the official code)
    goal_frame: str = "relative"  # GMM only: the goal mixture's frame in training, relative to the last
    # observed position (ours) or "scene" (the official ETH-UCY code scores it against the scene-frame goal,
    # while its inputs are relative); with "scene" predicted goals are in that frame too
    goal_head: str = "mlp"  # GMM only: the per-component goal Gaussian from [h, one-hot z] through the MLP
    # of model.mlp (ours), or "linear": one linear layer (the official GMM), so a component shifts the goal
    # mean and log-sigmas by a fixed offset, whatever the agent state
    goal_embed: str = "shared"  # GMM only: the backward GRU's first input (the goal draw) and its later
    # inputs (the fed-back velocity draws) embedded by one layer (shared, ours) or by a layer each
    # (separate; the official GMM maps the goal linearly and feeds the velocities as they are)


# Keys that only BiTraP-GMM reads; every other variant must leave them at their defaults.
GMM_ONLY_KEYS = ("forward_z", "backward_cond", "logit_center", "test_logit_clip", "traj_log_prob_max",
                 "goal_frame", "goal_head", "goal_embed")


def yaml_word(value: object) -> str:
    """A default as written in YAML: false, true, null, or the plain string."""
    return "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)


@dataclass
class OptimConfig:
    """Optimiser, schedule and loss weights (optim.* keys)."""
    lr: float = 1e-3
    lr_decay: float = 0.999  # exponential decay per iteration (lr_schedule: exponential)
    lr_schedule: str = "exponential"  # exponential (per iteration, the official ETH-UCY configs) | plateau:
    # lr times plateau_factor once the plateau_on score has not improved for more than plateau_patience
    # epochs in a row (the official JAAD/PIE NP configs' ReduceLROnPlateau)
    plateau_on: str = "select"  # select: the validation metric that picks `best` (run.select_metric) |
    # val_loss: the training loss on validation, its terms unweighted (goal + path + KL), as the official code
    plateau_factor: float = 0.2
    plateau_patience: int = 5
    plateau_min_lr: float = 1e-7
    batch_size: int = 128
    epochs: int = 50
    min_steps: int = 0  # at least this many iterations: epochs grow to ceil(min_steps / batches per epoch)
    grad_clip: float = 1.0  # clip gradients by value
    kl_max: float = 100.0  # KL weight: sigmoid ramp 0 -> kl_max ...
    kl_center: int = 400  # ... centred at this iteration ...
    kl_width: float = 100.0  # ... with this width
    kl_floor: float = 0.001  # the KL term is floored at this value (per agent)
    zclip_start: float = 0.05  # GMM only: |logit| clip ramped by a sigmoid from this ...
    zclip_max: float = 5.0  # ... to this ...
    zclip_center: int = 300  # ... centred at this iteration ...
    zclip_width: float = 60.0  # ... with this width


@dataclass
class RunConfig:
    """Seed, device, precision and checkpoint choice (run.* keys)."""
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    precision: str = "fp32"  # fp32 | bf16 (autocast for the matrix products)
    eval_samples: int = 20  # samples per agent for validation ADE/FDE
    val_max_windows: int = 0  # validate on every n-th window, n the smallest stride keeping at most this
    # many (0 = all); the same windows every epoch
    select_metric: str = "ade"  # validation metric that picks the best checkpoint: ade | fde
    threads: int = 0  # torch CPU threads; 0 = torch's default
    max_steps: int = 0  # stop after this many optimiser steps (0 = run all epochs); for smoke runs
    keep_epochs: bool = False  # also keep each epoch's weights as checkpoints/epoch_NNN, for diagnostics
    # such as benchmarks/selection_gap.py; ``best`` is still chosen on validation alone
    checkpoint_minutes: float = 10.0  # inside an epoch, save checkpoints/partial this often (0 = only at
    # epoch ends), so that a run killed mid-epoch resumes from there, exactly; single-process runs only


@dataclass
class DistillConfig:
    """Training a narrow model against a trained wide one (distill.* keys; off while ``teacher`` is empty).

    See :mod:`bitrap.distill`. The teacher must have been trained on the same data, held-out scene
    and protocol, so that it never saw the student's test split.
    """
    teacher: str = ""  # teacher run directory (its ``best`` checkpoint, chosen on validation); may
    # hold {scene}, {seed} and {protocol}, filled from data.scene, run.seed and data.protocol
    weight: float = 1.0  # weight of the path-matching term (metres, summed over steps like the path loss)
    samples: int = 4  # prior samples per agent and step whose paths the student matches
    freeze: bool = True  # start from the teacher's weights wherever the shapes agree, and train only the
    # decoder: the encoder, latent nets and goal head stay the teacher's, so the goals are its goals


@dataclass
class Config:
    """A run's full configuration; saved as config.yaml next to its checkpoints."""
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)

    def to_dict(self) -> dict:
        """Plain nested dict (tuples as lists), as written to YAML."""
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: dict, origin: str = "<dict>") -> Config:
        """Defaults overlaid with ``d``; unknown keys and wrong types raise ConfigError naming ``origin``."""
        cfg = cls()
        errors: list[str] = []
        _merge(cfg, d, "", origin, errors)
        if errors:
            raise ConfigError("invalid configuration:\n  " + "\n  ".join(errors))
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise ConfigError listing every field whose value is out of range."""
        gmm_defaults = ModelConfig()
        checks = [
            (self.data.source in ("eth_ucy", "simulator", "jaad", "pie", "csv"), "data.source", self.data.source,
             "eth_ucy | simulator | jaad | pie | csv"),
            (not (self.data.rotate and self.data.source in ("jaad", "pie")), "data.rotate", self.data.rotate,
             "false for first-person boxes (rotation is a bird's-eye augmentation)"),
            (self.data.protocol in ("honest", "legacy"), "data.protocol", self.data.protocol,
             "honest | legacy"),
            (self.data.box_features in BOX_FEATURES, "data.box_features", self.data.box_features,
             " | ".join(BOX_FEATURES)),
            (self.data.source not in ("jaad", "pie") or self.data.box_features not in BOX_FEATURES
             or self.model.input_dim == BOX_FEATURES[self.data.box_features],
             "model.input_dim", self.model.input_dim,
             f"{BOX_FEATURES.get(self.data.box_features)} for data.box_features={self.data.box_features}"),
            (self.data.t_obs >= 2, "data.t_obs", self.data.t_obs, ">= 2 (a velocity needs two observed steps)"),
            (self.data.t_fut >= 1, "data.t_fut", self.data.t_fut, ">= 1"),
            (self.data.dt > 0, "data.dt", self.data.dt, "> 0 seconds"),
            (self.data.frame_step >= 1, "data.frame_step", self.data.frame_step, ">= 1"),
            (1 <= self.data.min_history <= self.data.t_obs, "data.min_history", self.data.min_history,
             f"1..{self.data.t_obs}"),
            (self.model.variant in ("bitrap_np", "bitrap_gmm", "bitrap_d", "trap_np", "lstm"), "model.variant",
             self.model.variant, "bitrap_np | bitrap_gmm | bitrap_d | trap_np | lstm"),
            (self.model.best_of_many in ("goal", "separate"), "model.best_of_many",
             self.model.best_of_many, "goal | separate"),
            (self.model.select_precision in ("fp32", "bf16", "all"), "model.select_precision",
             self.model.select_precision, "fp32 | bf16 | all"),
            (self.run.precision in ("fp32", "bf16"), "run.precision", self.run.precision, "fp32 | bf16"),
            (self.run.select_metric in ("ade", "fde"), "run.select_metric", self.run.select_metric,
             "ade | fde"),
            *[(getattr(self.model, k) > 0, f"model.{k}", getattr(self.model, k), "> 0")
              for k in ("input_dim", "output_dim", "hidden", "latent", "future_hidden", "decoder_input",
                        "components")],
            (all(w > 0 for w in self.model.mlp), "model.mlp", self.model.mlp, "widths > 0"),
            (self.optim.batch_size > 0, "optim.batch_size", self.optim.batch_size, "> 0"),
            (self.optim.lr > 0, "optim.lr", self.optim.lr, "> 0"),
            (self.optim.epochs >= 1, "optim.epochs", self.optim.epochs, ">= 1"),
            (self.optim.min_steps >= 0, "optim.min_steps", self.optim.min_steps, ">= 0"),
            (self.optim.lr_schedule in ("exponential", "plateau"), "optim.lr_schedule", self.optim.lr_schedule,
             "exponential | plateau"),
            (self.optim.plateau_on in ("select", "val_loss"), "optim.plateau_on", self.optim.plateau_on,
             "select | val_loss"),
            (0.0 < self.optim.plateau_factor < 1.0, "optim.plateau_factor", self.optim.plateau_factor, "0 < f < 1"),
            (self.optim.plateau_patience >= 0, "optim.plateau_patience", self.optim.plateau_patience, ">= 0"),
            (self.optim.plateau_min_lr >= 0, "optim.plateau_min_lr", self.optim.plateau_min_lr, ">= 0"),
            (self.run.eval_samples >= 1, "run.eval_samples", self.run.eval_samples, ">= 1"),
            (self.run.threads >= 0, "run.threads", self.run.threads, ">= 0 (0 = torch's default)"),
            (self.run.max_steps >= 0, "run.max_steps", self.run.max_steps, ">= 0 (0 = all epochs)"),
            (self.run.checkpoint_minutes >= 0, "run.checkpoint_minutes", self.run.checkpoint_minutes,
             ">= 0 (0 = at epoch ends only)"),
            (re.fullmatch(r"auto|cpu|cuda(:\d+)?|mps", self.run.device) is not None, "run.device", self.run.device,
             "auto | cpu | cuda | cuda:N | mps"),
            (self.run.val_max_windows >= 0, "run.val_max_windows", self.run.val_max_windows, ">= 0 (0 = all)"),
            (self.model.k_train > 0, "model.k_train", self.model.k_train, "> 0"),
            (self.model.gmm_sample in ("feedback", "fresh"), "model.gmm_sample", self.model.gmm_sample,
             "feedback | fresh"),
            (self.model.mi_on in ("prior", "posterior"), "model.mi_on", self.model.mi_on, "prior | posterior"),
            (not self.model.backward_context or self.model.variant == "bitrap_np", "model.backward_context",
             self.model.backward_context, f"false for model.variant={self.model.variant!r} (bitrap_np only)"),
            (0.0 <= self.model.encoder_dropout < 1.0, "model.encoder_dropout", self.model.encoder_dropout,
             "0 <= p < 1"),
            (self.model.recognition_frame in ("relative", "scene"), "model.recognition_frame",
             self.model.recognition_frame, "relative | scene"),
            (self.model.recognition_init in ("hidden", "state"), "model.recognition_init",
             self.model.recognition_init, "hidden | state"),
            (self.model.goal_frame in ("relative", "scene"), "model.goal_frame", self.model.goal_frame,
             "relative | scene"),
            (self.model.goal_head in ("mlp", "linear"), "model.goal_head", self.model.goal_head, "mlp | linear"),
            (self.model.goal_embed in ("shared", "separate"), "model.goal_embed", self.model.goal_embed,
             "shared | separate"),
            # GMM-only keys keep their defaults on every other variant
            *[(getattr(self.model, k) == getattr(gmm_defaults, k) or self.model.variant == "bitrap_gmm",
               f"model.{k}", getattr(self.model, k),
               f"{yaml_word(getattr(gmm_defaults, k))} for model.variant={self.model.variant!r} (bitrap_gmm only)")
              for k in GMM_ONLY_KEYS],
            (self.data.source == "eth_ucy" or "scene" not in (self.model.recognition_frame, self.model.goal_frame),
             "data.source", self.data.source, "eth_ucy for model.recognition_frame / model.goal_frame = scene "
             "(only its loader gives windows a scene origin)"),
            (self.distill.samples > 0, "distill.samples", self.distill.samples, "> 0"),
            (self.distill.weight >= 0, "distill.weight", self.distill.weight, ">= 0"),
            (not self.distill.teacher or self.model.variant in ("bitrap_np", "trap_np"), "distill.teacher",
             self.distill.teacher, f"empty for model.variant={self.model.variant!r} (distillation is for the "
             "Gaussian-latent models, bitrap_np and trap_np)"),
        ]
        errors = [f"{k}={v!r}: expected {want}" for ok, k, v, want in checks if not ok]
        if errors:
            raise ConfigError("invalid configuration:\n  " + "\n  ".join(errors))


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """``value`` as type ``hint``, or raise TypeError with a message naming ``key``."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except TypeError:
                pass
        raise TypeError(f"{key}={value!r}: expected {hint}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise TypeError(f"{key}={value!r}: expected a list")
        (inner, _) = typing.get_args(hint)
        return tuple(_coerce(v, inner, key) for v in value)
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is float and isinstance(value, str):  # YAML 1.1 reads '5e-4' as a string
        try:
            return float(value)
        except ValueError:
            pass
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint in (str, bool) and isinstance(value, hint):
        return value
    raise TypeError(f"{key}={value!r}: expected {getattr(hint, '__name__', hint)}")


def _merge(obj: Any, d: Any, prefix: str, origin: str, errors: list[str]) -> None:
    if not isinstance(d, dict):
        errors.append(f"{prefix.rstrip('.') or '<top>'} ({origin}): expected a mapping, got {d!r}")
        return
    hints = typing.get_type_hints(type(obj))
    names = {f.name for f in dataclasses.fields(obj)}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if k not in names:
            errors.append(f"{key} ({origin}): unknown key; expected one of {sorted(names)}")
            continue
        current = getattr(obj, k)
        if dataclasses.is_dataclass(current):
            _merge(current, v, key + ".", origin, errors)
            continue
        try:
            setattr(obj, k, _coerce(v, hints[k], key))
        except TypeError as e:
            errors.append(f"{e} ({origin})")


def set_dotted(d: dict, assignment: str) -> None:
    """Apply ``a.b=value`` (value parsed as YAML) to the nested dict ``d``."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected key=value")
    key, raw = assignment.split("=", 1)
    parts = key.strip().split(".")
    node = d
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {assignment!r}: {p} is not a section")
    try:
        node[parts[-1]] = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError(f"--set {assignment!r}: the value is not valid YAML ({e})") from None


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the YAML at ``path``, then ``key=value`` overrides (command line wins)."""
    d: dict = {}
    origin = "defaults"
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            d = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: invalid YAML: {e}") from None
        except UnicodeDecodeError as e:
            raise ConfigError(f"{path}: not a UTF-8 text file (byte {e.start}: {e.reason})") from None
        if not isinstance(d, dict):
            raise ConfigError(f"<top> ({path}): expected a mapping of sections (data:, model:, ...), "
                              f"got a {type(d).__name__}")
        origin = str(path)
    for a in overrides or []:
        set_dotted(d, a)
    if overrides:
        origin += " + --set"
    return Config.from_dict(d, origin)


def save_config(cfg: Config, path: Path) -> None:
    """Write the resolved config as YAML."""
    path.write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
