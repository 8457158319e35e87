"""Building blocks shared by every BiTraP variant (../shared/PROTOCOLS.md "BiTraP-NP").

Shapes: B agents, K samples per agent, T_obs observed and T future steps, H hidden width.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F


def mlp(sizes: list[int], dropout: float = 0.0) -> nn.Sequential:
    """Linear layers of the given widths with ReLU (and optional dropout) between them."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


class Encoder(nn.Module):
    """Observed features -> agent state: Linear + ReLU, then a GRU over the valid steps.

    x: (B, T_obs, D) left-padded, obs_len: (B,) -> h: (B, H)
    """

    def __init__(self, input_dim: int, hidden: int):
        super().__init__()
        self.embed = nn.Linear(input_dim, hidden)
        self.gru = nn.GRU(hidden, hidden, batch_first=True)

    def forward(self, x: Tensor, obs_len: Tensor) -> Tensor:
        """x (B, T_obs, D) left-padded, obs_len (B,) -> h (B, H)."""
        return final_state(self.gru, F.relu(self.embed(x)), obs_len)[0]


def final_state(rnn: nn.RNNBase, e: Tensor, obs_len: Tensor):
    """Final state of ``rnn`` over the valid steps of left-padded inputs e (B, T, F), obs_len (B,).

    Returns the rnn's state (GRU: h of shape (1, B, H); LSTM: (h, c)), padded steps never touched.
    """
    t = e.shape[1]
    if torch.jit.is_tracing() or torch.onnx.is_in_onnx_export() or bool((obs_len == t).all()):
        return rnn(e)[1]
    # Move the padding to the right, then pack.
    shift = (torch.arange(t, device=e.device)[None, :] + (t - obs_len)[:, None]) % t
    e = torch.gather(e, 1, shift[..., None].expand_as(e))
    packed = nn.utils.rnn.pack_padded_sequence(e, obs_len.cpu(), batch_first=True, enforce_sorted=False)
    return rnn(packed)[1]


class FutureEncoder(nn.Module):
    """Recognition-side encoding of the true future: a bidirectional GRU started from the state.

    y: (B, T, 2), h: (B, H) -> (B, 2 * future_hidden)
    """

    def __init__(self, output_dim: int, hidden: int, future_hidden: int, dropout: float):
        super().__init__()
        self.init = nn.Linear(hidden, future_hidden)
        self.gru = nn.GRU(output_dim, future_hidden, batch_first=True, bidirectional=True)
        self.dropout = nn.Dropout(dropout)

    def forward(self, y: Tensor, h: Tensor) -> Tensor:
        """y (B, T, 2) scaled future, h (B, H) -> code (B, 2 * future_hidden)."""
        h0 = self.init(h)[None].expand(2, -1, -1).contiguous()
        _, hn = self.gru(y, h0)  # hn: (2, B, F)
        return self.dropout(torch.cat([hn[0], hn[1]], dim=-1))


class GaussianLatent(nn.Module):
    """Prior p(z|x) and recognition q(z|x,y) as diagonal Gaussians from MLPs (sigma = exp(logvar / 2))."""

    def __init__(self, hidden: int, cond: int, latent: int, mlp_sizes: tuple[int, ...]):
        super().__init__()
        self.latent = latent
        self.prior = mlp([hidden, *mlp_sizes, 2 * latent])
        self.posterior = mlp([hidden + cond, *mlp_sizes, 2 * latent])

    def prior_params(self, h: Tensor) -> tuple[Tensor, Tensor]:
        """p(z|x): mean and log-variance, each (B, Z)."""
        mu, logvar = self.prior(h).chunk(2, dim=-1)
        return mu, logvar

    def posterior_params(self, h: Tensor, fut_code: Tensor) -> tuple[Tensor, Tensor]:
        """q(z|x, y): mean and log-variance, each (B, Z)."""
        mu, logvar = self.posterior(torch.cat([h, fut_code], dim=-1)).chunk(2, dim=-1)
        return mu, logvar

    @staticmethod
    def sample(mu: Tensor, logvar: Tensor, noise: Tensor) -> Tensor:
        """z = mu + sigma * noise; mu, logvar: (B, Z), noise: (B, K, Z) -> (B, K, Z)."""
        return mu[:, None] + torch.exp(0.5 * logvar)[:, None] * noise

    @staticmethod
    def kl(mu_q: Tensor, logvar_q: Tensor, mu_p: Tensor, logvar_p: Tensor) -> Tensor:
        """Analytic KL(q || p) per agent: (B,)."""
        kl = 0.5 * (logvar_p - logvar_q + (logvar_q.exp() + (mu_q - mu_p) ** 2) / logvar_p.exp() - 1.0)
        return kl.sum(-1)


