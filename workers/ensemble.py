"""The robot policy's ensemble: E MLPs in stacked weights, and one bootstrap buffer per member.

`BatchedMLP` keeps the weights of all E members in tensors of shape (E, in, out), so one
`torch.baddbmm` runs a layer of every member at once (rules.md#cost-model: fold the members into
batched matrix products). Because Adam is elementwise, one optimizer over the stacked
parameters is exactly E independent optimizers.

`BootstrapDataset` is the human dataset (expert demonstrations + online interventions) with
one bootstrap buffer per member, stored as index lists into one shared sample store: each
new sample enters member e's list with a multiplicity drawn per member (online bootstrap):
  - "poisson":   k ~ Poisson(1), the online approximation of resampling with replacement
                 (Oza & Russell); about 63% of the samples reach a given member, some twice.
  - "bernoulli": k ~ Bernoulli(0.5), a per-sample member mask (each member sees half).
  - "none":      every member sees every sample; members differ by init and batch order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

BootstrapScheme = Literal["poisson", "bernoulli", "none"]
BOOTSTRAP_SCHEMES: tuple[str, ...] = ("poisson", "bernoulli", "none")


class BatchedMLP(nn.Module):
    """E independent MLPs `sizes[0] -> ... -> sizes[-1]` with ReLU between layers.

    Weights `weight_l` have shape (E, in, out) and biases `bias_l` (E, 1, out), so member e's
    layer l is the torch.nn.Linear with `weight = weight_l[e].T`, `bias = bias_l[e, 0]`.
    The layers can run in bfloat16 (`compute_dtype`), as torch.autocast would run them:
    weights and inputs cast on the fly, float32 accumulation inside the matmul, parameters,
    gradients and optimizer state in float32, the output returned as float32. (Keeping only
    the last layer in float32 cost more than the rest of the network: its 3-column matmuls
    and the casts of the last hidden layer are slow paths on the CPU.) Initialisation matches torch.nn.Linear's default,
    U(-1/sqrt(in), 1/sqrt(in)) for weights and biases, drawn from `generator`.
    """

    def __init__(self, members: int, sizes: Sequence[int], generator: torch.Generator,
                 compute_dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        if members < 1:
            raise ValueError(f"members must be >= 1, got {members}")
        if len(sizes) < 2 or any(int(s) < 1 for s in sizes):
            raise ValueError(f"sizes must list >= 2 positive layer widths, got {list(sizes)}")
        self.members = int(members)
        self.sizes = [int(s) for s in sizes]
        self.compute_dtype = compute_dtype
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            w = (torch.rand(members, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            b = (torch.rand(members, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w.contiguous()))
            self.biases.append(nn.Parameter(b.contiguous()))

    @property
    def n_layers(self) -> int:
        return len(self.weights)

    def forward(self, x: torch.Tensor, members: slice | None = None) -> torch.Tensor:
        """x: (B, in) fed to every member, or (E', B, in) one batch per member -> (E', B, out).

        `members` runs only that contiguous slice of the members (E' of them; all by
        default), through views of the stacked weights.
        """
        weights, biases = list(self.weights), list(self.biases)
        count = self.members
        if members is not None:
            weights = [w[members] for w in weights]
            biases = [b[members] for b in biases]
            count = weights[0].shape[0]
        if x.dim() == 2:
            # A stride-0 expand: the shared input is not copied E times.
            x = x.unsqueeze(0).expand(count, -1, -1)
        if x.dim() != 3 or x.shape[0] != count or x.shape[2] != self.sizes[0]:
            raise ValueError(f"BatchedMLP input must be (B, {self.sizes[0]}) or "
                             f"({count}, B, {self.sizes[0]}), got {tuple(x.shape)}")
        dtype = self.compute_dtype
        h = x.to(dtype)
        last = self.n_layers - 1
        for layer, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = torch.baddbmm(b.to(dtype), h, w.to(dtype))
            if layer < last:
                h = torch.relu_(h)  # in place: baddbmm's backward does not need its output
        return h.float()


class BootstrapDataset:
    """Growable store of (obs (D,), act (A,)) pairs with one bootstrap index list per member.

    Storage starts at `capacity` rows and doubles when full (amortised O(1) appends, no
    per-sample Python work). `sample(batch)` draws, independently per member and with
    replacement, `batch` entries of that member's list and returns (E, batch, D) and
    (E, batch, A) tensors ready for `BatchedMLP`.
    """

    def __init__(self, members: int, obs_dim: int, act_dim: int, scheme: BootstrapScheme,
                 generator: torch.Generator, device: torch.device, capacity: int = 65536) -> None:
        if scheme not in BOOTSTRAP_SCHEMES:
            raise ValueError(f"bootstrap scheme {scheme!r} is not one of {BOOTSTRAP_SCHEMES}")
        self.members, self.obs_dim, self.act_dim = int(members), int(obs_dim), int(act_dim)
        self.scheme = scheme
        self.generator = generator
        self.device = device
        capacity = max(int(capacity), 1)
        self.obs = torch.empty(capacity, obs_dim, device=device)
        self.act = torch.empty(capacity, act_dim, device=device)
        self.size = 0
        # member_index[e, :member_count[e]] lists the rows member e trains on (with repeats).
        self.member_index = torch.empty(members, capacity, dtype=torch.long, device=device)
        self.member_count = torch.zeros(members, dtype=torch.long, device=device)

    def __len__(self) -> int:
        return self.size

    @staticmethod
    def _grown(t: torch.Tensor, rows: int, dim: int = 0) -> torch.Tensor:
        if t.shape[dim] >= rows:
            return t
        new_rows = max(rows, 2 * t.shape[dim])
        shape = list(t.shape)
        shape[dim] = new_rows
        out = torch.empty(shape, dtype=t.dtype, device=t.device)
        out.narrow(dim, 0, t.shape[dim]).copy_(t)
        return out

    def add(self, obs: torch.Tensor, act: torch.Tensor) -> None:
        """Append k pairs: obs (k, D), act (k, A) float32 tensors on this dataset's device."""
        k = obs.shape[0]
        if k == 0:
            return
        start, stop = self.size, self.size + k
        self.obs = self._grown(self.obs, stop)
        self.act = self._grown(self.act, stop)
        self.obs[start:stop] = obs
        self.act[start:stop] = act
        self.size = stop
        if self.scheme == "none":
            return  # sample() draws uniformly from all rows
        rates = torch.ones(self.members, k, device=self.device)
        if self.scheme == "poisson":
            multiplicity = torch.poisson(rates, generator=self.generator).long()
        else:
            multiplicity = torch.bernoulli(rates * 0.5, generator=self.generator).long()
        counts = multiplicity.sum(dim=1)  # (E,) new entries per member
        self.member_index = self._grown(self.member_index,
                                        int((self.member_count + counts).max()), dim=1)
        # All members' new entries in one flat list, member by member, then one scatter.
        rows = torch.arange(start, stop, device=self.device).repeat(self.members)
        new_rows = torch.repeat_interleave(rows, multiplicity.reshape(-1))
        member = torch.repeat_interleave(torch.arange(self.members, device=self.device),
                                         counts)
        first_of_member = torch.cumsum(counts, dim=0) - counts
        slot = (torch.arange(new_rows.shape[0], device=self.device) - first_of_member[member]
                + self.member_count[member])
        self.member_index[member, slot] = new_rows
        self.member_count += counts

    def sample(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(obs (E, batch, D), act (E, batch, A)): each member's batch from its own list."""
        if self.size == 0:
            raise RuntimeError("BootstrapDataset.sample: the dataset is empty")
        u = torch.rand(self.members, batch, generator=self.generator, device=self.device,
                       dtype=torch.float64)
        if self.scheme == "none":
            rows = (u * self.size).long().clamp_(max=self.size - 1)
        else:
            count = self.member_count.unsqueeze(1)
            # A member whose bootstrap list is still empty samples all rows instead.
            has_own = count > 0
            limit = torch.where(has_own, count, torch.full_like(count, self.size))
            pos = torch.minimum((u * limit).long(), limit - 1)
            own = self.member_index.gather(1, torch.where(has_own, pos, 0))
            rows = torch.where(has_own, own, pos)
        return self.obs[rows], self.act[rows]

    def state_dict(self) -> dict:
        n = self.size
        width = int(self.member_count.max()) if self.members else 0
        index = self.member_index[:, :width].clone()
        # Past each member's count the storage is uninitialised: blank it so that equal
        # learners give equal checkpoints.
        unused = torch.arange(width, device=index.device) >= self.member_count.unsqueeze(1)
        index[unused] = -1
        return {"obs": self.obs[:n].clone(), "act": self.act[:n].clone(),
                "member_index": index,
                "member_count": self.member_count.clone(), "scheme": self.scheme}

    def load_state_dict(self, state: dict) -> None:
        if state["scheme"] != self.scheme:
            raise ValueError(f"checkpoint bootstrap scheme {state['scheme']!r} != "
                             f"configured {self.scheme!r}")
        obs, act = state["obs"].to(self.device), state["act"].to(self.device)
        if obs.shape[1:] != (self.obs_dim,) or act.shape[1:] != (self.act_dim,):
            raise ValueError(f"checkpoint human data has obs {tuple(obs.shape)} / act "
                             f"{tuple(act.shape)}, expected (k, {self.obs_dim}) / "
                             f"(k, {self.act_dim})")
        self.size = obs.shape[0]
        self.obs = self._grown(torch.empty(0, self.obs_dim, device=self.device),
                               max(self.size, 1))
        self.act = self._grown(torch.empty(0, self.act_dim, device=self.device),
                               max(self.size, 1))
        self.obs[:self.size] = obs
        self.act[:self.size] = act
        index = state["member_index"].to(self.device)
        self.member_index = torch.empty(self.members, max(index.shape[1], 1),
                                        dtype=torch.long, device=self.device)
        self.member_index[:, :index.shape[1]] = index
        self.member_count = state["member_count"].to(self.device).clone()
