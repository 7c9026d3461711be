"""The stacked data stores of a pack's K jobs: human datasets, critic replays, event stores.

`PackedBootstrap` holds K jobs' human datasets in one store: obs (K, rows, D), act
(K, rows, A), and the bootstrap lists of all K x E members as rows of one (K x E, slots)
index. `PackedRings` holds K jobs' rings of packed rows in one (K, capacity, width) tensor;
`TransitionStore` holds K jobs' critic transitions as rows of act and flags linked to
their observations, each observation stored once where a robot's transitions follow one
another; `PackedReplay` holds K jobs' critic replays (all transitions in a
`TransitionStore`, and the violating and the successful ones again; a transition comes
out as obs (D), act (A), next_obs (D), violation, done, success: width 2D + A + 3). Adding and
sampling is a handful of batched gathers and scatters whatever K is, and so are the random
draws: each job's numbers come from its own counter-based stream (`workers.job_streams`),
all jobs' in one call, so a job draws exactly the numbers it draws in a pack of its own.
Used by `workers.pack_learner.PackedLearner`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from workers.device_arrays import HostInputs, ranges, to_device
from workers.learner_sizing import STATE_MARGIN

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


class Placement(NamedTuple):
    """Where a `PackedRings.add` put its rows: the index of the kept rows among those given
    (None: all of them, in order), their flat destinations (job x capacity + row), on the
    device; and the ring's write positions of those jobs before the add, and its capacity
    (what a ring in step must match to reuse it)."""

    source: torch.Tensor | None
    dest: torch.Tensor
    start: np.ndarray
    capacity: int


class PackedRings:
    """K jobs' ring buffers of packed rows in one (K, capacity, width) tensor of `dtype` (a
    full ring overwrites its oldest row); sizes and write positions on the host."""

    def __init__(self, jobs: int, capacity: int, width: int, device: torch.device,
                 dtype: torch.dtype = torch.float32) -> None:
        self.capacity, self.width, self.device = int(capacity), int(width), device
        self.data = torch.empty(jobs, self.capacity, width, device=device, dtype=dtype)
        self.size = np.zeros(jobs, dtype=np.int64)
        self.next = np.zeros(jobs, dtype=np.int64)

    def add(self, jobs: np.ndarray, counts: np.ndarray, rows: torch.Tensor,
            placed: Placement | None = None) -> Placement | None:
        """Append counts[i] rows (of `rows`, job after job) to job jobs[i]'s ring (jobs
        distinct). Returns where they went (None: nowhere, no rows), which a ring kept in
        step with this one (the same jobs and counts added to the same capacity and write
        positions: a store's links beside its rows) passes as `placed` instead of working
        it out and copying it to the device again."""
        cap = self.capacity
        jobs = np.asarray(jobs, dtype=np.int64)
        counts = np.asarray(counts, dtype=np.int64)
        if np.unique(jobs).size != jobs.size:
            raise ValueError("PackedRings.add: a job is listed twice")
        keep = np.minimum(counts, cap)  # only the newest `capacity` rows survive anyway
        if not keep.any():
            return None
        if placed is None:
            ends = np.cumsum(counts)
            src = ranges(ends - keep, keep)
            within = ranges(np.zeros_like(keep), keep)
            dest = (np.repeat(jobs * cap, keep)
                    + (np.repeat(self.next[jobs], keep) + within) % cap)
            # Every row kept (no job added more than its ring holds): the rows as given.
            placed = Placement(None if src.size == rows.shape[0] else
                               to_device(src, self.device), to_device(dest, self.device),
                               self.next[jobs].copy(), cap)
        elif placed.capacity != cap or not np.array_equal(placed.start, self.next[jobs]):
            raise ValueError("PackedRings.add: `placed` is another ring's placement")
        self.next[jobs] = (self.next[jobs] + keep) % cap
        self.size[jobs] = np.minimum(self.size[jobs] + keep, cap)
        kept = rows if placed.source is None else rows[placed.source]
        self.data.view(-1, self.width)[placed.dest] = kept
        return placed

    def grow(self, capacity: int) -> None:
        """At least `capacity` rows per job (a ring that has never wrapped: its rows stay
        where they are)."""
        if capacity > self.capacity:
            full = self.size >= self.capacity
            if np.any(full & (self.next != 0)):  # its oldest row is not at its start
                raise RuntimeError("PackedRings.grow: a ring that wrapped cannot grow")
            data = torch.empty(self.data.shape[0], int(capacity), self.width,
                               dtype=self.data.dtype, device=self.device)
            data[:, :self.capacity] = self.data
            self.next[full] = self.capacity  # a full ring's next row is past its old end
            self.data, self.capacity = data, int(capacity)




class TransitionStore:
    """K jobs' critic transitions (obs, act, next_obs, violation, done, success), each kept
    as one row of act and the flags (`tail`, (K, capacity, A + 3)) and the indices of its
    obs and next_obs (`links`, (K, capacity, 2) int64) in a store of observations
    (`states`, (K, state rows, D)). Where a robot's transition starts from the observation
    its last transition ended in (the same float32 bits), that observation is not stored
    again: with robots that act on most steps, nearly every transition adds one
    observation rather than two. `gather` returns the rows storing them whole would.

    `grows` (the store holds nearly every transition of the run,
    `workers.learner_sizing.shares_observations`): its observations are append-only, start
    at capacity x (1 + STATE_MARGIN) + `robots` rows and grow when a job needs more, and a
    transition's first observation is shared with its robot's last one (the transitions'
    own ring may still drop its oldest rows). Otherwise (a ring that wraps over much of
    the run) every transition stores both of its observations, in a ring of 2 x capacity
    rows: what a transition links to is then never overwritten while it lives."""

    def __init__(self, jobs: int, capacity: int, obs_dim: int, act_dim: int,
                 device: torch.device, grows: bool, robots: int = 0,
                 states: TransitionStore | None = None) -> None:
        self.obs_dim, self.device, self.grows = int(obs_dim), device, bool(grows)
        self.tail = PackedRings(jobs, capacity, act_dim + 3, device)
        self.links = PackedRings(jobs, capacity, 2, device, torch.int64)
        # `states`: another store whose (append-only) observations this one's rows link to
        # (`add_links`: a selection of its transitions kept again, e.g. the violating ones).
        self._shared = states
        if states is None:
            rows = (capacity + math.ceil(STATE_MARGIN * capacity) + int(robots) if grows
                    else 2 * capacity)
            self._own_states = PackedRings(jobs, rows, obs_dim, device)
        # Each (job, robot)'s last next observation: its row in `states` and its bits, to
        # find the transitions that continue it (only where the store grows).
        self._last_row = np.full((jobs, max(int(robots), 0)), -1, dtype=np.int64)
        self._last_obs = np.zeros((jobs, max(int(robots), 0), obs_dim), dtype=np.float32)

    @property
    def states(self) -> PackedRings:
        """The observations this store's links index (its own, or the store it shares)."""
        return self._own_states if self._shared is None else self._shared.states

    @property
    def size(self) -> np.ndarray:
        """Transitions held per job (K,)."""
        return self.tail.size

    @property
    def capacity(self) -> int:
        return self.tail.capacity

    def nbytes(self) -> int:
        """Bytes of this store's tensors (a shared observation store is its owner's)."""
        own = self.states.data.nbytes if self._shared is None else 0
        return self.tail.data.nbytes + self.links.data.nbytes + own

    def rings(self) -> dict[str, PackedRings]:
        """Its tensors' rings by name (checkpoints): tail, links and its own states."""
        out = {"tail": self.tail, "links": self.links}
        if self._shared is None:
            out["states"] = self._own_states
        return out

    def layout(self) -> tuple[int, ...]:
        """The observation store's address and rows (they change when it grows)."""
        return self.states.data.data_ptr(), self.states.capacity

    def forget_robots(self) -> None:
        """No transition continues one added before (after a restore: the same rows come
        out of `gather` either way)."""
        self._last_row[:] = -1

    def add(self, jobs: np.ndarray, counts: np.ndarray, obs: torch.Tensor,
            tail: torch.Tensor, next_obs: torch.Tensor, robots: np.ndarray | None = None,
            obs_host: np.ndarray | None = None, next_host: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """Append counts[i] transitions to job jobs[i] (jobs distinct, rows job after job):
        obs and next_obs (R, D), tail (R, A + 3) on the device; `robots` (R,), each row's
        robot in its job, with the host copies of obs and next_obs, lets a transition share
        its first observation with its robot's last one (where the store grows). Returns
        (the given rows that were kept, their (R', 2) links into the observations), for the
        event stores that link to them."""
        jobs = np.asarray(jobs, dtype=np.int64)
        counts = np.asarray(counts, dtype=np.int64)
        cap = self.capacity
        kept = np.arange(int(counts.sum()))
        if np.any(counts > cap):  # only the newest `capacity` of a job's rows would stay
            keep = np.minimum(counts, cap)
            rows = kept = ranges(np.cumsum(counts) - keep, keep)
            index = to_device(rows, self.device)
            obs, tail, next_obs = obs[index], tail[index], next_obs[index]
            if robots is not None:
                robots, obs_host, next_host = robots[rows], obs_host[rows], next_host[rows]
            counts = keep
        n = int(counts.sum())
        if not n:
            return kept, np.zeros((0, 2), dtype=np.int64)
        job_of_row = np.repeat(jobs, counts)
        same = np.zeros(n, dtype=bool)
        if self.grows and robots is not None and self._last_row.shape[1]:
            robots = np.asarray(robots, dtype=np.int64)
            last = self._last_row[job_of_row, robots]
            same = (last >= 0) & (np.ascontiguousarray(obs_host, dtype=np.float32).view(
                np.uint32) == self._last_obs[job_of_row, robots].view(np.uint32)).all(axis=1)
        # New observations of each job, row by row: a row's first observation where it is not
        # shared, then its next one (so a wrapping ring's newest transitions hold its newest
        # observations).
        fresh = ~same
        slot = np.repeat(np.arange(jobs.size), counts)  # each row's entry in `jobs`
        per_row = fresh.astype(np.int64) + 1
        added = np.bincount(slot, weights=per_row, minlength=jobs.size).astype(np.int64)
        states = self.states
        if self.grows:
            need = int((states.size[jobs] + added).max())
            if need > states.capacity:
                states.grow(max(need, states.capacity + math.ceil(STATE_MARGIN * cap)))
        before = np.cumsum(per_row) - per_row - np.repeat(np.cumsum(added) - added, counts)
        first_row = (np.repeat(states.next[jobs], counts) + before) % states.capacity
        next_row = (first_row + fresh) % states.capacity
        if self.grows and robots is not None and self._last_row.shape[1]:
            first_row = np.where(same, self._last_row[job_of_row, robots], first_row)
            self._last_row[job_of_row, robots] = next_row
            self._last_obs[job_of_row, robots] = next_host
        # Rows of cat([obs, next_obs]) in the order the new observations are stored.
        row = np.arange(n)
        order = np.stack([row, row + n], axis=1)[np.stack([fresh, np.ones(n, dtype=bool)],
                                                          axis=1)]
        states.add(jobs, added, torch.cat([obs, next_obs])[to_device(order, self.device)])
        links = np.stack([first_row, next_row], axis=1)
        placed = self.tail.add(jobs, counts, tail)
        self.links.add(jobs, counts, to_device(links, self.device), placed)
        return kept, links

    def add_links(self, jobs: np.ndarray, counts: np.ndarray, tail: torch.Tensor,
                  links: np.ndarray) -> None:
        """Append counts[i] rows to job jobs[i]: tail (R, A + 3) on the device and their
        links (R, 2) into the shared observations (as `add` of the owner returned them)."""
        placed = self.tail.add(jobs, counts, tail)
        self.links.add(jobs, counts, to_device(np.asarray(links, dtype=np.int64), self.device),
                       placed)

    def gather(self, flat_rows: torch.Tensor) -> torch.Tensor:
        """Transitions at flat rows (job x capacity + row) of the store -> (len, 2D + A + 3):
        obs, act, next_obs, violation, done, success, as they were added (device only)."""
        tail = self.tail.data.view(-1, self.tail.width)[flat_rows]
        links = self.links.data.view(-1, 2)[flat_rows]
        base = torch.div(flat_rows, self.capacity, rounding_mode="floor") * self.states.capacity
        obs = self.states.data.view(-1, self.obs_dim)
        a = tail.shape[1] - 3
        return torch.cat([obs[base + links[:, 0]], tail[:, :a], obs[base + links[:, 1]],
                          tail[:, a:]], dim=1)


class PackedReplay:
    """K jobs' critic replays: all transitions (a `TransitionStore`), and the violating and
    the successful ones again. `grows`: the store of all transitions holds (nearly) every
    one of the run, its observations append-only, and its robots' consecutive transitions
    share them; the event stores are then rows of act and flags linking to the same
    observations. Otherwise the event stores are `PackedRings` of whole rows (obs, act,
    next_obs, violation, done, success). `robots`: the robots of a job."""

    def __init__(self, jobs: int, obs_dim: int, act_dim: int, capacity: int,
                 event_capacity: int, device: torch.device, grows: bool = False,
                 robots: int = 0) -> None:
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.width = 2 * obs_dim + act_dim + 3
        self.device = device
        self.all = TransitionStore(jobs, capacity, obs_dim, act_dim, device, grows, robots)
        self.events: dict[str, TransitionStore | PackedRings] = {
            name: (TransitionStore(jobs, event_capacity, obs_dim, act_dim, device, True,
                                   states=self.all) if grows
                   else PackedRings(jobs, event_capacity, self.width, device))
            for name in ("violation", "success")}

    def layout(self) -> tuple[int, ...]:
        """What a `sample_plan` holds of the stores' addresses (the observations' store
        moves when it grows)."""
        return self.all.layout()

    def rings(self) -> dict[str, PackedRings]:
        """Every ring of the replay by name (checkpoints)."""
        out = {f"all_{k}": r for k, r in self.all.rings().items()}
        for name, store in self.events.items():
            if isinstance(store, TransitionStore):
                out.update({f"{name}_{k}": r for k, r in store.rings().items()})
            else:
                out[name] = store
        return out

    def add(self, jobs: np.ndarray, counts: np.ndarray, obs: torch.Tensor, act: torch.Tensor,
            violation: np.ndarray, next_obs: torch.Tensor, done: np.ndarray,
            success: np.ndarray, robots: np.ndarray | None = None,
            obs_host: np.ndarray | None = None, next_host: np.ndarray | None = None) -> None:
        """Rows (sum counts) job after job; the flags as host arrays (events are counted on
        the host, so adding never waits for the device); `robots` with the host obs and
        next_obs: see `TransitionStore.add`."""
        flags = to_device(np.stack([violation, done, success], axis=1).astype(
            np.float32), self.device)
        tail = torch.cat([act, flags], dim=1)
        kept, links = self.all.add(jobs, counts, obs, tail, next_obs, robots, obs_host,
                                   next_host)
        owner = np.repeat(np.arange(len(jobs)), counts)
        rows = None
        for name, flag in (("violation", violation), ("success", success)):
            store = self.events[name]
            flagged = np.flatnonzero(np.asarray(flag) > 0.5)
            if isinstance(store, TransitionStore):  # the kept rows, linked
                at = np.flatnonzero(np.asarray(flag)[kept] > 0.5)
                if at.size:
                    per = np.bincount(owner[kept[at]], minlength=len(jobs))
                    store.add_links(jobs, per, tail[to_device(kept[at], self.device)],
                                    links[at])
            elif flagged.size:
                if rows is None:
                    rows = torch.cat([obs, act, next_obs, flags], dim=1)
                per = np.bincount(owner[flagged], minlength=len(jobs))
                store.add(jobs, per, rows[to_device(flagged, self.device)])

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
        # Per part: its store, its sizes in the inputs, each draw's entry in those sizes and
        # its store's first row, the draws it reads and the rows it fills.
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
                out[dest] = (ring.gather(idx) if isinstance(ring, TransitionStore)
                             else ring.data.view(-1, width)[idx])
            return out.view(n_pairs, batch, width)

        return gather
