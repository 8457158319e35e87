"""Building blocks shared by every BiTraP variant (../shared/PROTOCOLS.md "BiTraP-NP").

Shapes: B agents, K samples per agent, T_obs observed and T future steps, H hidden width.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from bitrap.config import ModelConfig
from bitrap.data.batch import TrajBatch
from bitrap.data.features import POSITION_SCALE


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


def mlp_shared_input(net: nn.Sequential, shared: Tensor, per_sample: Tensor) -> Tensor:
    """``net`` applied to [shared, per_sample] for every sample: (B, A), (B, K, Z) -> (B, K, out).

    Same result as ``net(torch.cat([shared[:, None].expand(-1, K, -1), per_sample], -1))``, but
    the first layer's product with ``shared`` runs once per agent instead of once per sample
    (the weight is split by columns: W [s, z] = W_s s + W_z z).
    """
    first = net[0]
    w_shared, w_sample = first.weight.split([shared.shape[-1], per_sample.shape[-1]], dim=1)
    return net[1:](F.linear(shared, w_shared, first.bias)[:, None] + F.linear(per_sample, w_sample))


# Sampling noise is drawn eagerly even inside torch.compile'd callers (bitrap.device.Compiled): the
# compiled draw would come from another generator (different samples) and cannot take a symbolic K.
@torch.compiler.disable
def normal_noise(*size: int, generator: torch.Generator | None = None) -> Tensor:
    """Standard normal draws of ``size`` on the CPU from ``generator``."""
    return torch.randn(*size, generator=generator)


@torch.compiler.disable
def uniform_noise(*size: int, generator: torch.Generator | None = None) -> Tensor:
    """Uniform [0, 1) draws of ``size`` on the CPU from ``generator``."""
    return torch.rand(*size, generator=generator)


class Encoder(nn.Module):
    """Observed features -> agent state: Linear + ReLU, then a GRU over the valid steps, then
    dropout on the state (training only; p = 0 leaves it out).

    x: (B, T_obs, D) left-padded, obs_len: (B,) -> h: (B, H)
    """

    def __init__(self, input_dim: int, hidden: int, dropout: float = 0.0):
        super().__init__()
        self.embed = nn.Linear(input_dim, hidden)
        self.gru = nn.GRU(hidden, hidden, batch_first=True)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, obs_len: Tensor) -> Tensor:
        """x (B, T_obs, D) left-padded, obs_len (B,) -> h (B, H)."""
        return self.dropout(final_state(self.gru, F.relu(self.embed(x)), obs_len)[0])


def final_state(rnn: nn.RNNBase, e: Tensor, obs_len: Tensor) -> Tensor | tuple[Tensor, Tensor]:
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

    y: (B, T, D), start: (B, S) -> (B, 2 * future_hidden). ``init_both``: the start state seeds both
    directions (ours); False: the forward one only, the backward one starts at zero (the official code).
    """

    def __init__(self, output_dim: int, start_dim: int, future_hidden: int, dropout: float,
                 init_both: bool = True):
        super().__init__()
        self.init = nn.Linear(start_dim, future_hidden)
        self.gru = nn.GRU(output_dim, future_hidden, batch_first=True, bidirectional=True)
        self.dropout = nn.Dropout(dropout)
        self.init_both = init_both

    def forward(self, y: Tensor, start: Tensor) -> Tensor:
        """y (B, T, D) future, start (B, S) -> code (B, 2 * future_hidden)."""
        h0 = self.init(start)
        h0 = torch.stack([h0, h0 if self.init_both else torch.zeros_like(h0)])  # (2, B, F)
        _, hn = self.gru(y, h0)  # hn: (2, B, F)
        return self.dropout(torch.cat([hn[0], hn[1]], dim=-1))


def future_encoder(cfg: ModelConfig, hidden: int) -> FutureEncoder:
    """The recognition net's future encoder for ``cfg`` (a ModelConfig): model.recognition_init picks
    what it starts from (see :func:`recognition_inputs`)."""
    official = cfg.recognition_init == "state"
    return FutureEncoder(cfg.output_dim, cfg.input_dim if official else hidden, cfg.future_hidden, cfg.dropout,
                         init_both=not official)


