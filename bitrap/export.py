"""ONNX export with the latent noise as an explicit input, so ONNX Runtime reproduces PyTorch's samples.

Inputs: ``x`` (B, T_obs, 6) normalised features of full histories (see
:func:`bitrap.data.features.normalised_inputs`), then the noise:
BiTraP-NP / TraP-NP ``noise`` (B, K, Z) standard normal; BiTraP-GMM ``u`` (B, K) uniform [0, 1),
``eps_goal`` (B, K, D), ``eps_vel`` (B, K, T, D) standard normal (with ``model.gmm_sample: fresh``
also ``eps_out`` (B, K, T, D)); BiTraP-D none.
Outputs: ``goal`` (B, K, 2) and ``traj`` (B, K, T, 2), residuals from the last observed position.
B and K are dynamic axes.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from bitrap.atomic import atomic_path
from bitrap.checkpoint import load_model
from bitrap.models import BiTraPGMM


class _Exported(nn.Module):
    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor, *noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        obs_len = torch.full((x.shape[0],), x.shape[1], dtype=torch.long)
        if isinstance(self.model, BiTraPGMM):
            pred = self.model(x, obs_len, noise=tuple(noise))
        elif self.model.stochastic:
            pred = self.model(x, obs_len, noise=noise[0])
        else:
            pred = self.model(x, obs_len)
        return pred.goal, pred.traj


def example_inputs(model: nn.Module, batch: int = 2, samples: int = 5, t_obs: int = 8,
                   seed: int = 0) -> tuple[list[str], tuple[torch.Tensor, ...]]:
    """Input names and random example tensors for ``model``'s exported graph."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, t_obs, model.cfg.input_dim, generator=g)
    if isinstance(model, BiTraPGMM):
        t = model.horizon
        d = model.d
        names = ["x", "u", "eps_goal", "eps_vel"]
        inputs = (x, torch.rand(batch, samples, generator=g), torch.randn(batch, samples, d, generator=g),
                  torch.randn(batch, samples, t, d, generator=g))
        if model.cfg.gmm_sample == "fresh":
            names.append("eps_out")
            inputs += (torch.randn(batch, samples, t, d, generator=g),)
        return names, inputs
    if model.stochastic:
        return ["x", "noise"], (x, torch.randn(batch, samples, model.latent_dim, generator=g))
    return ["x"], (x,)


def export_onnx(run_dir: str | os.PathLike, path: str | os.PathLike, checkpoint: str = "best") -> Path:
    """Write ``path`` (.onnx) for the run's checkpoint; returns the path."""
    model, cfg, _ = load_model(run_dir, checkpoint)
    return export_model(model, path, cfg.data.t_obs)


def export_model(model: nn.Module, path: str | os.PathLike, t_obs: int = 8) -> Path:
    """Write ``path`` (.onnx) for an in-memory model; returns the path."""
    names, inputs = example_inputs(model, t_obs=t_obs)
    dynamic = {"x": {0: "batch"}, "goal": {0: "batch", 1: "samples"}, "traj": {0: "batch", 1: "samples"}}
    for n in names[1:]:
        dynamic[n] = {0: "batch", 1: "samples"}
    path = Path(path)
    with atomic_path(path) as tmp, torch.no_grad():
        torch.onnx.export(_Exported(model), inputs, str(tmp), input_names=names, output_names=["goal", "traj"],
                          dynamic_axes=dynamic, opset_version=17, dynamo=False)
    return path
