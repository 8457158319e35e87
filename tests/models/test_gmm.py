"""BiTraP-GMM specifics: per-agent component draws, integration, bi-loss, guards."""

import math

import pytest
import torch

from bitrap.config import Config
from bitrap.data.batch import TrajBatch
from bitrap.models import build_model
from bitrap.models import gaussian as G
from bitrap.models.bitrap_gmm import zclip


def small_gmm(**kw):
    cfg = Config()
    m = cfg.model
    m.variant, m.hidden, m.mlp, m.future_hidden, m.decoder_input, m.components = "bitrap_gmm", 32, (32, 16), 8, 16, 4
    m.dropout = 0.0
    for k, v in kw.items():
        setattr(m, k, v)
    return cfg, build_model(m, dt=0.4)


def batch(b=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TrajBatch(torch.randn(b, 8, 6, generator=g), torch.randn(b, 12, 2, generator=g).cumsum(1),
                     torch.full((b,), 8), torch.zeros(b, 2), 0.4)


class FixedLogits(torch.nn.Module):
    def __init__(self, logits):
        super().__init__()
        self.logits = logits

    def forward(self, h):
        return self.logits


def test_components_are_drawn_per_agent():
    """Agent 0's prior puts all mass on component 0, agent 1's on component 3: draws never mix."""
    cfg, model = small_gmm()
    model.eval()
    bt = batch(2)
    logits = torch.full((2, 4), -50.0)
    logits[0, 0] = logits[1, 3] = 50.0
    model.prior = FixedLogits(logits)
    with torch.no_grad():
        model.goal_head[-1].weight.data[2:4] = 0  # tiny goal spread: sampled goals sit on their means
        model.goal_head[-1].bias.data[2:4] = -7.0
        goals_mu = model.goal_head(model._cond(model.encoder(bt.x, bt.obs_len)))[..., :2]
        pred = model(bt.x, bt.obs_len, samples=50, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(pred.goal[0], goals_mu[0, 0].expand(50, 2), atol=0.02)
    assert torch.allclose(pred.goal[1], goals_mu[1, 3].expand(50, 2), atol=0.02)


def test_mixture_integrates_velocities():
    cfg, model = small_gmm()
    bt = batch()
    with torch.no_grad():
        m = model.mixture(bt.x, bt.obs_len)
    torch.testing.assert_close(m.pos_mu, 0.4 * m.vel_mu.cumsum(2))
    torch.testing.assert_close(m.pos_cov, 0.16 * m.vel_cov.cumsum(2))
    assert torch.allclose(m.log_pi.exp().sum(-1), torch.ones(6))
    assert m.pos_cov.shape == (6, 4, 12, 1, 2, 2)


def test_bi_loss_switch_and_finite_gradients():
    cfg, with_bi = small_gmm()
    _, without = small_gmm(bi_loss=False)
    torch.manual_seed(0)
    a = with_bi.loss(batch(), 0, cfg.optim)
    torch.manual_seed(0)
    b = without.loss(batch(), 0, cfg.optim)
    assert "bwd_nll" in a and "bwd_nll" not in b
    a["loss"].backward()
    grads = [p.grad for p in with_bi.parameters() if p.grad is not None]
    assert len(grads) > 0.8 * len(list(with_bi.parameters()))  # the loss reaches (almost) every parameter
    assert all(torch.isfinite(g).all() for g in grads) and any(g.abs().sum() > 0 for g in grads)


def test_most_likely_path_and_zclip_ramp():
    cfg, model = small_gmm()
    model.eval()
    bt = batch()
    favourite = torch.arange(6) % 4  # agent i's prior prefers component i mod 4
    logits = torch.zeros(6, 4)
    logits[torch.arange(6), favourite] = 3.0
    model.prior = FixedLogits(logits)
    with torch.no_grad():
        path = model.most_likely(bt.x, bt.obs_len)
        mode = model.most_likely(bt.x, bt.obs_len, rule="density")
        means = model.mixture(bt.x, bt.obs_len).pos_mu  # (B, C, T, 2)
    assert path.shape == mode.shape == (6, 12, 2)
    torch.testing.assert_close(path, means[torch.arange(6), favourite])  # the top-weight component's mean path
    # the density rule also returns one component's mean path per agent (whichever is densest)
    assert all(any(torch.equal(mode[i], means[i, c]) for c in range(4)) for i in range(6))
    with pytest.raises(ValueError, match="rule"):
        model.most_likely(bt.x, bt.obs_len, rule="mean")
    assert 0.05 <= zclip(0, cfg.optim) < 0.1 and zclip(10_000, cfg.optim) > 4.99


def test_short_training_stays_finite_over_seeds(tmp_path):
    from bitrap.config import load_config
    from bitrap.train import fit

    for seed in range(3):
        cfg = load_config(None, ["data.source=simulator", "data.sim_agents=40", "model.variant=bitrap_gmm",
                                 "model.hidden=32", "model.mlp=[32,16]", "model.future_hidden=8",
                                 "model.decoder_input=16", "model.components=5", "optim.batch_size=32",
                                 "optim.epochs=2", "run.eval_samples=5", f"run.seed={seed}"])
        res = fit(cfg, tmp_path / f"s{seed}", progress=False)  # raises on a non-finite loss
        assert math.isfinite(res.best_val["ade"])


def test_boxes_use_two_independent_blocks():
    cfg, model = small_gmm(input_dim=4, output_dim=4)
    g = torch.Generator().manual_seed(0)
    bt = TrajBatch(torch.randn(3, 15, 4, generator=g), 0.01 * torch.randn(3, 45, 4, generator=g).cumsum(1),
                   torch.full((3,), 15), torch.zeros(3, 4), 1 / 30)
    model.horizon = model.decoder.horizon = 45
    model.dt = 1 / 30
    loss = model.loss(bt, 0, cfg.optim)
    assert torch.isfinite(loss["loss"])
    with torch.no_grad():
        m = model.mixture(bt.x, bt.obs_len)
        pred = model(bt.x, bt.obs_len, samples=5, generator=torch.Generator().manual_seed(0))
    assert m.pos_cov.shape == (3, 4, 45, 2, 2, 2) and pred.traj.shape == (3, 5, 45, 4)


def test_most_likely_paths_of_boxes_come_back_in_pixels():
    """FDE-ML on first-person data compares pixel boxes with pixel boxes (as the sampled paths do)."""
    import numpy as np

    from bitrap.data.boxes import BoxWindows, denormalise_boxes
    from bitrap.evaluate import most_likely_paths

    torch.manual_seed(0)
    cfg, model = small_gmm(input_dim=4, output_dim=4)
    model.horizon = model.decoder.horizon = 45
    rng = np.random.default_rng(0)
    start = rng.uniform(200, 800, (3, 1, 2))
    boxes = np.concatenate([start, start + 80], -1) + np.arange(60)[None, :, None]  # (3, 60, 4) pixels
    w = BoxWindows(obs=boxes[:, :15].astype(np.float32), fut=boxes[:, 15:].astype(np.float32),
                   occlusion=np.zeros((3, 60), int), video=np.array(["v"] * 3), ped_id=np.array(["a", "b", "c"]),
                   frame=np.arange(3))
    with torch.no_grad():
        ml = most_likely_paths(model.eval(), w)
        b = w.batch(slice(0, 3))
        want = denormalise_boxes((model.most_likely(b.x, b.obs_len) + b.last_pos[:, None]).numpy())
    assert ml.shape == (3, 1, 45, 4)
    np.testing.assert_allclose(ml[:, 0], want, rtol=1e-5, atol=1e-3)  # pixel boxes, not model units


def test_sigma_floor_and_goal_clamp_come_from_the_config():
    """model.log_sigma_min floors every goal and velocity sigma; model.goal_log_prob_max caps the goal term."""
    bt = batch()
    for floor in (-2.0, -7.0):
        cfg, model = small_gmm(log_sigma_min=floor)
        with torch.no_grad():
            for layer in (model.goal_head[-1], model.decoder.out_fwd, model.decoder.out_bwd):
                if layer.bias is not None:
                    layer.bias.fill_(-50.0)  # every raw log-sigma far below the floor
            m = model.mixture(bt.x, bt.obs_len)
        for cov in (m.goal_cov, m.vel_cov):
            var = torch.diagonal(cov, dim1=-2, dim2=-1)
            torch.testing.assert_close(var.min(), torch.tensor(math.exp(2 * floor)), rtol=1e-4, atol=0)
    capped = {}
    for cap in (6.0, -1e6):
        cfg, model = small_gmm(goal_log_prob_max=cap)
        torch.manual_seed(0)
        with torch.no_grad():
            capped[cap] = float(model.loss(bt, 0, cfg.optim)["goal_nll"])
    assert capped[-1e6] == pytest.approx(1e6) and capped[6.0] < 1e5  # every agent clamped / none
    with pytest.raises(ValueError, match="log_sigma_min"):
        small_gmm(log_sigma_min=5.0)


def test_traj_log_prob_cap_clamps_each_step_of_both_directions():
    """model.traj_log_prob_max caps every step's forward and backward log-likelihood; None leaves them."""
    bt = batch()
    out = {}
    for cap in (None, 1e6, -1e6):
        cfg, model = small_gmm(traj_log_prob_max=cap)
        torch.manual_seed(0)
        out[cap] = model.loss(bt, 0, cfg.optim)
    for k in ("fwd_nll", "bwd_nll", "goal_nll"):  # a cap above every value changes nothing
        torch.testing.assert_close(out[1e6][k], out[None][k])
    t = bt.y.shape[1]
    assert float(out[-1e6]["fwd_nll"]) == pytest.approx(t * 1e6)  # every step clamped
    assert float(out[-1e6]["bwd_nll"]) == pytest.approx(t * 1e6)
    torch.testing.assert_close(out[-1e6]["goal_nll"], out[None]["goal_nll"])  # the goal has its own cap


def test_logit_centering_and_the_predict_time_clip():
    """logit_center: a shift of every logit changes nothing; without it the clip flattens shifted
    logits. test_logit_clip=False lets the prior's weights spread beyond the training clip."""
    logits = torch.tensor([[8.0, 0.0, -1.0, 2.0]])
    _, raw = small_gmm()
    _, centred = small_gmm(logit_center=True)
    torch.testing.assert_close(centred._log_pi(logits + 100.0, 5.0), centred._log_pi(logits, 5.0))
    torch.testing.assert_close(raw._log_pi(logits + 100.0, 5.0).exp(), torch.full((1, 4), 0.25))
    assert raw._log_pi(logits, None).exp()[0, 0] > raw._log_pi(logits, 5.0).exp()[0, 0]
    bt = batch()
    for flag, clip in ((True, 5.0), (False, None)):
        _, model = small_gmm(test_logit_clip=flag)
        model.prior = FixedLogits(logits.expand(len(bt.x), -1) * 3)
        with torch.no_grad():
            got = model.mixture(bt.x, bt.obs_len).log_pi
        torch.testing.assert_close(got, model._log_pi(logits.expand(len(bt.x), -1) * 3, clip))


def test_output_unit_rescales_the_mixture_and_nothing_else():
    """With output_unit u, the same weights predict u times the paths for targets u times as large."""
    cfg, one = small_gmm()
    _, scaled = small_gmm(output_unit=0.01)
    scaled.load_state_dict(one.state_dict())
    bt = batch()
    bt_u = TrajBatch(bt.x, 0.01 * bt.y, bt.obs_len, bt.last_pos, bt.dt)
    losses = {}
    for name, model, b in (("one", one, bt), ("scaled", scaled, bt_u)):
        torch.manual_seed(0)
        losses[name] = model.loss(b, 50, cfg.optim)
    for key in ("goal_nll", "fwd_nll", "bwd_nll", "kl"):
        torch.testing.assert_close(losses["scaled"][key], losses["one"][key])
    with torch.no_grad():
        p1 = one(bt.x, bt.obs_len, samples=4, generator=torch.Generator().manual_seed(1))
        pu = scaled(bt.x, bt.obs_len, samples=4, generator=torch.Generator().manual_seed(1))
        m1, mu = one.mixture(bt.x, bt.obs_len), scaled.mixture(bt.x, bt.obs_len)
    torch.testing.assert_close(pu.traj, 0.01 * p1.traj)
    torch.testing.assert_close(pu.goal, 0.01 * p1.goal)
    torch.testing.assert_close(mu.pos_mu, 0.01 * m1.pos_mu)
    torch.testing.assert_close(mu.pos_cov, 1e-4 * m1.pos_cov)
    with pytest.raises(ValueError, match="output_unit"):
        small_gmm(output_unit=0.0)


def test_batch_mutual_information_known_answers():
    """Same one-hot for every agent: 0; one distinct one-hot per component: log C; uniform: 0."""
    from bitrap.models.bitrap_gmm import batch_mutual_information

    c = 5
    hot = torch.full((c, c), -1e4).fill_diagonal_(0.0).log_softmax(-1)
    assert batch_mutual_information(hot).item() == pytest.approx(math.log(c), abs=1e-5)
    assert batch_mutual_information(hot[:1].expand(7, c)).item() == pytest.approx(0.0, abs=1e-5)
    assert batch_mutual_information(torch.zeros(7, c).log_softmax(-1)).item() == pytest.approx(0.0, abs=1e-6)
    logits = torch.randn(9, c, generator=torch.Generator().manual_seed(0))
    d = torch.distributions.Categorical(logits=logits)
    want = torch.distributions.Categorical(probs=d.probs.mean(0)).entropy() - d.entropy().mean()
    torch.testing.assert_close(batch_mutual_information(logits.log_softmax(-1)), want)


@pytest.mark.parametrize("mi_on, moved, still", [("prior", "prior", "posterior"), ("posterior", "posterior", "prior")])
def test_mi_on_picks_the_distribution_whose_information_is_rewarded(mi_on, moved, still):
    cfg, model = small_gmm(mi_on=mi_on)
    out = model.loss(batch(), 2000, cfg.optim)
    out["mi"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in getattr(model, moved).parameters())
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in getattr(model, still).parameters())


@pytest.mark.parametrize("key, layer", [("backward_cond", "bwd_cond"), ("forward_z", "fwd_cond")])
def test_component_conditioning_sampled_mean_path_equals_the_mixture_and_learns(key, layer):
    """With zero goal and velocity noise, the sample of component j is the mixture's mean path of j
    (so the per-component term is picked per sample); zeroing the term gives the model without it;
    gradients reach it."""
    cfg, model = small_gmm(**{key: True})
    _, plain = small_gmm()
    model.eval()
    bt = batch(3)
    weight = getattr(model.decoder, layer).weight
    with torch.no_grad():
        weight.normal_(0, 0.5)
        m = model.mixture(bt.x, bt.obs_len)
        cdf = m.log_pi.exp().cumsum(-1)
        for j in range(4):
            lo = torch.zeros(3) if j == 0 else cdf[:, j - 1]
            u = ((lo + cdf[:, j]) / 2)[:, None]  # inside component j's CDF interval
            pred = model(bt.x, bt.obs_len, noise=(u, torch.zeros(3, 1, 2), torch.zeros(3, 1, 12, 2)))
            torch.testing.assert_close(pred.traj[:, 0], m.pos_mu[:, j], atol=1e-5, rtol=1e-4)
        noise = (torch.rand(3, 6), torch.randn(3, 6, 2), torch.randn(3, 6, 12, 2))
        with_term = model(bt.x, bt.obs_len, noise=noise).traj
        plain.load_state_dict({k: v for k, v in model.state_dict().items() if layer not in k})
        plain.eval()
        weight.zero_()
        torch.testing.assert_close(model(bt.x, bt.obs_len, noise=noise).traj, plain(bt.x, bt.obs_len, noise=noise).traj)
        assert not torch.allclose(with_term, plain(bt.x, bt.obs_len, noise=noise).traj)
    model.train()
    weight.data.normal_(0, 0.5)
    model.loss(batch(), 2000, cfg.optim)["loss"].backward()
    assert weight.grad.abs().sum() > 0


@pytest.mark.parametrize("key, value", [("backward_cond", True), ("forward_z", True), ("mi_on", "both"),
                                        ("gmm_sample", "mean"), ("traj_log_prob_max", 6.0),
                                        ("logit_center", True), ("test_logit_clip", False)])
def test_gmm_only_keys_are_checked(key, value):
    from bitrap.config import ConfigError

    cfg = Config()
    setattr(cfg.model, key, value)
    if key in ("backward_cond", "forward_z", "traj_log_prob_max", "logit_center", "test_logit_clip"):
        cfg.model.variant = "bitrap_np"
    with pytest.raises(ConfigError, match=f"model.{key}"):
        cfg.validate()


def test_fresh_sampling_redraws_around_the_fed_back_means():
    """gmm_sample=fresh: with zero output noise the path is the integrated means of the steps
    (conditioned on the fed-back draws); the fed-back path itself is what 'feedback' returns; and
    the noise tuple must carry the fourth tensor."""
    _, fresh = small_gmm(gmm_sample="fresh")
    _, feedback = small_gmm()
    feedback.load_state_dict(fresh.state_dict())
    fresh.eval(), feedback.eval()
    bt = batch(3)
    u, eg, ev = torch.rand(3, 5), torch.randn(3, 5, 2), torch.randn(3, 5, 12, 2)
    with torch.no_grad():
        fed = feedback(bt.x, bt.obs_len, noise=(u, eg, ev)).traj
        mean_path = fresh(bt.x, bt.obs_len, noise=(u, eg, ev, torch.zeros(3, 5, 12, 2))).traj
        redrawn = fresh(bt.x, bt.obs_len, noise=(u, eg, ev, torch.randn(3, 5, 12, 2))).traj
        # the fed-back draw is mean + L eps, so 'feedback' minus the mean path is the integrated L eps
        same_noise = fresh(bt.x, bt.obs_len, noise=(u, eg, ev, ev)).traj
        pred = fresh(bt.x, bt.obs_len, samples=4, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(same_noise, fed)
    assert not torch.allclose(mean_path, fed) and not torch.allclose(redrawn, fed)
    # zero output noise: the integrated means of the steps, the means conditioned on the fed-back draws
    with torch.no_grad():
        h = fresh.encoder(bt.x, bt.obs_len)
        comp = (u[..., None] > fresh._log_pi(fresh.prior(h), 5.0).exp().cumsum(-1)[:, None, :]).sum(-1)
        rows = torch.arange(3)[:, None]
        cond = fresh._cond(h)
        goal_mu, goal_cov = fresh._split(fresh.goal_head(cond))
        goal = G.sample_blocks(goal_mu[rows, comp], goal_cov[rows, comp], eg)
        mu, _, _ = fresh._decode(fresh.decoder.backward_init(cond)[rows, comp].reshape(15, -1),
                                 fresh._forward_rows(h)[rows, comp].reshape(15, 12, -1), goal.reshape(15, 2),
                                 ev.reshape(15, 12, 2))
    torch.testing.assert_close(mean_path, 0.4 * mu.view(3, 5, 12, 2).cumsum(2))
    assert pred.traj.shape == (3, 4, 12, 2)
    with pytest.raises(ValueError, match="takes 4"):
        fresh(bt.x, bt.obs_len, noise=(u, eg, ev))


def test_scene_goal_frame_scores_the_goal_in_the_scene_frame():
    """model.goal_frame=scene (the official ETH-UCY quirk) moves only the goal NLL's target."""
    cfg, rel = small_gmm()
    _, scene = small_gmm(goal_frame="scene")
    scene.load_state_dict(rel.state_dict())
    bt = batch()
    with pytest.raises(ValueError, match="model.goal_frame=scene needs batches with a scene position"):
        scene.loss(bt, step=10_000, optim=cfg.optim)
    torch.manual_seed(0)
    ref = rel.loss(bt, step=10_000, optim=cfg.optim)
    bt.scene_pos = torch.zeros(6, 2)
    torch.manual_seed(0)
    same = scene.loss(bt, step=10_000, optim=cfg.optim)
    torch.testing.assert_close(same["goal_nll"], ref["goal_nll"])
    bt.scene_pos = torch.full((6, 2), 5.0)
    torch.manual_seed(0)
    moved = scene.loss(bt, step=10_000, optim=cfg.optim)
    torch.testing.assert_close(moved["fwd_nll"], ref["fwd_nll"])
    assert float(moved["goal_nll"]) > float(ref["goal_nll"]) + 1.0


def test_linear_goal_head_shifts_each_component_by_a_fixed_offset():
    """model.goal_head=linear (the official GMM): one layer from [h, one-hot z], so the gap between two
    components' goal means (and log-sigmas) is the same for every agent; the MLP head's is not."""
    cfg, lin = small_gmm(goal_head="linear")
    _, deep = small_gmm()
    assert sum(isinstance(m, torch.nn.Linear) for m in lin.goal_head) == 1
    h = torch.randn(5, 32)

    def gaps(model):
        raw = model.goal_head(model._cond(h)).detach()  # (B, C, 5): mean, log-sigma, correlation
        return raw[:, 1:, :4] - raw[:, :1, :4]  # component c against component 0, per agent

    g = gaps(lin)
    torch.testing.assert_close(g, g[:1].expand_as(g))
    g = gaps(deep)
    assert (g - g[:1]).abs().max() > 1e-3
    out = lin.loss(batch(), step=10_000, optim=cfg.optim)
    assert torch.isfinite(out["loss"])
    out["loss"].backward()
    assert lin.goal_head[0].weight.grad.abs().sum() > 0


def test_separate_goal_embedding_reads_the_goal_with_its_own_layer():
    """model.goal_embed=separate: only the first backward input (the goal draw) goes through the new layer.
    With that layer set to the shared one, the model is the shared-embedding model."""
    cfg, sep = small_gmm(goal_embed="separate")
    _, shared = small_gmm()
    state = shared.state_dict()
    missing = set(sep.state_dict()) - set(state)
    assert missing == {"decoder.bwd_goal_input.weight", "decoder.bwd_goal_input.bias"}
    state["decoder.bwd_goal_input.weight"] = state["decoder.bwd_input.weight"].clone()
    state["decoder.bwd_goal_input.bias"] = state["decoder.bwd_input.bias"].clone()
    sep.load_state_dict(state)
    bt = batch()
    g = torch.Generator().manual_seed(3)
    noise = (torch.rand(6, 5, generator=g), torch.randn(6, 5, 2, generator=g), torch.randn(6, 5, 12, 2, generator=g))
    sep.eval()
    shared.eval()
    with torch.no_grad():
        torch.testing.assert_close(sep(bt.x, bt.obs_len, noise=noise).traj, shared(bt.x, bt.obs_len, noise=noise).traj)
        sep.decoder.bwd_goal_input.weight.mul_(3.0)  # the goal's layer alone now differs
        assert not torch.allclose(sep(bt.x, bt.obs_len, noise=noise).traj, shared(bt.x, bt.obs_len, noise=noise).traj)
    sep.train()
    out = sep.loss(bt, step=10_000, optim=cfg.optim)
    out["loss"].backward()
    assert sep.decoder.bwd_goal_input.weight.grad.abs().sum() > 0
