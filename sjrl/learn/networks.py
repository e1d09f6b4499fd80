"""Torch modules of SJRL: the agent policy, its critic and the environment (guidance) policy.

``AgentNet`` (docs/architecture.md section 8) runs per agent:

1. a CNN over the ``[7, view, view]`` observation (3x3 convolutions 7->16, 16->32 stride 2,
   32->64 stride 2 by default, ``widths``; then a linear layer to ``feature`` units);
2. skip connection 1: the 5 candidate features are concatenated to the CNN feature and
   mixed by a linear layer;
3. communication: ``comm_rounds`` rounds of multi-head dot-product attention over the agent
   itself and its neighbours (``nbr_index``/``nbr_valid`` from
   :func:`sjrl.learn.obs.neighbours`), residual, layer norm. The agent always attends to
   itself, so no row of the attention is empty and padding entries get weight exactly 0;
4. skip connection 2: the candidate features are concatenated again (``skip=False``, the
   seed paper's ablation, leaves out both skip connections: the network then sees the
   observation and its neighbours only);
5. an MLP head to ``outputs`` logits (5 candidates E, S, W, N, stay; or 4 primitive actions
   FW, CR, CCR, W for the NACS ablation), invalid entries set to ``-inf``. A row whose mask
   has no valid entry (cannot happen for candidates: stay is always valid) is returned
   unmasked rather than as NaN.

Every input may carry leading dimensions before the agents' (``obs [T, N, 7, v, v]``,
``nbr_index [T, N, K]``, ...): the timesteps of a training minibatch, each of whose agents
communicate among themselves only.

``CriticNet`` is the same body with one output per agent. ``GuidanceNet`` is the
environment policy: a 5-layer 3x3 CNN over per-cell features of a whole map giving, per
vertex, a Gaussian (mean, log-variance) over 5 unsquashed edge costs (E, S, W, N, wait),
squashed into ``[1, 10]`` by :func:`squash`.

Every module initialises from torch's global generator only, so ``torch.manual_seed``
fixes the weights.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sjrl.grid import Map
from sjrl.learn.obs import NUM_CANDIDATES, NUM_CHANNELS, AgentInputs

COST_MIN, COST_MAX = 1.0, 10.0
COST_MID = 0.5 * (COST_MIN + COST_MAX)  # 5.5: the cost of an unsquashed 0
COST_HALF = 0.5 * (COST_MAX - COST_MIN)  # 4.5
GUIDANCE_OUTPUTS = 10  # per cell: 5 means, then 5 log-variances (E, S, W, N, wait)
_LOGVAR_MIN, _LOGVAR_MAX = -12.0, 6.0
CONV_WIDTHS = (16, 32, 64)
"""Output channels of the agent CNN's three 3x3 convolutions (strides 1, 2, 2). The
convolutions are most of the inference time; (32, 64, 64), the earlier default, cost 1.7x
as much per timestep (BENCHMARKS.md)."""


def _layer(module: nn.Module, gain: float = math.sqrt(2.0)) -> nn.Module:
    """Orthogonal weights, zero bias (the CleanRL initialisation)."""
    nn.init.orthogonal_(module.weight, gain)
    nn.init.zeros_(module.bias)
    return module


def _conv_out(size: int, stride: int) -> int:
    return (size + 2 - 3) // stride + 1


class Encoder(nn.Module):
    """CNN over ``[channels, view, view]`` to a ``feature``-vector per agent."""

    def __init__(
        self,
        view: int = 11,
        channels: int = NUM_CHANNELS,
        feature: int = 128,
        widths: tuple[int, int, int] = CONV_WIDTHS,
    ):
        super().__init__()
        side = _conv_out(_conv_out(_conv_out(view, 1), 2), 2)
        c1, c2, c3 = widths
        self.net = nn.Sequential(
            _layer(nn.Conv2d(channels, c1, 3, padding=1)),
            nn.ReLU(),
            _layer(nn.Conv2d(c1, c2, 3, stride=2, padding=1)),
            nn.ReLU(),
            _layer(nn.Conv2d(c2, c3, 3, stride=2, padding=1)),
            nn.ReLU(),
            nn.Flatten(),
            _layer(nn.Linear(c3 * side * side, feature)),
            nn.ReLU(),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``[..., channels, view, view]`` -> ``[..., feature]``."""
        return self.net(obs.flatten(0, -4)).unflatten(0, obs.shape[:-3])


