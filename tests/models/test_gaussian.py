import torch
from torch.distributions import MultivariateNormal

from bitrap.models import gaussian as G


def test_log_prob_and_sample_match_torch_distributions():
    g = torch.Generator().manual_seed(0)
    p = torch.randn(50, 5, generator=g, dtype=torch.float64)
    mu, cov = G.split_params(p)
    x = torch.randn(50, 2, generator=g, dtype=torch.float64)
    ref = MultivariateNormal(mu, covariance_matrix=cov).log_prob(x)
    torch.testing.assert_close(G.log_prob(x, mu, cov), ref)
    eps = torch.randn(50, 2, generator=g, dtype=torch.float64)
    L = torch.linalg.cholesky(cov)
    torch.testing.assert_close(G.sample(mu, cov, eps), mu + (L @ eps[..., None])[..., 0])


def test_guards_keep_extreme_parameters_finite():
    p = torch.tensor([[0.0, 0.0, -50.0, 50.0, 40.0], [1e3, -1e3, 60.0, -60.0, -40.0]], requires_grad=True)
    mu, cov = G.split_params(p)
    lp = G.log_prob(torch.zeros(2, 2), mu, cov)
    assert torch.isfinite(lp).all() and torch.isfinite(cov).all()
    lp.sum().backward()
    assert torch.isfinite(p.grad).all()
    mix = G.mixture_log_prob(torch.zeros(2, 2), torch.tensor([[0.0, -float("inf")]] * 2),
                             mu[:, None].expand(2, 2, 2), cov[:, None].expand(2, 2, 2, 2))
    assert torch.isfinite(mix).all()


def test_densest_component_is_a_mode_not_the_heaviest_weight():
    # Three equal-width components: a lone one with the largest weight, two close together.
    mu = torch.tensor([[[5.0, 0.0], [0.0, 0.0], [0.2, 0.0]]])
    cov = torch.eye(2).expand(1, 3, 1, 2, 2) * 0.25
    log_pi = torch.log(torch.tensor([[0.4, 0.3, 0.3]]))
    assert int(log_pi.argmax()) == 0
    assert int(G.densest_component(log_pi, mu, cov)) in (1, 2)
    # With the lone component far heavier, it is the mode again.
    assert int(G.densest_component(torch.log(torch.tensor([[0.9, 0.05, 0.05]])), mu, cov)) == 0