def recognition_inputs(cfg: ModelConfig, batch: TrajBatch, y: Tensor, h: Tensor,
                       unit: float = 1.0) -> tuple[Tensor, Tensor]:
    """What the recognition net reads: the true future and the state it starts from.

    y (B, T, D) the future relative to the last observed position in model units (world / ``unit``),
    h (B, H) the encoder state. model.recognition_frame "relative": y / POSITION_SCALE; "scene": the
    future in the batch's scene frame (``batch.scene_pos`` + y), as the official code feeds its targets.
    model.recognition_init "hidden": h; "state": the last normalised input step ``batch.x[:, -1]``.
    """
    if cfg.recognition_frame == "scene":
        fut = y + scene_position(batch, "model.recognition_frame")[:, None].to(y.dtype) / unit
    else:
        fut = y / POSITION_SCALE
    start = batch.x[:, -1].to(h.dtype) if cfg.recognition_init == "state" else h
    return fut, start


def scene_position(batch: TrajBatch, option: str) -> Tensor:
    """``batch.scene_pos`` (B, 2), or a ValueError naming ``option`` when the batch has none."""
    if batch.scene_pos is None:
        raise ValueError(f"{option}=scene needs batches with a scene position (TrajBatch.scene_pos), which "
                         "only the eth_ucy loader provides")
    return batch.scene_pos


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
    sets the cost of many-sample prediction. ``backward_input`` (default ``input_size``) is the
    width of its input, the embedding of the 2-d value fed back at each step.
    ``goal_skip`` adds a learned per-step multiple of the goal to each way-point (initially the
    straight line to it, ``(t + 1) / T``), so that a narrow backward GRU only has to learn the
    deviation from that line; off in the paper's model.
    ``backward_context`` adds, at every backward step t, a linear map of the forward state of step t
    to the backward GRU's input (the map runs once per agent, the sum once per sample), so a narrow
    backward GRU is fed the wide agent context along the rollout, not only through its first state;
    off in the paper's model.
    ``backward_cond`` (GMM) adds a linear map of the conditioning state ([h, one-hot z]) to the
    backward GRU's input at every step (``cond_context``, once per component), as the official GMM
    feeds [h, z] to that input at every step.
    ``forward_cond`` (GMM: the number of components) lets :meth:`roll_forward` start from the
    agent state and a one-hot component, as the official GMM's forward decoder starts from [h, z];
    the forward rollout then runs once per component rather than once per agent.
    ``separate_goal_input`` (GMM) embeds the first backward input, the goal, with a layer of its own
    and the fed-back velocities with ``bwd_input``, as the official GMM maps the two differently
    (goal: a linear map, velocity: as it is); by default one layer embeds both, which suits the NP,
    whose fed-back values are positions like the goal.
    """

    def __init__(self, hidden: int, input_size: int, output_dim: int, horizon: int, backward: bool = True,
                 cond_dim: int | None = None, out_params: int | None = None, backward_hidden: int | None = None,
                 backward_input: int | None = None, goal_skip: bool = False, backward_context: bool = False,
                 backward_cond: bool = False, forward_cond: int = 0, separate_goal_input: bool = False):
        super().__init__()
        self.horizon, self.backward = horizon, backward
        cond_dim = cond_dim or hidden
        out_params = out_params or output_dim
        bwd_hidden = backward_hidden or hidden
        bwd_input = backward_input or input_size
        self.fwd_init = nn.Linear(hidden, hidden)
        self.fwd_cond = nn.Linear(forward_cond, hidden, bias=False) if forward_cond else None
        self.fwd_input = nn.Linear(hidden, input_size)
        self.fwd_cell = nn.GRUCell(input_size, hidden)
        if backward:
            self.bwd_init = nn.Linear(cond_dim, bwd_hidden)
            self.bwd_input = nn.Linear(output_dim, bwd_input)
            self.bwd_cell = nn.GRUCell(bwd_input, bwd_hidden)
            self.out_bwd = nn.Linear(bwd_hidden, out_params)
            self.out_fwd = nn.Linear(hidden, out_params, bias=False)
            self.goal_skip = None  # (T, D) when on: way-point t gets goal_skip[t] * goal
            self.bwd_context = nn.Linear(hidden, bwd_input, bias=False) if backward_context else None
            self.bwd_cond = nn.Linear(cond_dim, bwd_input, bias=False) if backward_cond else None
            self.bwd_goal_input = nn.Linear(output_dim, bwd_input) if separate_goal_input else None
            if goal_skip:
                line = torch.arange(1, horizon + 1, dtype=torch.float32) / horizon
                self.goal_skip = nn.Parameter(line[:, None].repeat(1, output_dim))
        else:
            self.goal_input = nn.Linear(output_dim, input_size)
            self.out_fwd = nn.Linear(hidden, out_params)

    def roll_forward(self, h: Tensor, cond: Tensor | None = None) -> Tensor:
        """Forward rollout from the agent state h (R, H): hidden states (R, T, H) for steps 1..T.

        ``cond`` (R, forward_cond), e.g. the GMM's one-hot component, also sets the first state.
        """
        pre = self.fwd_init(h)
        if cond is not None:
            pre = pre + self.fwd_cond(cond)
        fh = F.relu(pre)
        states = []
        for _ in range(self.horizon):
            fh = self.fwd_cell(F.relu(self.fwd_input(fh)), fh)
            states.append(fh)
        return torch.stack(states, 1)

    def backward_init(self, cond: Tensor) -> Tensor:
        """Initial backward state from the conditioning state: (..., C) -> (..., H_bwd).

        Computed once per distinct ``cond`` (per agent, or per agent and mixture component) and
        then repeated over samples, rather than once per sample row.
        """
        return F.relu(self.bwd_init(cond))

    def cond_context(self, cond: Tensor) -> Tensor | None:
        """The per-step backward input term from the conditioning state: (..., C) -> (..., I_bwd),
        or None when ``backward_cond`` is off."""
        return None if self.bwd_cond is None else self.bwd_cond(cond)

    def roll_backward(self, init: Tensor, first: Tensor, emit, context: Tensor | None = None) -> list[Tensor]:
        """Backward rollout from the initial state ``init`` (R, H_bwd) (see :meth:`backward_init`)
        with first input ``first`` (R, 2), steps T..1.

        ``emit(t, state) -> (output, feedback)`` turns the state at step t into that step's output
        and the 2-d value fed to the next (earlier) step. ``context`` (B, T, I_bwd), with R = B x K
        rows ordered agent-major, is added to every row's input at step t (K = 1: one context row per
        rollout row). Returns the outputs in time order 1..T.
        """
        def step_input(value: Tensor, t: int) -> Tensor:
            first_step = t == self.horizon - 1
            e = (self.bwd_goal_input if first_step and self.bwd_goal_input is not None else self.bwd_input)(value)
            if context is not None:
                # flatten, not view(e.shape): an ONNX trace would freeze e.shape into the graph
                e = (e.view(context.shape[0], -1, e.shape[-1]) + context[:, None, t]).flatten(0, 1)
            return F.relu(e)

        bh, value, outs = init, first, []
        for t in range(self.horizon - 1, -1, -1):
            bh = self.bwd_cell(step_input(value, t), bh)
            out, value = emit(t, bh)
            outs.append(out)
        return outs[::-1]

    def forward(self, h: Tensor, goal: Tensor) -> Tensor:
        """h (B, H), goal (B, K, 2) residual -> way-points (B, K, T, 2) residual."""
        b, k, d = goal.shape
        if not self.backward:
            return self._forward_only(h, goal)
        # Way-point = W_b [backward h] + W_f [forward h] (+ skip * goal); W_f [forward h] is per agent.
        fwd_states = self.roll_forward(h)  # (B, T, H)
        fwd_out = self.out_fwd(fwd_states)[:, None]  # (B, 1, T, 2)
        context = self.bwd_context(fwd_states) if self.bwd_context is not None else None  # (B, T, I_bwd)
        if self.goal_skip is not None:
            fwd_out = fwd_out + self.goal_skip.to(goal.dtype) * goal[:, :, None]  # (B, K, T, 2)
        init = self.backward_init(h)[:, None].expand(b, k, -1).reshape(b * k, -1)

        def emit(t: int, bh: Tensor) -> tuple[Tensor, Tensor]:
            out = self.out_bwd(bh).view(b, k, d) + fwd_out[:, :, t]
            return out, out.reshape(b * k, d)

        return torch.stack(self.roll_backward(init, goal.reshape(b * k, d), emit, context), dim=2)  # (B, K, T, 2)

    def _forward_only(self, h: Tensor, goal: Tensor) -> Tensor:
        b, k, d = goal.shape
        fh = F.relu(self.fwd_init(h))[:, None].expand(b, k, -1).reshape(b * k, -1)
        g = self.goal_input(goal.reshape(b * k, d))
        outs = []
        for _ in range(self.horizon):
            fh = self.fwd_cell(F.relu(self.fwd_input(fh) + g), fh)
            outs.append(self.out_fwd(fh).view(b, k, d))
        return torch.stack(outs, dim=2)