class Communication(nn.Module):
    """One round of masked multi-head attention over an agent and its neighbours.

    Dense: every agent's query meets every key of its timestep and the mask keeps itself
    and its valid neighbours. The O(N^2) scores are one BLAS call, several times faster on
    one core than gathering the K neighbours' keys and values per agent for the N (at most
    the few hundred free cells of a training map) and the K (tens in an 11x11 window)
    that occur here.
    """

    def __init__(self, dim: int = 128, heads: int = 4):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.qkv = _layer(nn.Linear(dim, 3 * dim), 1.0)
        self.out = _layer(nn.Linear(dim, dim), 1.0)
        self.norm = nn.LayerNorm(dim)

    def forward(self, h: torch.Tensor, index: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """``h [..., N, D]``, ``index [..., N, K]`` (int64), ``valid [..., N, K]`` (bool) ->
        ``[..., N, D]``; leading dimensions are independent timesteps."""
        n, dim = h.shape[-2:]
        # [..., N, 3D] -> q, k, v each [..., heads, N, D / heads]
        q, k, v = self.qkv(h).unflatten(-1, (3, self.heads, -1)).movedim(-3, 0).transpose(-3, -2)
        me = torch.arange(n, device=h.device).expand(index.shape[:-1]).unsqueeze(-1)
        # Invalid entries point at the agent itself, which always takes part.
        who = torch.where(valid.bool(), index.long(), me)
        allowed = torch.zeros(*h.shape[:-1], n, dtype=torch.bool, device=h.device)
        allowed.scatter_(-1, torch.cat([me, who], dim=-1), True)  # [..., N, N]
        msg = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed.unsqueeze(-3))
        return self.norm(h + self.out(msg.transpose(-3, -2).flatten(-2)))


class AgentBody(nn.Module):
    """CNN, skip connection 1, communication, skip connection 2: ``[..., N, feature + 5]``
    (``[..., N, feature]`` without the skip connections)."""

    def __init__(
        self,
        view: int = 11,
        channels: int = NUM_CHANNELS,
        feature: int = 128,
        comm_rounds: int = 1,
        heads: int = 4,
        widths: tuple[int, int, int] = CONV_WIDTHS,
        skip: bool = True,
    ):
        super().__init__()
        self.skip = skip
        extra = NUM_CANDIDATES if skip else 0
        self.encoder = Encoder(view, channels, feature, tuple(widths))
        self.skip1 = nn.Sequential(_layer(nn.Linear(feature + extra, feature)), nn.ReLU())
        self.comm = nn.ModuleList(Communication(feature, heads) for _ in range(comm_rounds))
        self.out_dim = feature + extra

    def forward(
        self,
        obs: torch.Tensor,
        cand: torch.Tensor,
        nbr_index: torch.Tensor,
        nbr_valid: torch.Tensor,
    ) -> torch.Tensor:
        h = self.encoder(obs)
        h = self.skip1(torch.cat([h, cand], dim=-1) if self.skip else h)
        for layer in self.comm:
            h = layer(h, nbr_index, nbr_valid)
        return torch.cat([h, cand], dim=-1) if self.skip else h


