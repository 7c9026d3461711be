"""Counter-based random numbers for the K jobs of a pack, drawn for all of them in one call.

Job j's i-th number is a fixed function of its key (three 32-bit words from its seed) and i:
u = hash(key_j, i) / 2^32, with `hash` three keyed rounds of a 32-bit xorshift-multiply
mixer (each round a bijection of 32-bit words). A job keeps a counter of the numbers it has
drawn; a call that draws n numbers for each of J jobs hashes the J x n counters at once:
a few dozen whole-tensor integer operations whatever J is, where one `torch.Generator` per
job costs one kernel launch (and its host work) per job and call (at K = 128 and a goal
critic on every third job, 778 of the learner update's 1,664 kernel operators:
docs/benchmarks.md, "Fewer operators per update").

Properties the learner relies on:
- a job's numbers depend only on its key and on how many it drew before, never on which
  other jobs draw in the same call: a job in a pack of K draws exactly what it draws alone;
- the hash is integer arithmetic only (values below 2^63 in int64, no overflow), so the
  numbers are the same bits on any CPU and on CUDA;
- uniforms are multiples of 2^-32 in [0, 1) (float64), as many bits as a row index needs.
Statistics are checked in tests/test_job_streams.py (uniformity, Poisson moments, no
correlation between jobs or neighbouring counters).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from workers.device_arrays import HostInputs, ranges, to_device

_MASK = 0xFFFFFFFF
# Odd multipliers below 2^31, so a product of a 32-bit word with one stays below 2^63.
_MUL = (0x7FEB352D, 0x21F0AAAD)
# Poisson(1)'s CDF at 0 .. 15 (P(X > 15) < 2^-32, below the uniforms' resolution).
_POISSON1_CDF = np.cumsum([np.exp(-1.0) / float(np.prod(np.arange(1, k + 1)))
                           for k in range(16)])


def stream_keys(seeds: Sequence[int]) -> np.ndarray:
    """(K, 3) int64 keys (32-bit words) from each job's seed: words 1-3 of
    `np.random.SeedSequence(seed)` (word 0 seeds the job's network initialisation)."""
    return np.asarray([np.random.SeedSequence(int(s)).generate_state(4)[1:4] for s in seeds],
                      dtype=np.int64).reshape(-1, 3)


def _round(x, key):
    """One keyed mixing round of 32-bit words held in int64 (in place where it can), on
    torch tensors or numpy arrays alike (the same integers)."""
    x = x ^ key
    x ^= x >> 16
    x *= _MUL[0]
    x &= _MASK
    x ^= x >> 15
    x *= _MUL[1]
    x &= _MASK
    x ^= x >> 16
    return x


def hash_uniform(keys, index):
    """Uniforms in [0, 1) (float64) of counters `index` (int64, any shape) under `keys`
    (int64 words, `index`'s shape plus a trailing 3, or broadcastable to it): torch tensors
    (on their device) or numpy arrays (on the host), the same bits."""
    x = _round(index & _MASK, keys[..., 0])
    x = _round(x, keys[..., 1] ^ (index >> 32))
    x = _round(x, keys[..., 2])
    if isinstance(x, np.ndarray):
        return x.astype(np.float64) * 2.0 ** -32
    return x.double().mul_(2.0 ** -32)


class JobStreams:
    """The random streams of K jobs: keys (K, 3) and counters (K,) on the host; draws on
    `device`. Where a job appears more than once in one call, its entries take consecutive
    blocks of its stream in the order listed.

    A planned computation (the learner's update) draws what all its calls take in one hash
    instead (`PlannedDraws`): the same numbers, since a job's numbers depend only on how many
    it drew before."""

    def __init__(self, seeds: Sequence[int], device: torch.device) -> None:
        self.keys = stream_keys(seeds)
        self.device = device
        self.drawn = np.zeros(len(self.keys), dtype=np.int64)  # numbers drawn per job
        self._keys_t = torch.as_tensor(self.keys, device=device)
        self._poisson_cdf = torch.as_tensor(_POISSON1_CDF, dtype=torch.float64,
                                            device=device)

    @staticmethod
    def _starts(jobs: np.ndarray, counts: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Each entry's first position (entries of one job in order) from the jobs'
        `position`, which advances by all their entries."""
        order = np.argsort(jobs, kind="stable")
        sorted_counts = counts[order]
        before = np.cumsum(sorted_counts) - sorted_counts  # within the sorted list
        first_of_job = np.r_[True, jobs[order][1:] != jobs[order][:-1]]
        group_start = np.maximum.accumulate(np.where(first_of_job, before, 0))
        offset = np.empty_like(counts)
        offset[order] = before - group_start
        starts = position[jobs] + offset
        np.add.at(position, jobs, counts)
        return starts

    def uniform(self, jobs: Sequence[int] | np.ndarray, n: int) -> torch.Tensor:
        """(J, n) float64 uniforms: row i the next n numbers of job jobs[i]."""
        jobs_np = np.asarray(jobs, dtype=np.int64).reshape(-1)
        counts = np.full(jobs_np.size, int(n), dtype=np.int64)
        starts = self._starts(jobs_np, counts, self.drawn)
        index = (to_device(starts, self.device)[:, None]
                 + torch.arange(int(n), device=self.device))
        keys = self._keys_t[to_device(jobs_np, self.device)][:, None, :]
        return hash_uniform(keys, index)

    def uniform_flat(self, jobs: Sequence[int] | np.ndarray,
                     counts: Sequence[int] | np.ndarray) -> torch.Tensor:
        """(sum counts,) float64 uniforms: counts[i] next numbers of job jobs[i], entry
        after entry."""
        jobs_np = np.asarray(jobs, dtype=np.int64).reshape(-1)
        counts_np = np.asarray(counts, dtype=np.int64).reshape(-1)
        starts = self._starts(jobs_np, counts_np, self.drawn)
        index = to_device(ranges(starts, counts_np), self.device)
        keys = self._keys_t[to_device(np.repeat(jobs_np, counts_np), self.device)]
        return hash_uniform(keys, index)

    def uniform_flat_host(self, jobs: Sequence[int] | np.ndarray,
                          counts: Sequence[int] | np.ndarray) -> np.ndarray:
        """As `uniform_flat`, hashed on the host into a numpy array (the same numbers, and
        the counters advance alike): for draws whose results the host needs (sizes, row
        lists), which on a GPU would otherwise be read back from the device."""
        jobs_np = np.asarray(jobs, dtype=np.int64).reshape(-1)
        counts_np = np.asarray(counts, dtype=np.int64).reshape(-1)
        starts = self._starts(jobs_np, counts_np, self.drawn)
        return hash_uniform(self.keys[np.repeat(jobs_np, counts_np)],
                            ranges(starts, counts_np))

    def poisson1(self, u):
        """Poisson(1) counts (int64) of uniforms u (a tensor, or a numpy array on the host)
        by inversion of the CDF (exact comparisons: the same counts on any device)."""
        if isinstance(u, np.ndarray):  # CDF[i-1] <= u < CDF[i] -> i, as bucketize's right
            return np.searchsorted(_POISSON1_CDF, u, side="right").astype(np.int64)
        return torch.bucketize(u, self._poisson_cdf, right=True)

    def state(self) -> list[int]:
        """The counters, for checkpoints."""
        return self.drawn.tolist()

    def load(self, drawn: Sequence[int]) -> None:
        """Continue from `state()`."""
        if len(drawn) != self.drawn.size:
            raise ValueError(f"checkpoint has {len(drawn)} job streams, this pack "
                             f"{self.drawn.size}")
        self.drawn = np.asarray(drawn, dtype=np.int64)


class PlannedDraws:
    """The random numbers a planned computation takes (`HostInputs`), drawn in one hash at
    each run. `take(jobs, n)` while planning reserves (J, n) numbers, row i the next n of job
    jobs[i] (a job listed twice takes consecutive blocks, in the order listed and of the calls),
    and returns where they lie in the run's buffer; `plan(inputs)` registers the streams'
    counters as an input (each fill reads them and advances them by what the plan takes) and
    returns uniforms(values) -> the buffer (float64), on the device alone: every number
    is the one the same calls would draw one by one (`JobStreams.uniform`)."""

    def __init__(self, streams: JobStreams) -> None:
        self.streams = streams
        self._taken = np.zeros(len(streams.keys), dtype=np.int64)  # per job, so far
        self._jobs: list[np.ndarray] = []  # each buffer entry's job and counter offset
        self._offsets: list[np.ndarray] = []
        self.size = 0

    def take(self, jobs: Sequence[int] | np.ndarray, n: int) -> slice:
        """Reserve n numbers for each of `jobs`; their place in the buffer (J x n entries,
        job after job)."""
        jobs_np = np.asarray(jobs, dtype=np.int64).reshape(-1)
        counts = np.full(jobs_np.size, int(n), dtype=np.int64)
        starts = JobStreams._starts(jobs_np, counts, self._taken)
        self._jobs.append(np.repeat(jobs_np, counts))
        self._offsets.append(ranges(starts, counts))
        at = slice(self.size, self.size + int(counts.sum()))
        self.size = at.stop
        return at

    def plan(self, inputs: HostInputs) -> Callable[[torch.Tensor], torch.Tensor]:
        """Register the counters in `inputs`; uniforms(values) -> (size,) the numbers."""
        streams, taken = self.streams, self._taken.copy()

        def counters() -> np.ndarray:
            start = streams.drawn.copy()
            streams.drawn += taken
            return start

        at = inputs.add(taken.size, counters)
        dev = streams.device
        job = np.concatenate(self._jobs) if self._jobs else np.zeros(0, dtype=np.int64)
        job_t = to_device(job, dev)
        keys = streams._keys_t[job_t]
        offset = to_device(np.concatenate(self._offsets) if self._offsets else job, dev)

        def uniforms(values: torch.Tensor) -> torch.Tensor:
            return hash_uniform(keys, values[at].long()[job_t] + offset)

        return uniforms
