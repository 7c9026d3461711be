"""Twin-Q critics of (state, action) probabilities and their transition replay.

The safety critic is Recovery RL's Q-risk: Q(s, a) estimates the discounted probability of a
future constraint violation, trained on
    y = c + (1 - terminal) * gamma_risk * max(Q1', Q2')(s', pi(s'))
with target networks Q' tracking the online ones by Polyak averaging. The goal critic of
Fleet-ThriftyDAgger is the same network on the success signal with discount gamma_goal and
the pessimistic min over the twins. Both are a `TwinQCritic`: the two Q networks are one
2-member `BatchedMLP` with a sigmoid output, so a critic step is one batched forward and
backward for both twins.

`TransitionReplay` is a ring buffer of preallocated tensors holding (s, a, s', violation,
done, success) rows, plus two smaller rings with copies of the violating and of the
successful transitions, from which a fixed fraction of every batch is drawn (Recovery RL's
`pos_fraction`: rare events would otherwise almost never reach a batch).
"""

from __future__ import annotations

import copy
from typing import Literal

import torch

from workers.ensemble import BatchedMLP

Combine = Literal["max", "min"]
EventName = Literal["violation", "success"]


class TwinQCritic:
    """Two Q networks `in_dim -> hidden -> hidden -> 1` (ReLU, sigmoid output) + targets.

    `combine` says how the twins are merged, both for the value a caller reads and inside
    the bootstrapped target: "max" (pessimistic risk) or "min" (pessimistic success).
    Inputs are (B, in_dim) float32 tensors: the learner's normalised state concatenated with
    the action scaled to [-1, 1].
    """

    def __init__(self, in_dim: int, hidden: int, lr: float, gamma: float, polyak: float,
                 combine: Combine, generator: torch.Generator, device: torch.device,
                 compute_dtype: torch.dtype = torch.float32, fused_adam: bool = True) -> None:
        if combine not in ("max", "min"):
            raise ValueError(f"combine must be 'max' or 'min', got {combine!r}")
        self.gamma, self.polyak, self.combine = float(gamma), float(polyak), combine
        self.online = BatchedMLP(2, [in_dim, hidden, hidden, 1], generator,
                                 compute_dtype).to(device)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=lr,
                                          **adam_kernel_options(device, fused_adam))

    def _merge(self, q: torch.Tensor) -> torch.Tensor:
        return q.amax(dim=0) if self.combine == "max" else q.amin(dim=0)

    def twins(self, x: torch.Tensor) -> torch.Tensor:
        """(2, B) probabilities of both online Q networks at x (B, in_dim)."""
        return torch.sigmoid(self.online(x).squeeze(-1))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """(B,) merged online value at x (B, in_dim), in [0, 1]."""
        return self._merge(self.twins(x))

    def step(self, x: torch.Tensor, signal: torch.Tensor, next_x: torch.Tensor,
             bootstrap_mask: torch.Tensor) -> torch.Tensor:
        """One gradient step on y = signal + bootstrap_mask * gamma * merged Q'(next_x).

        x, next_x: (B, in_dim); signal, bootstrap_mask: (B,) in {0, 1}. Both twins regress on
        the same target (MSE). Returns the detached summed loss of the twins.
        """
        with torch.no_grad():
            next_q = self._merge(torch.sigmoid(self.target(next_x).squeeze(-1)))
            y = signal + bootstrap_mask * self.gamma * next_q
        loss = (self.twins(x) - y).square().mean(dim=1).sum()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            for t, o in zip(self.target.parameters(), self.online.parameters(), strict=True):
                t.lerp_(o, self.polyak)
        return loss.detach()

    def state_dict(self) -> dict:
        return {"online": self.online.state_dict(), "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])


def adam_kernel_options(device: torch.device, fused: bool) -> dict:
    """Adam's fused kernel (one pass over every stacked tensor) where this torch has it."""
    if fused and device.type in ("cpu", "cuda"):
        return {"fused": True}
    return {"foreach": True}


class _Ring:
    """A ring of `capacity` packed float32 rows (width columns), overwritten oldest first."""

    def __init__(self, capacity: int, width: int, device: torch.device) -> None:
        self.data = torch.empty(capacity, width, device=device)
        self.capacity = capacity
        self.size = 0
        self.next = 0  # row the next write starts at

    def add(self, rows: torch.Tensor) -> None:
        k = rows.shape[0]
        if k == 0:
            return
        if k > self.capacity:  # only the newest `capacity` rows survive anyway
            rows, k = rows[-self.capacity:], self.capacity
        where = (self.next + torch.arange(k, device=rows.device)) % self.capacity
        self.data[where] = rows
        self.next = (self.next + k) % self.capacity
        self.size = min(self.size + k, self.capacity)

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        u = torch.rand(n, generator=generator, device=self.data.device, dtype=torch.float64)
        return self.data[(u * self.size).long().clamp_(max=self.size - 1)]

    def state_dict(self) -> dict:
        # Stored in chronological order so that a reload does not depend on `next`.
        order = (self.next - self.size + torch.arange(self.size)) % self.capacity
        return {"rows": self.data[order.to(self.data.device)].clone()}

    def load_state_dict(self, state: dict) -> None:
        rows = state["rows"].to(self.data.device)
        if rows.shape[1] != self.data.shape[1]:
            raise ValueError(f"checkpoint replay rows have width {rows.shape[1]}, expected "
                             f"{self.data.shape[1]}")
        self.size, self.next = 0, 0
        self.add(rows)


class TransitionReplay:
    """Critic transitions in preallocated rings: all, violating only, successful only.

    A row packs [obs (D) | act (A) | next_obs (D) | violation | done | success]; `sample`
    returns views into one gathered (B, 2D + A + 3) tensor.
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, event_capacity: int,
                 device: torch.device) -> None:
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        width = 2 * obs_dim + act_dim + 3
        self.all = _Ring(capacity, width, device)
        self.events = {"violation": _Ring(event_capacity, width, device),
                       "success": _Ring(event_capacity, width, device)}
        self._flag_col = {"violation": width - 3, "success": width - 1}

    def __len__(self) -> int:
        return self.all.size

    def event_count(self, event: EventName) -> int:
        return self.events[event].size

    def add(self, obs: torch.Tensor, act: torch.Tensor, violation: torch.Tensor,
            next_obs: torch.Tensor, done: torch.Tensor, success: torch.Tensor) -> None:
        """k transitions: obs, next_obs (k, D); act (k, A); violation, done, success (k,)."""
        rows = torch.cat([obs, act, next_obs, violation[:, None], done[:, None],
                          success[:, None]], dim=1)
        self.all.add(rows)
        for name, ring in self.events.items():
            flagged = rows[:, self._flag_col[name]] > 0.5
            if bool(flagged.any()):
                ring.add(rows[flagged])

    def sample(self, batch: int, event: EventName, fraction: float,
               generator: torch.Generator) -> dict[str, torch.Tensor]:
        """`round(fraction * batch)` rows from the `event` ring (when it holds any), the rest
        uniformly from all transitions. Returns obs, act, next_obs (B, .) and the flags (B,)."""
        if self.all.size == 0:
            raise RuntimeError("TransitionReplay.sample: no transitions stored")
        ring = self.events[event]
        n_event = round(fraction * batch) if ring.size > 0 else 0
        rows = self.all.sample(batch - n_event, generator)
        if n_event:
            rows = torch.cat([ring.sample(n_event, generator), rows], dim=0)
        d, a = self.obs_dim, self.act_dim
        return {"obs": rows[:, :d], "act": rows[:, d:d + a], "next_obs": rows[:, d + a:2 * d + a],
                "violation": rows[:, -3], "done": rows[:, -2], "success": rows[:, -1]}

    def state_dict(self) -> dict:
        return {"all": self.all.state_dict(),
                "events": {name: ring.state_dict() for name, ring in self.events.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.all.load_state_dict(state["all"])
        for name, ring in self.events.items():
            ring.load_state_dict(state["events"][name])
