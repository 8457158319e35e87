"""torch.compile'd sampling (bitrap.device.Compiled): the eager model's draws, and an eager fallback."""

import numpy as np
import pytest
import torch

from bitrap.checkpoint import load_model
from bitrap.data import load_split
from bitrap.device import Compiled
from bitrap.models import build_model
from bitrap.predictor import Predictor
from tests.models.test_contract import random_batch, small_cfg


@pytest.mark.parametrize("variant", ["bitrap_np", pytest.param("bitrap_gmm", marks=pytest.mark.slow)])
def test_compiled_sampling_draws_the_eager_samples(variant):  # the GMM takes ~30 s to compile
    torch.manual_seed(0)
    cfg = small_cfg(variant)
    cfg.model.backward_hidden = cfg.model.backward_input = 8
    model = build_model(cfg.model).eval()
    fast = Compiled(model, dynamic=True)
    with torch.inference_mode():
        for b, k in ((5, 7), (3, 11), (1, 2)):  # new sizes reuse the dynamic graph
            batch = random_batch(b, seed=b, full=b == 1)
            ref = model(batch.x, batch.obs_len, samples=k, generator=torch.Generator().manual_seed(4))
            out = fast(batch.x, batch.obs_len, samples=k, generator=torch.Generator().manual_seed(4))
            assert out.traj.shape == (b, k, 12, 2)
            torch.testing.assert_close(out.traj, ref.traj, rtol=0, atol=1e-5)
            torch.testing.assert_close(out.goal, ref.goal, rtol=0, atol=1e-5)
    assert not fast._failed


def test_a_failed_compilation_warns_and_runs_eagerly_with_the_same_draws():
    model = build_model(small_cfg("bitrap_np").model).eval()
    fast = Compiled(model, what="unit")

    def broken(*args, generator=None, **kwargs):
        torch.randn(100, generator=generator)  # consumes draws, then the backend fails
        raise RuntimeError("no C++ compiler")

    fast._compiled = broken
    batch = random_batch(4, seed=1)
    with torch.inference_mode():
        ref = model(batch.x, batch.obs_len, samples=5, generator=torch.Generator().manual_seed(2))
        with pytest.warns(UserWarning, match="unit: torch.compile failed .*no C.. compiler.*running eagerly"):
            out = fast(batch.x, batch.obs_len, samples=5, generator=torch.Generator().manual_seed(2))
        torch.testing.assert_close(out.traj, ref.traj, rtol=0, atol=0)
        fast(batch.x, batch.obs_len, samples=5)  # later calls go straight to the eager model, silently
    assert fast._failed


def test_predictor_compile_predicts_what_eval_samples(tiny_np_run):
    model, cfg, _ = load_model(tiny_np_run)
    w = load_split(cfg.data, "test", cfg.run.seed)
    obs = w.obs[:20].astype(np.float64)
    ref = Predictor.load(tiny_np_run).predict(obs, samples=9, seed=3)
    fast = Predictor.load(tiny_np_run, compile=True)
    out = fast.predict(obs, samples=9, seed=3)
    np.testing.assert_allclose(out.futures, ref.futures, atol=1e-4)
    assert not fast.sampler._failed  # compiled for real, not the eager fallback compared with itself


def test_bf16_on_a_cpu_without_bf16_hardware_warns_once(monkeypatch):
    import warnings

    import bitrap.device as device

    monkeypatch.setattr(device, "cpu_has_native_bf16", lambda: False)
    device._warn_slow_bf16.cache_clear()
    cpu = torch.device("cpu")
    with pytest.warns(RuntimeWarning, match="run.precision=fp32"):
        with device.autocast(cpu, "bf16"):
            assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.bfloat16
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second use is quiet, and fp32 never warns
        with device.autocast(cpu, "bf16"), device.autocast(cpu, "fp32"):
            pass
    monkeypatch.setattr(device, "cpu_has_native_bf16", lambda: True)
    device._warn_slow_bf16.cache_clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with device.autocast(cpu, "bf16"):
            pass
