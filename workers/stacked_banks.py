"""Stacked banks: the networks of many jobs' members as one tensor, and one Adam over it.

A pack's learner (`workers.pack_learner.PackedLearner`) keeps each network kind of all its
jobs (the actors' members, the critics' online and target twins) as one `StackedMembers`
bank: one (members, parameters per member) tensor whose layers are views, so that a
forward over all jobs is one batched matmul per layer and `StackedAdam` and the Polyak
update are a handful of whole-tensor operations whatever the number of jobs. Every
operation is position-independent (plain multiplies and adds), so a job's rows get the
numbers they would get in a bank of their own.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from workers.device_arrays import ranges, to_device
from workers.ensemble import BatchedMLP


class StackedMembers:
    """The members of several jobs' `BatchedMLP`s (same layer sizes) in one (M, P) tensor:
    row m holds member m's P parameters (every layer's weights, then every layer's biases,
    each flattened), job j's members are the rows offsets[j] .. offsets[j+1] - 1. Layer l's
    weights of all members are a (M, in, out) view of it (`weights`), so a forward over
    all members reads the bank as it is, and one over some jobs gathers their rows once
    (`params`). One tensor, so that Adam and the Polyak update are a handful of whole-tensor
    operations (each one kernel launch on a GPU) whatever the number of layers and jobs."""

    def __init__(self, mlps: Sequence[BatchedMLP], dtype: torch.dtype) -> None:
        self.dtype = dtype
        counts = [m.members for m in mlps]
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        first = mlps[0]
        self.shapes = ([tuple(w.shape[1:]) for w in first.weights]
                       + [tuple(b.shape[1:]) for b in first.biases])
        sizes = [int(np.prod(shape)) for shape in self.shapes]
        self._bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.n_layers = len(first.weights)
        with torch.no_grad():
            self.flat = torch.cat([torch.cat([t.detach().reshape(m.members, -1)
                                              for t in (*m.weights, *m.biases)], dim=1)
                                   for m in mlps]).contiguous()
        self.flat.requires_grad_(True)
        self._rows: dict[tuple, torch.Tensor] = {}

    def split(self, bank: torch.Tensor) -> list[torch.Tensor]:
        """Views of a (M', P) bank (this one's rows or a gather of them): the weights
        (M', in, out) of every layer, then the biases (M', 1, out)."""
        return [bank[:, int(lo):int(hi)].view(bank.shape[0], *shape)
                for lo, hi, shape in zip(self._bounds[:-1], self._bounds[1:], self.shapes,
                                         strict=True)]

    @property
    def weights(self) -> list[torch.Tensor]:
        """Layer l's weights of every member, (M, in, out) views of the bank."""
        return self.split(self.flat)[:self.n_layers]

    @property
    def biases(self) -> list[torch.Tensor]:
        """Layer l's biases of every member, (M, 1, out) views of the bank."""
        return self.split(self.flat)[self.n_layers:]

    def rows(self, jobs: Sequence[int], members: slice | None = None) -> torch.Tensor | None:
        """Device index of the member rows of `jobs` (each job's `members` slice of its own
        members, default all), or None when that is every row in order."""
        jobs_np = np.asarray(jobs, dtype=np.int64).reshape(-1)
        key = (jobs_np.tobytes(), None if members is None else (members.start, members.stop))
        if key not in self._rows:
            first, count = self.offsets[jobs_np], np.diff(self.offsets)[jobs_np]
            if members is not None:  # each job's own slice, clipped as a slice is
                lo = np.minimum(0 if members.start is None else members.start, count)
                hi = np.minimum(count if members.stop is None else members.stop, count)
                first, count = first + lo, np.maximum(hi - lo, 0)
            index = ranges(first, count)
            total = int(self.offsets[-1])
            self._rows[key] = (None if index.size == total and np.array_equal(
                index, np.arange(total)) else to_device(index, self.flat.device))
        return self._rows[key]

    def params(self, rows: torch.Tensor | None = None) -> list[torch.Tensor]:
        """The weights and biases of the members `rows` (all by default): views of the bank,
        or of one gather of those rows. Gradients taken with respect to these views stop
        there (`flatten` joins them into the bank's layout)."""
        return self.split(self.flat if rows is None else self.flat.index_select(0, rows))

    def flatten(self, grads: Sequence[torch.Tensor]) -> torch.Tensor:
        """Gradients of `params`' views -> one (M', P) tensor in the bank's layout."""
        return torch.cat([g.reshape(g.shape[0], -1) for g in grads], dim=1)

    def forward(self, x: torch.Tensor, rows: torch.Tensor | None = None,
                params: Sequence[torch.Tensor] | None = None) -> torch.Tensor:
        """x (M', B, in) through the members `rows` (all by default; or through `params`
        from `params()`) -> (M', B, out)."""
        params = self.params(rows) if params is None else params
        return _forward(params[:self.n_layers], params[self.n_layers:], x, self.dtype)

    def copy_(self, other: StackedMembers) -> None:
        """This bank <- other's (targets start as copies of the online networks)."""
        with torch.no_grad():
            self.flat.copy_(other.flat)