class AgentNet(nn.Module):
    """The agent policy: logits ``[N, outputs]`` over the 5 candidates (or 4 actions).

    ``config`` holds the constructor arguments (for checkpoints).
    """

    def __init__(
        self,
        view: int = 11,
        outputs: int = NUM_CANDIDATES,
        feature: int = 128,
        hidden: int = 128,
        comm_rounds: int = 1,
        heads: int = 4,
        channels: int = NUM_CHANNELS,
        widths: tuple[int, int, int] = CONV_WIDTHS,
        skip: bool = True,
    ):
        super().__init__()
        self.config = dict(
            view=view, outputs=outputs, feature=feature, hidden=hidden,
            comm_rounds=comm_rounds, heads=heads, channels=channels, widths=list(widths),
        )  # fmt: skip
        if not skip:  # absent means on: checkpoints from before the ablation load unchanged
            self.config["skip"] = False
        self.body = AgentBody(view, channels, feature, comm_rounds, heads, widths, skip)
        self.head = nn.Sequential(
            _layer(nn.Linear(self.body.out_dim, hidden)),
            nn.ReLU(),
            _layer(nn.Linear(hidden, outputs), 0.01),  # near-uniform initial policy
        )

    def forward(
        self,
        obs: torch.Tensor,
        cand: torch.Tensor,
        nbr_index: torch.Tensor,
        nbr_valid: torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``obs [N,7,v,v]``, ``cand [N,5]``, ``nbr_index/valid [N,K]``, ``mask [N,outputs]``."""
        logits = self.head(self.body(obs, cand, nbr_index, nbr_valid))
        return masked_logits(logits, mask)


class ActionNet(AgentNet):
    """The NACS-ablation policy: logits over the primitive actions FW, CR, CCR, W.

    Its mask comes from :func:`sjrl.learn.obs.action_mask`; the candidate features still
    feed both skip connections.
    """

    def __init__(self, view: int = 11, outputs: int = 4, **kwargs):
        super().__init__(view=view, outputs=outputs, **kwargs)


class CriticNet(nn.Module):
    """The critic: one value per agent, ``[N]``, from the same body as ``AgentNet``."""

    def __init__(
        self,
        view: int = 11,
        feature: int = 128,
        hidden: int = 128,
        comm_rounds: int = 1,
        heads: int = 4,
        channels: int = NUM_CHANNELS,
        widths: tuple[int, int, int] = CONV_WIDTHS,
        skip: bool = True,
    ):
        super().__init__()
        self.config = dict(
            view=view, feature=feature, hidden=hidden, comm_rounds=comm_rounds,
            heads=heads, channels=channels, widths=list(widths),
        )  # fmt: skip
        if not skip:
            self.config["skip"] = False
        self.body = AgentBody(view, channels, feature, comm_rounds, heads, widths, skip)
        self.head = nn.Sequential(
            _layer(nn.Linear(self.body.out_dim, hidden)),
            nn.ReLU(),
            _layer(nn.Linear(hidden, 1), 1.0),
        )

    def forward(
        self,
        obs: torch.Tensor,
        cand: torch.Tensor,
        nbr_index: torch.Tensor,
        nbr_valid: torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Same inputs as ``AgentNet.forward`` (``mask`` is ignored); returns ``[N]``."""
        return self.head(self.body(obs, cand, nbr_index, nbr_valid)).squeeze(-1)


def masked_logits(logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """``logits`` with ``-inf`` where ``mask`` is False; rows with no True entry unmasked."""
    if mask is None:
        return logits
    mask = mask.bool()
    keep = mask | ~mask.any(dim=-1, keepdim=True)
    return logits.masked_fill(~keep, float("-inf"))


def as_tensors(inputs: AgentInputs, device: torch.device | str | None = None):
    """The numpy ``AgentInputs`` as tensors, in ``AgentNet.forward`` argument order."""
    return (
        torch.as_tensor(inputs.obs, device=device),
        torch.as_tensor(inputs.cand, device=device),
        torch.as_tensor(inputs.nbr_index, dtype=torch.int64, device=device),
        torch.as_tensor(inputs.nbr_valid, dtype=torch.bool, device=device),
        torch.as_tensor(inputs.mask, dtype=torch.bool, device=device),
    )


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# Environment policy --------------------------------------------------------------------


def squash(x: torch.Tensor) -> torch.Tensor:
    """Unsquashed costs to ``[1, 10]``: ``5.5 + 4.5 * (2/pi) * arctan(x)`` (0 -> 5.5)."""
    return COST_MID + COST_HALF * (2.0 / math.pi) * torch.atan(x)


def unsquash(w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`squash` for costs strictly inside ``(1, 10)`` (numpy, float64)."""
    w = np.asarray(w, dtype=np.float64)
    return np.tan((w - COST_MID) / COST_HALF * (math.pi / 2.0))


def valid_edges(map_: Map) -> np.ndarray:
    """``bool [V, 5]``: real edges E, S, W, N (neighbour free) and the wait (always)."""
    return np.concatenate([map_.nbr >= 0, np.ones((map_.num_vertices, 1), dtype=bool)], axis=1)


class GuidanceNet(nn.Module):
    """The environment policy: a Gaussian over unsquashed edge costs per vertex.

    Five 3x3 convolutions (``in_channels -> hidden -> ... -> 10``, ReLU between, padding 1
    so the output covers the whole ``[H, W]`` grid) read per-cell features of a map
    (obstacles, visitation and traversal frequencies; ``in_channels`` of them). At each
    free cell, output channels 0..4 are the means and 5..9 the log-variances of the
    unsquashed costs of the edges E, S, W, N and wait.

    Initialisation: the last layer's mean rows are zero (weights and bias), so every
    initial mean is exactly 0 (cost 5.5, the uniform default); its log-variance rows have
    small weights and the bias ``2 log(init_std)``. An optional per-edge learned offset
    ``offset [V, 5]`` is added to the means; :meth:`from_expert` creates it to start from
    a given guidance graph. A state dict holding ``offset`` loads into a fresh net (the
    parameter is created to match).
    """

    def __init__(
        self,
        in_channels: int,
        hidden: int = 32,
        layers: int = 5,
        init_std: float = 0.5,
        num_vertices: int | None = None,
    ):
        super().__init__()
        if layers < 2:
            raise ValueError(f"GuidanceNet needs at least 2 layers, got {layers}")
        self.config = dict(in_channels=in_channels, hidden=hidden, layers=layers, init_std=init_std)
        widths = [in_channels] + [hidden] * (layers - 1) + [GUIDANCE_OUTPUTS]
        modules: list[nn.Module] = []
        for i in range(layers):
            modules.append(_layer(nn.Conv2d(widths[i], widths[i + 1], 3, padding=1)))
            if i < layers - 1:
                modules.append(nn.ReLU())
        self.net = nn.Sequential(*modules)
        self.register_parameter("offset", None)
        if num_vertices is not None:
            self.offset = nn.Parameter(torch.zeros(num_vertices, 5))
        self.init_bias(init_std)

    def init_bias(self, init_std: float = 0.5) -> None:
        """Reset the last layer: means exactly 0 (cost 5.5), std about ``init_std``."""
        last = self.net[-1]
        with torch.no_grad():
            last.weight[:5].zero_()
            last.bias[:5].zero_()
            last.weight[5:].mul_(0.01 / max(float(last.weight[5:].abs().max()), 1e-12))
            last.bias[5:].fill_(2.0 * math.log(init_std))

    def from_expert(self, w_expert: np.ndarray) -> GuidanceNet:
        """Start from a guidance graph: the initial means reproduce ``w_expert [V, 5]``.

        The mean rows of the last layer are zeroed and the per-edge offset set to
        ``unsquash(w_expert)`` (costs clipped into ``[1.01, 9.99]`` first; invalid, i.e.
        non-finite, edges get 0), so ``mean_costs`` returns ``w_expert`` up to float32
        rounding and that clipping. Returns ``self``.
        """
        w = np.asarray(w_expert, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 5:
            raise ValueError(f"w_expert must have shape [V, 5], got {list(w.shape)}")
        finite = np.isfinite(w)
        x = unsquash(np.clip(np.where(finite, w, COST_MID), COST_MIN + 0.01, COST_MAX - 0.01))
        x = torch.as_tensor(np.where(finite, x, 0.0), dtype=torch.float32)
        last = self.net[-1]
        with torch.no_grad():
            last.weight[:5].zero_()
            last.bias[:5].zero_()
        if self.offset is None or self.offset.shape != x.shape:
            self.offset = nn.Parameter(x.to(last.weight.device))
        else:
            with torch.no_grad():
                self.offset.copy_(x)
        return self

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + "offset"
        if key in state_dict and (
            self.offset is None or self.offset.shape != state_dict[key].shape
        ):
            self.offset = nn.Parameter(torch.zeros_like(state_dict[key]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # Distribution -----------------------------------------------------------------------
    def distribution(self, features, map_: Map) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean [V, 5], std [V, 5])`` of the unsquashed costs, for features ``[C, H, W]``.

        Entries of invalid edges are returned as they come out of the network; use
        :func:`valid_edges` (or :meth:`log_prob`) to mask them.
        """
        x = torch.as_tensor(features, dtype=torch.float32, device=self.net[0].weight.device)
        if x.shape != (self.config["in_channels"], map_.height, map_.width):
            raise ValueError(
                f"features must have shape [{self.config['in_channels']}, {map_.height}, "
                f"{map_.width}] for {map_.name}, got {list(x.shape)}"
            )
        out = self.net(x[None])[0]  # [10, H, W]
        rows = torch.tensor(map_.cells[:, 0], dtype=torch.int64, device=out.device)
        cols = torch.tensor(map_.cells[:, 1], dtype=torch.int64, device=out.device)
        per_vertex = out[:, rows, cols].T  # [V, 10]
        mean = per_vertex[:, :5]
        if self.offset is not None:
            if self.offset.shape[0] != map_.num_vertices:
                raise ValueError(
                    f"GuidanceNet offset is for {self.offset.shape[0]} vertices, "
                    f"{map_.name} has {map_.num_vertices}"
                )
            mean = mean + self.offset
        logvar = per_vertex[:, 5:].clamp(_LOGVAR_MIN, _LOGVAR_MAX)
        return mean, torch.exp(0.5 * logvar)

    def log_prob(self, features, map_: Map, x: torch.Tensor) -> torch.Tensor:
        """Log-density of unsquashed costs ``x [V, 5]``, summed over the valid edges."""
        mean, std = self.distribution(features, map_)
        valid = torch.as_tensor(valid_edges(map_), device=mean.device)
        lp = torch.distributions.Normal(mean, std).log_prob(x.to(mean.device))
        return lp[valid].sum()

    def entropy(self, features, map_: Map) -> torch.Tensor:
        """Entropy of the Gaussian, summed over the valid edges."""
        mean, std = self.distribution(features, map_)
        valid = torch.as_tensor(valid_edges(map_), device=mean.device)
        return torch.distributions.Normal(mean, std).entropy()[valid].sum()

    @staticmethod
    def costs(x: torch.Tensor) -> torch.Tensor:
        """Squash unsquashed costs into ``[1, 10]`` (see :func:`squash`)."""
        return squash(x)

    @staticmethod
    def to_guidance(x: torch.Tensor, map_: Map) -> np.ndarray:
        """Unsquashed ``x [V, 5]`` as a guidance graph: float64 numpy, invalid edges inf."""
        w = squash(x.detach()).cpu().double().numpy()
        w[~valid_edges(map_)] = np.inf
        return w

    def sample(
        self,
        features,
        map_: Map,
        generator: torch.Generator | None = None,
        return_raw: bool = False,
    ):
        """A sampled guidance graph ``[V, 5]`` (numpy float64, invalid edges inf).

        With ``return_raw`` also the unsquashed sample ``x [V, 5]`` (for :meth:`log_prob`).
        """
        with torch.no_grad():
            mean, std = self.distribution(features, map_)
            noise = torch.randn(mean.shape, generator=generator, device=mean.device)
            x = mean + std * noise
        w = self.to_guidance(x, map_)
        return (w, x) if return_raw else w

    def mean_costs(self, features, map_: Map) -> np.ndarray:
        """The guidance graph of the means ``[V, 5]`` (inference; invalid edges inf)."""
        with torch.no_grad():
            mean, _ = self.distribution(features, map_)
        return self.to_guidance(mean, map_)
