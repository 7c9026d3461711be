"""Twin-Q critics of (state, action) probabilities.

The safety critic is Recovery RL's Q-risk: Q(s, a) estimates the discounted probability of a
future constraint violation, trained on
    y = c + (1 - terminal) * gamma_risk * max(Q1', Q2')(s', pi(s'))
with target networks Q' tracking the online ones by Polyak averaging. The goal critic of
Fleet-ThriftyDAgger is the same network on the success signal with discount gamma_goal and
the pessimistic min over the twins. Both live in one `TwinQCritics` bank: the 2K Q networks
of K critics are one 2K-member `BatchedMLP` with a sigmoid output, so one step trains every
twin of every critic with one batched forward and backward.

Their transitions live in `workers.pack_stores.PackedReplay`: (s, a, s', violation, done,
success) transitions, plus two smaller stores with the violating and the successful
transitions again, from which a fixed fraction of every batch is drawn (Recovery RL's
`pos_fraction`: rare events would otherwise almost never reach a batch).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Literal, NamedTuple

import torch

from workers.ensemble import BatchedMLP

Combine = Literal["max", "min"]


class CriticHead(NamedTuple):
    """One twin-Q critic of a `TwinQCritics` bank: its discount and how its twins merge
    ("max": pessimistic risk, "min": pessimistic success)."""

    name: str
    gamma: float
    combine: Combine


class TwinQCritics:
    """K twin-Q critics (2K Q networks `in_dim -> hidden -> hidden -> 1`, ReLU, sigmoid
    output) with Polyak-averaged targets, all in one 2K-member `BatchedMLP`.

    Critic k owns members 2k and 2k+1. A step trains every critic at once on its own batch:
    one batched forward and backward instead of one per critic. One Adam over the stacked
    weights is exactly one Adam per critic (Adam is elementwise), so the bank computes what
    K separate critics with the same weights would. Inputs are float32 tensors: the
    learner's normalised state concatenated with the action scaled to [-1, 1].
    """

    def __init__(self, heads: Sequence[CriticHead], in_dim: int, hidden: int, lr: float,
                 polyak: float, generator: torch.Generator, device: torch.device,
                 compute_dtype: torch.dtype = torch.float32, fused_adam: bool = True) -> None:
        if not heads:
            raise ValueError("TwinQCritics needs at least one head")
        for head in heads:
            if head.combine not in ("max", "min"):
                raise ValueError(f"head {head.name!r}: combine must be 'max' or 'min', got "
                                 f"{head.combine!r}")
        self.heads = list(heads)
        self.index = {head.name: k for k, head in enumerate(self.heads)}
        self.polyak = float(polyak)
        k = len(self.heads)
        self.online = BatchedMLP(2 * k, [in_dim, hidden, hidden, 1], generator,
                                 compute_dtype).to(device)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=lr,
                                          **adam_kernel_options(device, fused_adam))
        self._gamma = torch.tensor([h.gamma for h in self.heads], device=device)[:, None]
        self._use_max = torch.tensor([h.combine == "max" for h in self.heads],
                                     device=device)[:, None]

    def __len__(self) -> int:
        return len(self.heads)

    def _members(self, name: str) -> slice:
        k = self.index[name]
        return slice(2 * k, 2 * k + 2)

    def twins(self, x: torch.Tensor, name: str) -> torch.Tensor:
        """(2, B) probabilities of critic `name`'s online twins at x (B, in_dim)."""
        return torch.sigmoid(self.online(x, self._members(name)).squeeze(-1))

    def value(self, x: torch.Tensor, name: str) -> torch.Tensor:
        """(B,) merged online value of critic `name` at x (B, in_dim), in [0, 1]."""
        q = self.twins(x, name)
        return q.amax(dim=0) if self.heads[self.index[name]].combine == "max" else q.amin(dim=0)

    def _merge(self, q: torch.Tensor) -> torch.Tensor:
        """(2K, B) member values -> (K, B), each critic's twins merged its own way."""
        pairs = q.view(len(self.heads), 2, -1)
        return torch.where(self._use_max, pairs.amax(dim=1), pairs.amin(dim=1))

    def step(self, x: torch.Tensor, signal: torch.Tensor, next_x: torch.Tensor,
             bootstrap_mask: torch.Tensor) -> torch.Tensor:
        """One gradient step of every critic k on y_k = signal_k + bootstrap_mask_k * gamma_k *
        merged Q'_k(next_x_k): both twins of critic k regress on y_k (MSE).

        x, next_x: (K, B, in_dim), critic k's batch in row k; signal, bootstrap_mask: (K, B)
        in {0, 1}. Returns the detached loss summed over the 2K networks.
        """
        k, b = signal.shape
        with torch.no_grad():
            next_q = torch.sigmoid(self.target(_per_twin(next_x)).squeeze(-1))
            y = signal + bootstrap_mask * self._gamma * self._merge(next_q)
        q = torch.sigmoid(self.online(_per_twin(x)).squeeze(-1)).view(k, 2, b)
        loss = (q - y[:, None, :]).square().mean(dim=2).sum()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(list(self.target.parameters()),
                                 list(self.online.parameters()), self.polyak)
        return loss.detach()

    def state_dict(self) -> dict:
        return {"heads": [h.name for h in self.heads], "online": self.online.state_dict(),
                "target": self.target.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        names = [h.name for h in self.heads]
        if state["heads"] != names:
            raise ValueError(f"checkpoint critics {state['heads']} != this bank's {names}")
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])


def _per_twin(x: torch.Tensor) -> torch.Tensor:
    """(K, B, in) one batch per critic -> (2K, B, in), each batch fed to both twins."""
    k, b, d = x.shape
    return x.unsqueeze(1).expand(k, 2, b, d).reshape(2 * k, b, d)


def adam_kernel_options(device: torch.device, fused: bool) -> dict:
    """Adam's fused kernel (one pass over every stacked tensor) where this torch has it."""
    if fused and device.type in ("cpu", "cuda"):
        return {"fused": True}
    return {"foreach": True}
