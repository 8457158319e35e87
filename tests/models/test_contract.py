"""One contract over every model variant (in the spirit of scikit-learn's check_estimator)."""

import numpy as np
import pytest
import torch

from bitrap.config import Config
from bitrap.data.batch import TrajBatch
from bitrap.data.simulator import simulate_windows
from bitrap.models import VARIANTS, build_model


def small_cfg(variant: str) -> Config:
    cfg = Config()
    m = cfg.model
    m.variant, m.hidden, m.latent, m.mlp, m.future_hidden, m.decoder_input, m.k_train = (
        variant, 32, 8, (32, 16), 8, 16, 6)
    m.dropout = 0.0
    return cfg


def random_batch(b=5, seed=0, full=False):
    g = torch.Generator().manual_seed(seed)
    obs_len = torch.full((b,), 8) if full else torch.randint(2, 9, (b,), generator=g)
    x = torch.randn(b, 8, 6, generator=g)
    pad = torch.arange(8)[None, :] < (8 - obs_len)[:, None]
    x[pad] = 0
    return TrajBatch(x, torch.randn(b, 12, 2, generator=g), obs_len, torch.zeros(b, 2), 0.4)


@pytest.mark.parametrize("variant", VARIANTS)
def test_shapes_and_finite_loss(variant):
    cfg = small_cfg(variant)
    model = build_model(cfg.model)
    batch = random_batch()
    pred = model(batch.x, batch.obs_len, samples=7)
    k = 7 if model.stochastic else 1
    assert pred.goal.shape == (5, k, 2) and pred.traj.shape == (5, k, 12, 2)
    losses = model.loss(batch, step=0, optim=cfg.optim)
    assert all(torch.isfinite(v) for v in losses.values())


@pytest.mark.parametrize("variant", VARIANTS)
def test_gradients_reach_every_parameter(variant):
    cfg = small_cfg(variant)
    cfg.optim.kl_center = 0  # KL weight already large at step 0, so the prior gets gradients
    model = build_model(cfg.model)
    model.loss(random_batch(16), step=1000, optim=cfg.optim)["loss"].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing


@pytest.mark.parametrize("variant", VARIANTS)
def test_same_seed_same_output_in_eval_mode(variant):
    cfg = small_cfg(variant)
    model = build_model(cfg.model).eval()
    batch = random_batch()
    with torch.no_grad():
        torch.manual_seed(3)
        a = model(batch.x, batch.obs_len, samples=4).traj
        torch.manual_seed(3)
        b = model(batch.x, batch.obs_len, samples=4).traj
        torch.manual_seed(4)
        c = model(batch.x, batch.obs_len, samples=4).traj
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert torch.equal(a, c) != model.stochastic  # another seed, other samples, unless deterministic


