import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)  # small models; keeps the suite from oversubscribing a 2-core machine


def _data_root() -> Path | None:
    root = os.environ.get("BITRAP_DATA")
    if root and (Path(root) / "eth_ucy").is_dir():
        return Path(root)
    return None


@pytest.fixture
def data_root() -> Path:
    """The real data root ($BITRAP_DATA); tests using it skip when it is absent."""
    root = _data_root()
    if root is None:
        pytest.skip("BITRAP_DATA is not set or has no eth_ucy/ (set it to ../shared/data to run this test)")
    return root


@pytest.fixture
def tiny_overrides() -> list[str]:
    """A small model and short run, for fast end-to-end tests on the simulator."""
    return ["data.source=simulator", "data.sim_agents=60", "model.hidden=32", "model.latent=8",
            "model.mlp=[32,16]", "model.future_hidden=8", "model.decoder_input=16", "model.k_train=5",
            "optim.batch_size=32", "optim.epochs=2", "optim.min_steps=0", "run.eval_samples=5", "run.device=cpu"]


@pytest.fixture(scope="session")
def tiny_np_run(tmp_path_factory) -> Path:
    """A tiny BiTraP-NP trained for one epoch on the simulator (shared, read-only)."""
    from bitrap.config import load_config
    from bitrap.train import fit

    overrides = ["data.source=simulator", "data.sim_agents=40", "model.hidden=32", "model.latent=8",
                 "model.mlp=[32,16]", "model.future_hidden=8", "model.decoder_input=16", "model.k_train=5",
                 "optim.batch_size=32", "optim.epochs=1", "run.eval_samples=5"]
    path = tmp_path_factory.mktemp("tiny_np") / "run"
    fit(load_config(None, overrides), path, progress=False)
    return path