class BidirectionalDecoder(nn.Module):
    """Forward GRU from the agent state and backward GRU from each goal, joined per step.

    The forward rollout does not depend on the sample, so it runs once per agent; only the
    backward rollout runs per sample. With ``backward=False`` (TraP) the forward rollout is
    instead conditioned on the goal and runs per sample.

    h: (B, H), goal: (B, K, 2) residual -> (B, K, T, 2) residual way-points.

    ``cond_dim`` (default H) is the width of the state the backward rollout starts from and
    ``out_params`` (default 2) the width of each step's output; the GMM variant widens both (its
    backward rollout also sees the mixture component, and each step emits a velocity Gaussian)
    and reuses the two rollouts. The forward rollout always starts from the agent state h.
    ``backward_hidden`` (default H) is the backward GRU's width: it runs once per sample, so it
    sets the cost of many-sample prediction.
    """

    def __init__(self, hidden: int, input_size: int, output_dim: int, horizon: int, backward: bool = True,
                 cond_dim: int | None = None, out_params: int | None = None, backward_hidden: int | None = None):
        super().__init__()
        self.horizon, self.backward = horizon, backward
        cond_dim = cond_dim or hidden
        out_params = out_params or output_dim
        bwd_hidden = backward_hidden or hidden
        self.fwd_init = nn.Linear(hidden, hidden)
        self.fwd_input = nn.Linear(hidden, input_size)
        self.fwd_cell = nn.GRUCell(input_size, hidden)
        if backward:
            self.bwd_init = nn.Linear(cond_dim, bwd_hidden)
            self.bwd_input = nn.Linear(output_dim, input_size)
            self.bwd_cell = nn.GRUCell(input_size, bwd_hidden)
            self.out_bwd = nn.Linear(bwd_hidden, out_params)
            self.out_fwd = nn.Linear(hidden, out_params, bias=False)
        else:
            self.goal_input = nn.Linear(output_dim, input_size)
            self.out_fwd = nn.Linear(hidden, out_params)

    def roll_forward(self, h: Tensor) -> Tensor:
        """Forward rollout from the agent state h (R, H): hidden states (R, T, H) for steps 1..T."""
        fh = F.relu(self.fwd_init(h))
        states = []
        for _ in range(self.horizon):
            fh = self.fwd_cell(F.relu(self.fwd_input(fh)), fh)
            states.append(fh)
        return torch.stack(states, 1)

    def roll_backward(self, cond: Tensor, first: Tensor, emit) -> list[Tensor]:
        """Backward rollout from ``cond`` (R, C) with first input ``first`` (R, 2), steps T..1.

        ``emit(t, state) -> (output, feedback)`` turns the state at step t into that step's output
        and the 2-d value fed to the next (earlier) step. Returns the outputs in time order 1..T.
        """
        bh = F.relu(self.bwd_init(cond))
        inp = F.relu(self.bwd_input(first))
        outs = []
        for t in range(self.horizon - 1, -1, -1):
            bh = self.bwd_cell(inp, bh)
            out, feedback = emit(t, bh)
            outs.append(out)
            inp = F.relu(self.bwd_input(feedback))
        return outs[::-1]

    def forward(self, h: Tensor, goal: Tensor) -> Tensor:
        """h (B, H), goal (B, K, 2) residual -> way-points (B, K, T, 2) residual."""
        b, k, d = goal.shape
        if not self.backward:
            return self._forward_only(h, goal)
        # Way-point = W_b [backward h] + W_f [forward h]; the forward part is per agent: (B, T, 2).
        fwd_out = self.out_fwd(self.roll_forward(h))
        cond = h[:, None].expand(b, k, -1).reshape(b * k, -1)

        def emit(t: int, bh: Tensor) -> tuple[Tensor, Tensor]:
            out = self.out_bwd(bh).view(b, k, d) + fwd_out[:, None, t]
            return out, out.reshape(b * k, d)

        return torch.stack(self.roll_backward(cond, goal.reshape(b * k, d), emit), dim=2)  # (B, K, T, 2)

    def _forward_only(self, h: Tensor, goal: Tensor) -> Tensor:
        b, k, d = goal.shape
        fh = F.relu(self.fwd_init(h))[:, None].expand(b, k, -1).reshape(b * k, -1)
        g = self.goal_input(goal.reshape(b * k, d))
        outs = []
        for _ in range(self.horizon):
            fh = self.fwd_cell(F.relu(self.fwd_input(fh) + g), fh)
            outs.append(self.out_fwd(fh).view(b, k, d))
        return torch.stack(outs, dim=2)