class StackedAdam:
    """Adam (torch's defaults: betas 0.9, 0.999, eps 1e-8, no weight decay) over a
    `StackedMembers` bank, the whole (M, P) tensor at a time: each job keeps its own moments
    (its rows of the moment tensors) and its own step count, whose bias corrections are
    applied per row, and a step updates only the rows of the jobs given. About a dozen
    whole-tensor operations per step, whatever K is: a per-job optimiser would cost K lists
    of tensors and K step counters per call, which at K = 128 was most of the update's time.

    Every operation is a plain IEEE multiply, add, divide or square root of each element
    with its row's scalars (no fused multiply-add, no lerp), so an element's result does not
    depend on where it sits in the tensor: a job's rows get the same bits in a pack of one
    as in a pack of K (CPU kernels may take a vector or a scalar path by position)."""

    betas = (0.9, 0.999)
    eps = 1e-8

    def __init__(self, bank: StackedMembers, lr: float) -> None:
        self.bank, self.lr = bank, float(lr)
        with torch.no_grad():
            self.exp_avg = torch.zeros_like(bank.flat)
            self.exp_avg_sq = torch.zeros_like(bank.flat)
        self.steps = np.zeros(len(bank.offsets) - 1, dtype=np.int64)  # per job
        self.row_job = np.repeat(np.arange(len(self.steps)), np.diff(bank.offsets))

    def step(self, jobs: Sequence[int], grad: torch.Tensor) -> None:
        """One Adam step of `jobs` with the gradient `grad` (M', P) of their rows (all rows
        when `jobs` is every job), from `StackedMembers.flatten`."""
        scales = to_device(self.advance(jobs), self.bank.flat.device).float()
        self.apply(self.bank.rows(jobs), grad, scales)

    def advance(self, jobs: Sequence[int]) -> np.ndarray:
        """The host part of a step of `jobs`: their step counts + 1, and (2, M') float32 per
        row of theirs (the bank's order): the step size lr / (1 - beta1^t) and
        sqrt(1 - beta2^t), the bias corrections of each row's own job."""
        jobs_np = np.asarray(jobs, dtype=np.int64)
        self.steps[jobs_np] += 1
        rows = self.bank.rows(jobs)  # None: every row, in order
        row_job = self.row_job if rows is None else np.repeat(
            jobs_np, np.diff(self.bank.offsets)[jobs_np])
        step = self.steps[row_job].astype(np.float64)
        beta1, beta2 = self.betas
        return np.stack([(self.lr / (1.0 - beta1 ** step)).astype(np.float32),
                         np.sqrt(1.0 - beta2 ** step).astype(np.float32)])

    def apply(self, rows: torch.Tensor | None, grad: torch.Tensor,
              scales: torch.Tensor) -> None:
        """The device part of a step: the members `rows` (None: all) with gradient `grad`
        (M', P) and scales (2, M') float32 from `advance` (on the device alone)."""
        step_size, bias2_sqrt = scales[0][:, None], scales[1][:, None]
        beta1, beta2 = self.betas
        p, m, v = self.bank.flat, self.exp_avg, self.exp_avg_sq
        with torch.no_grad():
            if rows is not None:
                p_, m_, v_ = (t.index_select(0, rows) for t in (p, m, v))
            else:
                p_, m_, v_ = p, m, v
            m_.mul_(beta1).add_(grad * (1.0 - beta1))
            v_.mul_(beta2).add_(grad * grad * (1.0 - beta2))
            denom = v_.sqrt().div_(bias2_sqrt).add_(self.eps)
            p_.sub_((m_ * step_size).div_(denom))
            if rows is not None:
                p.index_copy_(0, rows, p_)
                m.index_copy_(0, rows, m_)
                v.index_copy_(0, rows, v_)


def _forward(weights: list[torch.Tensor], biases: list[torch.Tensor], x: torch.Tensor,
             dtype: torch.dtype) -> torch.Tensor:
    """`BatchedMLP.forward`'s arithmetic on stacked weights: x (M, B, in) -> (M, B, out)."""
    h = x.to(dtype)
    last = len(weights) - 1
    for layer, (w, b) in enumerate(zip(weights, biases, strict=True)):
        h = torch.baddbmm(b.to(dtype), h, w.to(dtype))
        if layer < last:
            h = torch.relu_(h)
    return h.float()


def per_member(x: torch.Tensor, members: int) -> torch.Tensor:
    """(J, B, D) one batch per job -> (J * members, B, D), each job's batch to each of its
    members (contiguous: stacked weights need one input matrix per member)."""
    j, b, d = x.shape
    return x.unsqueeze(1).expand(j, members, b, d).reshape(j * members, b, d)


def mean_var(members: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Ensemble mean and population variance over axis 1 (members) of (J, E, B, A), shifted
    by member 0 so that identical members give exactly their common value and exactly zero
    variance."""
    dev = members - members[:, :1]
    mean_dev = dev.mean(dim=1)
    return members[:, 0] + mean_dev, (dev - mean_dev.unsqueeze(1)).square().mean(dim=1)