@pytest.mark.parametrize("variant", VARIANTS)
def test_padding_does_not_change_the_encoding(variant):
    model = build_model(small_cfg(variant).model).eval()
    batch = random_batch(4, full=True)
    short_len = torch.tensor([3, 3, 3, 3])
    x_pad = batch.x.clone()
    x_pad[:, :5] = 0
    x_garbage = x_pad.clone()
    x_garbage[:, :5] = 99.0  # padded steps must be ignored whatever they hold
    torch.manual_seed(0)
    noise = None if variant in ("bitrap_d", "lstm", "bitrap_gmm") else torch.randn(4, 3, 8)
    kw = {"samples": 3, "generator": torch.Generator().manual_seed(0)} if variant == "bitrap_gmm" else {}

    def run(x, n):
        if "generator" in kw:
            kw["generator"] = torch.Generator().manual_seed(0)
        with torch.no_grad():
            return model(x, n, noise=noise, **kw).traj

    a = run(x_pad, short_len)
    torch.testing.assert_close(a, run(x_garbage, short_len))  # padded steps are ignored whatever they hold
    torch.testing.assert_close(a, run(batch.x[:, 5:], short_len), atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("variant", VARIANTS)
def test_translating_the_world_translates_predictions(variant):
    from bitrap.evaluate import sample_futures

    model = build_model(small_cfg(variant).model).eval()
    w = simulate_windows("test", n_agents=4, seed=1)
    shifted = w.subset(np.arange(len(w)))
    offset = np.array([123.0, -45.0], np.float32)
    shifted.obs = w.obs + offset
    shifted.fut = w.fut + offset
    shifted.feat = w.feat.copy()
    shifted.feat[..., 0:2] += offset
    a = sample_futures(model, w, samples=3, seed=0)
    b = sample_futures(model, shifted, samples=3, seed=0)
    np.testing.assert_allclose(b - offset, a, atol=1e-4)


@pytest.mark.parametrize("best_of_many, select", [("goal", "fp32"), ("separate", "fp32"), ("separate", "all")])
def test_selected_decoding_matches_decoding_every_sample(best_of_many, select):
    """Decoding only the one path the loss reaches gives the all-K loss and its gradients:
    ``goal`` (official) takes the path of the sample nearest the true goal, ``separate`` (the
    paper's equation) the nearest path, found by a no-gradient pass (here in fp32) or by decoding
    all K with gradients (``all``)."""
    cfg = small_cfg("bitrap_np")
    cfg.model.best_of_many, cfg.model.select_precision = best_of_many, select
    model = build_model(cfg.model)
    batch = random_batch(6)

    def reference_loss():
        # Decode all K samples, then pick the goal-nearest one (the official way).
        from bitrap.data.features import POSITION_SCALE
        from bitrap.models.parts import GaussianLatent

        h = model.encoder(batch.x, batch.obs_len)
        code = model.future_encoder(batch.y / POSITION_SCALE, h)
        mu_q, lv_q = model.latent.posterior_params(h, code)
        mu_p, lv_p = model.latent.prior_params(h)
        noise = torch.randn(6, cfg.model.k_train, cfg.model.latent)
        goal = model._goals(h, GaussianLatent.sample(mu_q, lv_q, noise))
        traj = model.decoder(h, goal)
        goal_err = torch.linalg.norm(goal - batch.y[:, None, -1], dim=-1)  # (B, K)
        traj_err = torch.linalg.norm(traj - batch.y[:, None], dim=-1).sum(-1)  # (B, K)
        if best_of_many == "goal":
            best = goal_err.argmin(1)
            r = torch.arange(6)
            goal_l, traj_l = goal_err[r, best].mean(), traj_err[r, best].mean()
        else:
            goal_l, traj_l = goal_err.min(1).values.mean(), traj_err.min(1).values.mean()
        kl = GaussianLatent.kl(mu_q, lv_q, mu_p, lv_p).clamp(min=cfg.optim.kl_floor).mean()
        from bitrap.models.bitrap import kl_weight

        return goal_l + traj_l + kl_weight(10, cfg.optim) * kl

    torch.manual_seed(0)
    ours = model.loss(batch, 10, cfg.optim)["loss"]
    g_ours = torch.autograd.grad(ours, list(model.parameters()), allow_unused=True)
    torch.manual_seed(0)
    ref = reference_loss()
    g_ref = torch.autograd.grad(ref, list(model.parameters()), allow_unused=True)
    torch.testing.assert_close(ours, ref)
    for a, b in zip(g_ours, g_ref):
        if a is None or b is None:
            assert a is None and b is None
        else:
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_separate_best_of_many_is_not_larger_than_goal_selected():
    cfg = small_cfg("bitrap_np")
    model = build_model(cfg.model)
    batch = random_batch(8)
    torch.manual_seed(0)
    a = model.loss(batch, 0, cfg.optim)
    cfg.model.best_of_many = "separate"
    torch.manual_seed(0)
    b = model.loss(batch, 0, cfg.optim)
    assert float(b["traj"].detach()) <= float(a["traj"].detach()) + 1e-6
    torch.testing.assert_close(a["goal"], b["goal"])


def test_separate_selection_in_bf16_stays_near_the_fp32_minimum():
    cfg = small_cfg("bitrap_np")
    cfg.model.best_of_many = "separate"
    model = build_model(cfg.model)
    batch = random_batch(32, full=True)
    losses = {}
    for precision in ("fp32", "bf16"):
        cfg.model.select_precision = precision
        torch.manual_seed(0)
        losses[precision] = float(model.loss(batch, 0, cfg.optim)["traj"].detach())
    # bf16 may pick a near-tied path instead of the exact minimum, never a much worse one.
    assert losses["fp32"] - 1e-6 <= losses["bf16"] <= losses["fp32"] * 1.02


@pytest.mark.parametrize("variant", ["bitrap_np", "bitrap_gmm"])
def test_narrow_backward_decoder_narrows_only_the_per_sample_gru(variant):
    cfg = small_cfg(variant)
    cfg.model.backward_hidden, cfg.model.backward_input = 12, 6
    model = build_model(cfg.model)
    dec = model.decoder
    assert dec.bwd_cell.hidden_size == 12 and dec.fwd_cell.hidden_size == cfg.model.hidden
    assert dec.bwd_cell.input_size == 6 and dec.fwd_cell.input_size == cfg.model.decoder_input
    batch = random_batch()
    pred = model(batch.x, batch.obs_len, samples=3)
    assert pred.traj.shape == (5, 3, 12, 2) and torch.isfinite(pred.traj).all()
    model.loss(random_batch(16), step=1000, optim=cfg.optim)["loss"].backward()
    assert dec.bwd_cell.weight_hh.grad is not None and torch.any(dec.bwd_cell.weight_hh.grad != 0)


def test_goal_head_split_matches_the_concatenated_input():
    from bitrap.models.parts import mlp, mlp_shared_input
    torch.manual_seed(0)
    net = mlp([7, 5, 3])
    shared, per_sample = torch.randn(4, 4), torch.randn(4, 6, 3)
    whole = net(torch.cat([shared[:, None].expand(-1, 6, -1), per_sample], dim=-1))
    torch.testing.assert_close(mlp_shared_input(net, shared, per_sample), whole)


def test_decoder_matches_a_per_sample_rollout():
    """Sharing the forward rollout and the backward initial state across samples changes nothing."""
    torch.manual_seed(0)
    dec = build_model(small_cfg("bitrap_np").model).eval().decoder
    h, goal = torch.randn(3, 32), torch.randn(3, 5, 2)
    rows = []
    for a in range(3):
        for k in range(5):  # one (agent, sample) at a time, everything computed for that row alone
            fwd = dec.out_fwd(dec.roll_forward(h[a:a + 1]))  # (1, T, 2)

            def emit(t, bh, fwd=fwd):
                out = dec.out_bwd(bh) + fwd[:, t]
                return out, out
            rows.append(torch.stack(dec.roll_backward(dec.backward_init(h[a:a + 1]), goal[a, k:k + 1], emit), 1))
    torch.testing.assert_close(dec(h, goal), torch.cat(rows).view(3, 5, 12, 2))


def test_goal_skip_starts_as_the_straight_line_and_learns():
    """With the GRUs' outputs zeroed, a goal-skip decoder draws the straight line to each goal."""
    torch.manual_seed(0)
    cfg = small_cfg("bitrap_np")
    cfg.model.backward_hidden = cfg.model.backward_input = 8
    cfg.model.goal_skip = True
    model = build_model(cfg.model)
    dec = model.decoder
    with torch.no_grad():
        for lin in (dec.out_fwd, dec.out_bwd):
            lin.weight.zero_()
            if lin.bias is not None:
                lin.bias.zero_()
    h, goal = torch.randn(3, 32), torch.randn(3, 5, 2)
    line = torch.arange(1, 13, dtype=torch.float32)[:, None] / 12 * goal[:, :, None]  # (3, 5, 12, 2)
    torch.testing.assert_close(dec(h, goal), line)
    model.loss(random_batch(16), step=1000, optim=cfg.optim)["loss"].backward()
    assert dec.goal_skip.grad is not None and torch.any(dec.goal_skip.grad != 0)
    assert build_model(small_cfg("bitrap_np").model).decoder.goal_skip is None  # off by default


def test_backward_context_matches_a_per_sample_rollout_and_learns():
    """The per-agent context is added to each sample's backward input at the matching step only."""
    torch.manual_seed(0)
    cfg = small_cfg("bitrap_np")
    cfg.model.backward_hidden = cfg.model.backward_input = 8
    cfg.model.backward_context = True
    model = build_model(cfg.model).eval()
    dec = model.decoder
    h, goal = torch.randn(3, 32), torch.randn(3, 5, 2)
    rows = []
    for a in range(3):
        states = dec.roll_forward(h[a:a + 1])  # (1, T, H)
        fwd, ctx = dec.out_fwd(states), dec.bwd_context(states)  # (1, T, 2), (1, T, 8)
        for k in range(5):
            bh, value, outs = dec.backward_init(h[a:a + 1]), goal[a, k:k + 1], []
            for t in range(11, -1, -1):
                bh = dec.bwd_cell(torch.relu(dec.bwd_input(value) + ctx[:, t]), bh)
                value = dec.out_bwd(bh) + fwd[:, t]
                outs.append(value)
            rows.append(torch.stack(outs[::-1], 1))
    torch.testing.assert_close(dec(h, goal), torch.cat(rows).view(3, 5, 12, 2))
    with torch.no_grad():  # the context changes the paths: it is not silently unused
        dec.bwd_context.weight.zero_()
    assert not torch.allclose(dec(h, goal), torch.cat(rows).view(3, 5, 12, 2))
    model.train()
    model.loss(random_batch(16), step=1000, optim=cfg.optim)["loss"].backward()
    assert dec.bwd_context.weight.grad is not None and torch.any(dec.bwd_context.weight.grad != 0)
    assert build_model(small_cfg("bitrap_np").model).decoder.bwd_context is None  # off by default


@pytest.mark.parametrize("variant", ["bitrap_gmm", "trap_np", "bitrap_d"])
def test_backward_context_is_refused_outside_bitrap_np(variant):
    from bitrap.config import ConfigError
    cfg = small_cfg(variant)
    cfg.model.backward_context = True
    with pytest.raises(ConfigError, match="model.backward_context"):
        cfg.validate()



@pytest.mark.parametrize("variant", [v for v in VARIANTS if v != "lstm"])
def test_encoder_dropout_acts_in_training_only(variant):
    cfg = small_cfg(variant)
    plain = build_model(cfg.model)
    cfg.model.encoder_dropout = 0.5
    dropped = build_model(cfg.model)
    # Dropout has no weights: checkpoints load either way.
    assert dropped.state_dict().keys() == plain.state_dict().keys()
    dropped.load_state_dict(plain.state_dict())
    batch = random_batch(64, full=True)
    dropped.train()
    torch.manual_seed(0)
    h = dropped.encoder(batch.x, batch.obs_len)
    ref = plain.encoder(batch.x, batch.obs_len)
    zeroed = h == 0
    assert 0.3 < zeroed.float().mean() < 0.7
    torch.testing.assert_close(h[~zeroed], 2 * ref[~zeroed])  # kept units scaled by 1 / (1 - p)
    dropped.eval()
    plain.eval()
    with torch.no_grad():
        torch.manual_seed(1)
        a = dropped(batch.x, batch.obs_len, samples=3).traj
        torch.manual_seed(1)
        b = plain(batch.x, batch.obs_len, samples=3).traj
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("p", [-0.1, 1.0])
def test_encoder_dropout_out_of_range_is_refused(p):
    from bitrap.config import ConfigError

    cfg = Config()
    cfg.model.encoder_dropout = p
    with pytest.raises(ConfigError, match="model.encoder_dropout"):
        cfg.validate()


@pytest.mark.parametrize("variant", ["bitrap_np", "bitrap_gmm"])
def test_recognition_net_reads_the_chosen_frame_and_start(variant):
    """recognition_frame / recognition_init change what the recognition net reads (official: the scene-frame
    future, started from the last input step) and fail clearly on a batch without a scene position."""
    from bitrap.models.parts import recognition_inputs
    cfg = small_cfg(variant)
    batch = random_batch(full=True)
    h = torch.randn(5, 32)
    fut, start = recognition_inputs(cfg.model, batch, batch.y, h)
    torch.testing.assert_close(fut, batch.y / 3.0)
    assert start is h
    cfg.model.recognition_frame, cfg.model.recognition_init = "scene", "state"
    with pytest.raises(ValueError, match="model.recognition_frame=scene needs batches with a scene position"):
        recognition_inputs(cfg.model, batch, batch.y, h)
    batch.scene_pos = torch.tensor([[1.0, -2.0]]).expand(5, 2)
    fut, start = recognition_inputs(cfg.model, batch, batch.y, h)
    torch.testing.assert_close(fut, batch.y + torch.tensor([1.0, -2.0]))
    torch.testing.assert_close(start, batch.x[:, -1])
    model = build_model(cfg.model)
    assert model.future_encoder.init.in_features == 6 and not model.future_encoder.init_both
    losses = model.loss(batch, step=0, optim=cfg.optim)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert model.future_encoder.init.weight.grad.abs().sum() > 0


def test_official_future_encoder_starts_its_backward_direction_at_zero():
    from bitrap.models.parts import FutureEncoder
    torch.manual_seed(0)
    enc = FutureEncoder(2, 6, 4, dropout=0.0, init_both=False)
    y, start = torch.randn(3, 12, 2), torch.randn(3, 6)
    h0 = torch.stack([enc.init(start), torch.zeros(3, 4)])
    _, hn = enc.gru(y, h0)
    torch.testing.assert_close(enc(y, start), torch.cat([hn[0], hn[1]], -1))
