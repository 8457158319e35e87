import numpy as np
import pytest
from scipy.stats import gaussian_kde

from bitrap.kde import kde_log_likelihood, kde_nll


@pytest.mark.parametrize("d", [2, 4])
def test_matches_scipy_on_random_and_near_degenerate_clouds(d):
    rng = np.random.default_rng(0)
    groups, points = [], []
    for i in range(12):
        n = 50 + 37 * i
        x = rng.normal(size=(n, d)) @ rng.normal(size=(d, d))
        if i % 3 == 1:  # nearly on a line (or hyper-plane): tiny spread in one direction
            x[:, -1] = x[:, 0] * 2.0 + 1e-4 * rng.normal(size=n)
        if i % 3 == 2:  # tight cloud far from the origin
            x = 1e-3 * x + 50.0
        groups.append(x)
        points.append(x[0] + 0.3 * (x[1] - x[0]))  # inside the cloud, also for near-degenerate ones
        groups.append(x)
        points.append(x.mean(0) + rng.normal(scale=0.5 * x.std(0), size=d))
    for x, p in zip(groups, points):
        ours = kde_log_likelihood(x[None], p[None])[0]
        ref = gaussian_kde(x.T).logpdf(p)[0]
        # 1e-4 absolute wherever the value can matter (far below the -20 clip is still checked,
        # relatively: there float64 round-off of an ill-conditioned covariance dominates).
        assert abs(ours - ref) < 1e-4 or (ref < -1e3 and abs(ours - ref) < 1e-5 * abs(ref)), (ours, ref)


def test_batched_equals_one_by_one():
    rng = np.random.default_rng(1)
    s = rng.normal(size=(7, 300, 2))
    p = rng.normal(size=(7, 2))
    batched = kde_log_likelihood(s, p, chunk=3)
    single = [kde_log_likelihood(s[i:i + 1], p[i:i + 1])[0] for i in range(7)]
    np.testing.assert_allclose(batched, single, rtol=1e-12)


def test_collapsed_cloud_is_finite_and_clipped():
    s = np.ones((1, 100, 2))
    ll = kde_log_likelihood(s, np.array([[5.0, 5.0]]))
    assert np.isfinite(ll).all() and ll[0] < -20  # far from a collapsed cloud: very unlikely, not -inf
    assert kde_log_likelihood(s, np.array([[1.0, 1.0]]))[0] > 20  # on it: a tall, finite peak
    r = kde_nll(np.ones((1, 100, 3, 2)), np.full((1, 3, 2), 5.0))
    assert r["anll"] == pytest.approx(20.0) and r["fnll"] == pytest.approx(20.0)


def test_nll_shapes_and_values():
    rng = np.random.default_rng(2)
    pred = rng.normal(size=(3, 400, 4, 2))
    gt = np.zeros((3, 4, 2))
    r = kde_nll(pred, gt)
    assert len(r["nll_per_step"]) == 4 and r["fnll"] == r["nll_per_step"][-1]
    # density of a standard normal at the origin: log(1 / 2pi) ~ -1.84; the KDE smooths a bit wider
    assert 1.5 < r["anll"] < 2.3
    with pytest.raises(ValueError, match=r"expected \(N, K, T, d\)"):
        kde_nll(pred[0], gt)


def test_clipped_share_counts_the_agent_steps_at_the_clip():
    rng = np.random.default_rng(5)
    pred = rng.normal(size=(4, 300, 3, 2))
    gt = np.zeros((4, 3, 2))
    gt[1, 2] = 50.0  # far outside agent 1's cloud at its last step, and all of agent 3's steps
    gt[3] = 50.0
    r = kde_nll(pred, gt)
    assert r["nll_clipped_per_step"] == pytest.approx([0.25, 0.25, 0.5])
    assert r["nll_clipped"] == pytest.approx(4 / 12)
    assert r["nll_per_step"][2] > r["nll_per_step"][0]  # each clipped agent-step counts 20 nats
    assert kde_nll(pred, np.zeros((4, 3, 2)))["nll_clipped"] == 0.0


def test_kde_nll_of_a_model_resumes_after_an_interruption_with_the_same_result(tiny_np_run, tmp_path, monkeypatch):
    import bitrap.evaluate
    from bitrap.checkpoint import load_model
    from bitrap.data import load_split
    from bitrap.evaluate import kde_nll_of_model

    model, cfg, _ = load_model(tiny_np_run)
    windows = load_split(cfg.data, "test", seed=0).subset(np.arange(40))
    first16 = windows.subset(np.arange(16))
    kw = dict(samples=50, seed=3, batch_size=8)

    def score(pred, fut):  # a score that depends on every draw (a tiny model's KDE-NLL may sit on the clip)
        return pred[..., 0].mean(1) - fut[..., 0]

    monkeypatch.setattr(bitrap.evaluate, "kde_nll_per_agent", score)
    straight = kde_nll_of_model(model, windows, **kw)
    calls = []

    def stopped_at_the_third_batch(pred, fut):
        calls.append(len(pred))
        if len(calls) == 3:
            raise KeyboardInterrupt
        return score(pred, fut)

    file = tmp_path / "nll.partial.npz"
    monkeypatch.setattr(bitrap.evaluate, "kde_nll_per_agent", stopped_at_the_third_batch)
    with pytest.raises(KeyboardInterrupt):
        kde_nll_of_model(model, windows, **kw, resume_file=file, resume_key="run A", save_seconds=0)
    with np.load(file) as saved:
        assert saved["nll"].shape == (16, windows.t_fut)  # the two batches scored before the stop
    monkeypatch.setattr(bitrap.evaluate, "kde_nll_per_agent", score)
    calls.clear()
    other = kde_nll_of_model(model, first16, **kw, resume_file=file, resume_key="run A")  # other windows:
    assert other["anll"] == pytest.approx(kde_nll_of_model(model, first16, **kw)["anll"])  # not resumed
    assert not file.exists()
    with pytest.raises(KeyboardInterrupt):
        monkeypatch.setattr(bitrap.evaluate, "kde_nll_per_agent", stopped_at_the_third_batch)
        kde_nll_of_model(model, windows, **kw, resume_file=file, resume_key="run A", save_seconds=0)
    monkeypatch.setattr(bitrap.evaluate, "kde_nll_per_agent", score)
    resumed = kde_nll_of_model(model, windows, **kw, resume_file=file, resume_key="run A")
    assert resumed["nll_per_step"] == pytest.approx(straight["nll_per_step"], abs=1e-6)
    another_seed = kde_nll_of_model(model, windows, **{**kw, "seed": 4})
    assert resumed["nll_per_step"] != pytest.approx(another_seed["nll_per_step"])  # the draws matter
    assert not file.exists()
