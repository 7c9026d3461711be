"""The robot policy's ensemble: E MLPs in stacked weights.

`BatchedMLP` keeps the weights of all E members in tensors of shape (E, in, out), so one
`torch.baddbmm` runs a layer of every member at once (rules.md#cost-model: fold the members into
batched matrix products). Because Adam is elementwise, one optimizer over the stacked
parameters is exactly E independent optimizers.

The human dataset these members train on, with one bootstrap list per member, is
`workers.pack_stores.PackedBootstrap`; each new sample enters member e's list with a
multiplicity drawn per member (online bootstrap):
  - "poisson":   k ~ Poisson(1), the online approximation of resampling with replacement
                 (Oza & Russell); about 63% of the samples reach a given member, some twice.
  - "bernoulli": k ~ Bernoulli(0.5), a per-sample member mask (each member sees half).
  - "none":      every member sees every sample; members differ by init and batch order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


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
