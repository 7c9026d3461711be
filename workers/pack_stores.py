"""The stacked data stores of a pack's K jobs: human datasets, critic replays, event rings.

`PackedBootstrap` holds K jobs' human datasets in one store: obs (K, rows, D), act
(K, rows, A), and the bootstrap lists of all K x E members as rows of one (K x E, slots)
index. `PackedRings` holds K jobs' rings of packed rows in one (K, capacity, width) tensor;
`PackedReplay` holds K jobs' critic replays (all transitions, and the violating and the
successful ones, each in `PackedRings`; a row is obs (D), act (A), next_obs (D),
violation, done, success: width 2D + A + 3). Adding and
sampling is a handful of batched gathers and scatters whatever K is, and so are the random
draws: each job's numbers come from its own counter-based stream (`workers.job_streams`),
all jobs' in one call, so a job draws exactly the numbers it draws in a pack of its own.
Used by `workers.pack_learner.PackedLearner`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from workers.device_arrays import HostInputs, ranges, to_device

if TYPE_CHECKING:
    from workers.job_streams import JobStreams


def _grown(t: torch.Tensor, rows: int, dim: int) -> torch.Tensor:
    """t with at least `rows` entries along `dim` (doubling), the old entries copied."""
    if t.shape[dim] >= rows:
        return t
    shape = list(t.shape)
    shape[dim] = max(rows, 2 * t.shape[dim])
    out = torch.empty(shape, dtype=t.dtype, device=t.device)
    out.narrow(dim, 0, t.shape[dim]).copy_(t)
    return out


class PackedBootstrap:
    """K jobs' human datasets (expert pairs and interventions) with one bootstrap index
    list per ensemble member, in one store.

    obs (K, rows, D), act (K, rows, A); job j's rows 0 .. size[j]-1 are its samples, in the
    order added (storage doubles when full). The bootstrap lists of all K x E members are
    rows of one (K x E, slots) index, each with its count: when a job adds k samples, each
    of its E members takes each new sample m times, m ~ Poisson(1) (scheme `poisson`) or
    Bernoulli(0.5) (`bernoulli`; `none`: no lists, every member samples all rows). A member
    samples uniformly with replacement from its list (from all rows while its list is
    empty).
    """

    def __init__(self, jobs: int, members: int, obs_dim: int, act_dim: int, scheme: str,
                 streams: JobStreams, device: torch.device, capacity: int) -> None:
        self.jobs, self.members = int(jobs), int(members)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.scheme, self.streams, self.device = scheme, streams, device
        capacity = max(int(capacity), 1)
        self.obs = torch.empty(jobs, capacity, obs_dim, device=device)
        self.act = torch.empty(jobs, capacity, act_dim, device=device)
        self.size = np.zeros(jobs, dtype=np.int64)  # host copy: no device round trip
        self.member_index = torch.empty(jobs * members, capacity, dtype=torch.long,
                                        device=device)
        self.set_member_count(np.zeros(jobs * members, dtype=np.int64))

    def add(self, jobs: Sequence[int], obs: torch.Tensor, act: torch.Tensor,
            counts: Sequence[int]) -> None:
        """Append counts[i] pairs to job jobs[i]: obs (sum counts, D), act (sum counts, A)
        job after job (jobs ascending, each with counts > 0)."""
        if not len(jobs):
            return
        jobs_np = np.asarray(jobs, dtype=np.int64)
        counts_np = np.asarray(counts, dtype=np.int64)
        starts = self.size[jobs_np]
        stops = starts + counts_np
        capacity = int(stops.max())
        if capacity > self.obs.shape[1]:
            self.obs = _grown(self.obs, capacity, 1)
            self.act = _grown(self.act, capacity, 1)
        rows = ranges(starts, counts_np)
        job_of_row = np.repeat(jobs_np, counts_np)
        flat = to_device(job_of_row * self.obs.shape[1] + rows, self.device)
        self.obs.view(-1, self.obs_dim)[flat] = obs
        self.act.view(-1, self.act_dim)[flat] = act
        self.size[jobs_np] = stops
        if self.scheme == "none":
            return
        e = self.members
        # Each job's multiplicities from its own stream, E x k numbers in (member, sample)
        # order, all jobs in one draw, on the host: the new entries' count and slots are
        # then known without reading anything back from the device.
        u = self.streams.uniform_flat_host(jobs_np, e * counts_np)
        mult = (self.streams.poisson1(u) if self.scheme == "poisson"
                else (u < 0.5).astype(np.int64))
        # Entries in (job, member, sample) order (each job's rows once per member): their
        # row and their list (job * E + e); each repeated by its multiplicity.
        per_member = np.repeat(counts_np, e)
        entry_row = ranges(np.repeat(starts, e), per_member)
        entry_list = np.repeat((jobs_np[:, None] * e + np.arange(e)).reshape(-1), per_member)
        new_rows, new_list = np.repeat(entry_row, mult), np.repeat(entry_list, mult)
        added = np.bincount(entry_list, weights=mult, minlength=self.jobs * e).astype(np.int64)
        counts_after = self.member_count_host + added
        self.member_index = _grown(self.member_index, int(counts_after.max()), 1)
        first = np.cumsum(added) - added
        slot = np.arange(new_rows.size) - first[new_list] + self.member_count_host[new_list]
        # One copy to the device for the three index arrays.
        lists_slots_rows = to_device(np.stack([new_list, slot, new_rows]), self.device)
        self.member_index[lists_slots_rows[0], lists_slots_rows[1]] = lists_slots_rows[2]
        self.set_member_count(counts_after)

    def set_member_count(self, counts: np.ndarray | torch.Tensor) -> None:
        """Each list's entry count (K x E,), on the device (sampling reads it there) and
        its host copy (adding reads it here)."""
        host = (counts.detach().cpu().numpy() if isinstance(counts, torch.Tensor)
                else np.asarray(counts))
        self.member_count_host = host.astype(np.int64, copy=True)
        counts_t = to_device(self.member_count_host.copy(), self.device)
        if getattr(self, "member_count", None) is None:
            self.member_count = counts_t
        else:  # in place: a sampling plan holds this tensor
            self.member_count.copy_(counts_t)

    def sample(self, jobs: Sequence[int], batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(obs (J, E, batch, D), act (J, E, batch, A)) for jobs (J of them): each member's
        batch from its own list (E x batch numbers of the job's stream, member by member)."""
        inputs = HostInputs()
        gather = self.sample_plan(jobs, batch, inputs)
        values = to_device(inputs.fill(), self.device)  # (checks the sizes before any draw)
        u = self.streams.uniform(np.asarray(jobs, dtype=np.int64), self.members * batch)
        return gather(u, values)

    def sample_plan(self, jobs: Sequence[int], batch: int, inputs: HostInputs
                    ) -> Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
        """`sample` in two parts: what is fixed for these jobs (their lists, the store's
        layout) is worked out now, and the jobs' dataset sizes are read from the host at each
        `inputs.fill()`. Returns gather(u, values): u (J, E x batch) the jobs' uniforms,
        values the filled inputs on the device -> (obs, act) as `sample`; it runs on the
        device alone (no host arrays), so a CUDA graph can hold it."""
        e = self.members
        jobs_np = np.asarray(jobs, dtype=np.int64)
        n_jobs, rows_per_job = jobs_np.size, self.obs.shape[1]

        def sizes() -> np.ndarray:
            size = self.size[jobs_np]
            if np.any(size == 0):
                raise RuntimeError("PackedBootstrap.sample: a job's dataset is empty")
            return size

        size_at = inputs.add(n_jobs, sizes)
        jobs_t = to_device(jobs_np, self.device)
        lists = jobs_t[:, None] * e + torch.arange(e, device=self.device)  # (J, E)
        base = jobs_t[:, None, None] * rows_per_job
        obs, act, member_index, member_count = (self.obs, self.act, self.member_index,
                                                self.member_count)
        slots = member_index.shape[1]

        def gather(u: torch.Tensor, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            u = u.view(n_jobs, e, batch)
            size = values[size_at].long()[:, None, None]
            if self.scheme == "none":
                rows = torch.minimum((u * size).long(), size - 1)
            else:
                count = member_count[lists].unsqueeze(2)
                has_own = count > 0
                limit = torch.where(has_own, count, size)
                pos = torch.minimum((u * limit).long(), limit - 1)
                own = member_index.view(-1)[lists.unsqueeze(2) * slots
                                            + torch.where(has_own, pos, 0)]
                rows = torch.where(has_own, own, pos)
            flat = base + rows
            return obs.view(-1, self.obs_dim)[flat], act.view(-1, self.act_dim)[flat]

        return gather

    def layout(self) -> tuple[int, ...]:
        """What a `sample_plan` holds of this store: its tensors' addresses and row counts
        (they change when the store grows, and a plan made before is then stale)."""
        return (self.obs.data_ptr(), self.obs.shape[1], self.act.data_ptr(),
                self.member_index.data_ptr(), self.member_index.shape[1],
                self.member_count.data_ptr())


class PackedRings:
    """K jobs' ring buffers of packed rows in one (K, capacity, width) tensor (a full ring
    overwrites its oldest row); sizes and write positions on the host."""

    def __init__(self, jobs: int, capacity: int, width: int, device: torch.device) -> None:
        self.capacity, self.width, self.device = int(capacity), int(width), device
        self.data = torch.empty(jobs, self.capacity, width, device=device)
        self.size = np.zeros(jobs, dtype=np.int64)
        self.next = np.zeros(jobs, dtype=np.int64)

    def add(self, jobs: np.ndarray, counts: np.ndarray, rows: torch.Tensor) -> None:
        """Append counts[i] rows (of `rows`, job after job) to job jobs[i]'s ring (jobs
        distinct)."""
        cap = self.capacity
        jobs = np.asarray(jobs, dtype=np.int64)
        counts = np.asarray(counts, dtype=np.int64)
        if np.unique(jobs).size != jobs.size:
            raise ValueError("PackedRings.add: a job is listed twice")
        keep = np.minimum(counts, cap)  # only the newest `capacity` rows survive anyway
        if not keep.any():
            return
        ends = np.cumsum(counts)
        src = ranges(ends - keep, keep)
        within = ranges(np.zeros_like(keep), keep)
        dest = np.repeat(jobs * cap, keep) + (np.repeat(self.next[jobs], keep) + within) % cap
        self.next[jobs] = (self.next[jobs] + keep) % cap
        self.size[jobs] = np.minimum(self.size[jobs] + keep, cap)
        src_t = to_device(src, self.device)
        dest_t = to_device(dest, self.device)
        self.data.view(-1, self.width)[dest_t] = rows[src_t]


class PackedReplay:
    """K jobs' critic replays: all transitions, and the violating and the successful ones
    again, each in `PackedRings` (a row is obs, act, next_obs, violation, done, success)."""

    def __init__(self, jobs: int, obs_dim: int, act_dim: int, capacity: int,
                 event_capacity: int, device: torch.device) -> None:
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.width = 2 * obs_dim + act_dim + 3
        self.device = device
        self.all = PackedRings(jobs, capacity, self.width, device)
        self.events = {"violation": PackedRings(jobs, event_capacity, self.width, device),
                       "success": PackedRings(jobs, event_capacity, self.width, device)}

    def add(self, jobs: np.ndarray, counts: np.ndarray, obs: torch.Tensor, act: torch.Tensor,
            violation: np.ndarray, next_obs: torch.Tensor, done: np.ndarray,
            success: np.ndarray) -> None:
        """Rows (sum counts) job after job; the flags as host arrays (events are counted on
        the host, so adding never waits for the device)."""
        flags = to_device(np.stack([violation, done, success], axis=1).astype(
            np.float32), self.device)
        rows = torch.cat([obs, act, next_obs, flags[:, 0:1], flags[:, 1:2], flags[:, 2:3]],
                         dim=1)
        self.all.add(jobs, counts, rows)
        owner = np.repeat(np.arange(len(jobs)), counts)
        for name, flag in (("violation", violation), ("success", success)):
            flagged = np.flatnonzero(np.asarray(flag) > 0.5)
            if flagged.size:
                per = np.bincount(owner[flagged], minlength=len(jobs))
                self.events[name].add(jobs, per, rows[to_device(flagged, self.device)])

    def sample(self, jobs: Sequence[int], success: Sequence[bool], fractions: Sequence[float],
               batch: int, streams: JobStreams) -> torch.Tensor:
        """One batch per (job, event) pair, (P, batch, width): for pair i, round(fraction *
        batch) rows from job jobs[i]'s event ring (the successful transitions where
        success[i], else the violating ones; when it holds any) first, then the rest from
        all its transitions. Each pair takes `batch` numbers of its job's stream
        (pairs of one job in the order listed): the first for the rows from all
        transitions, the last n_event for the event rows."""
        inputs = HostInputs()
        gather = self.sample_plan(jobs, success, fractions, batch, inputs)
        values = to_device(inputs.fill(), self.device)  # (checks the sizes before any draw)
        u = streams.uniform(np.asarray(jobs, dtype=np.int64), batch)  # (P, batch)
        return gather(u, values)

    def event_pattern(self, jobs: np.ndarray, success: np.ndarray) -> np.ndarray:
        """Which pairs' event rings hold any rows now (what fixes a `sample_plan`'s split of
        each batch between event rows and all transitions)."""
        return np.where(success, self.events["success"].size[jobs],
                        self.events["violation"].size[jobs]) > 0

    def sample_plan(self, jobs: Sequence[int], success: Sequence[bool],
                    fractions: Sequence[float], batch: int, inputs: HostInputs
                    ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """`sample` in two parts: how each pair's batch splits between its event ring and
        all its transitions (fixed by which event rings hold rows now, `event_pattern`) and
        the index layout are worked out now; the rings' sizes are read from the host at each
        `inputs.fill()`. Returns gather(u, values): u (P, batch) the pairs' uniforms, values
        the filled inputs on the device -> (P, batch, width) as `sample`, on the device
        alone (a CUDA graph can hold it)."""
        n_pairs = len(jobs)
        jobs_np = np.asarray(jobs, dtype=np.int64)
        success_np = np.asarray(success, dtype=bool)
        held = self.event_pattern(jobs_np, success_np)
        n_event = np.where(held, np.round(np.asarray(fractions, dtype=np.float64) * batch),
                           0).astype(np.int64)

        def sizes_all() -> np.ndarray:
            size = self.all.size[jobs_np]
            if np.any(size == 0):
                raise RuntimeError("PackedReplay.sample: a job has no transitions stored")
            return size

        n_all = batch - n_event
        pair = np.arange(n_pairs)
        dev = self.device
        # Draw i of pair p goes to row n_event[p] + i (all transitions) for i < n_all[p],
        # else to row i - n_all[p] (event rows), so the event rows come first.
        parts = [(self.all, inputs.add(n_pairs, sizes_all), pair, n_all,
                  to_device(ranges(pair * batch, n_all), dev),
                  to_device(ranges(pair * batch + n_event, n_all), dev))]
        for ev, flag in (("violation", ~success_np), ("success", success_np)):
            p = np.flatnonzero(flag & (n_event > 0))
            if not p.size:
                continue
            ring = self.events[ev]
            at = inputs.add(p.size, lambda ring=ring, jobs=jobs_np[p]: ring.size[jobs])
            parts.append((ring, at, p, n_event[p],
                          to_device(ranges(p * batch + n_all[p], n_event[p]), dev),
                          to_device(ranges(p * batch, n_event[p]), dev)))
        # Per part: its ring, its sizes in the inputs, each draw's entry in those sizes and
        # its ring's first row, the draws it reads and the rows it fills.
        plan = [(ring, at, to_device(np.repeat(np.arange(p.size), counts), dev),
                 to_device(np.repeat(jobs_np[p] * ring.capacity, counts), dev), draws, dest)
                for ring, at, p, counts, draws, dest in parts]
        width = self.width

        def gather(u: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
            out = torch.empty(n_pairs * batch, width, device=dev)
            u = u.reshape(-1)
            for ring, at, entry, base, draws, dest in plan:
                size = values[at].long()[entry]
                idx = base + torch.minimum((u[draws] * size).long(), size - 1)
                out[dest] = ring.data.view(-1, width)[idx]
            return out.view(n_pairs, batch, width)

        return gather
