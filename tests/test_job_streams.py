"""The counter-based random streams of a pack's jobs (workers/job_streams.py): a job draws
the same numbers alone as in any pack and in any split of its calls; the numbers are
uniform, independent between jobs and between neighbouring counters, and Poisson(1)
counts have its moments (fixed keys, tolerances of about 4 standard errors); the numbers a
planned computation draws in one hash are the ones its calls would draw."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from workers.device_arrays import HostInputs
from workers.job_streams import JobStreams, PlannedDraws, hash_uniform, stream_keys

CPU = torch.device("cpu")


def test_a_job_draws_the_same_numbers_alone_and_in_a_pack():
    alone = JobStreams([5], CPU)
    pack = JobStreams([9, 5, 7], CPU)
    first = alone.uniform([0], 10)[0]
    both = pack.uniform([0, 1, 1, 2], 5)  # job 1 listed twice: consecutive blocks
    assert torch.equal(both[1], first[:5]) and torch.equal(both[2], first[5:])
    flat = pack.uniform_flat([2, 1, 1], [4, 3, 2])  # entries after entry
    assert torch.equal(flat[4:9], alone.uniform_flat([0], [5]))
    assert alone.state() == [15] and pack.state() == [5, 15, 9]
    other = JobStreams([9, 5, 7], CPU)  # another job's calls leave job 1's numbers alone
    other.uniform([0, 0, 2], 7)
    assert torch.equal(other.uniform([1], 15)[0], torch.cat([first, flat[4:9]]))


def test_the_hash_is_integer_arithmetic_with_known_values():
    keys = torch.as_tensor(stream_keys([0, 1]))[:, None, :]
    index = torch.arange(3)[None, :].expand(2, 3)
    u = hash_uniform(keys, index)
    x = (u * 2.0 ** 32).long()
    assert torch.equal(x.double() * 2.0 ** -32, u)  # multiples of 2^-32
    assert bool((u >= 0).all() and (u < 1).all())
    # A counter past 2^32 gets other numbers than its low word alone.
    high = hash_uniform(keys[:1], torch.tensor([[1 << 32]]))
    assert not torch.equal(high, u[:1, :1])
    # Restarting from a saved count continues the stream.
    a, b = JobStreams([3], CPU), JobStreams([3], CPU)
    whole = a.uniform([0], 8)
    b.uniform([0], 3)
    saved = b.state()
    c = JobStreams([3], CPU)
    c.load(saved)
    assert torch.equal(c.uniform([0], 5), whole[:, 3:])


def test_numbers_are_uniform_and_independent():
    streams = JobStreams(range(20), CPU)
    n = 50_000
    u = streams.uniform(np.arange(20), n).numpy()
    se = np.sqrt(1 / 12 / n)
    assert np.abs(u.mean(axis=1) - 0.5).max() < 4.5 * se
    assert np.abs(u.var(axis=1) * 12 - 1).max() < 0.03
    hist = np.bincount((u.ravel() * 64).astype(int), minlength=64)
    expected = u.size / 64
    assert ((hist - expected) ** 2 / expected).sum() < 63 + 5 * np.sqrt(2 * 63)
    corr = np.corrcoef(u)
    assert np.abs(corr[np.triu_indices(20, 1)]).max() < 4.5 / np.sqrt(n)
    lag = [np.corrcoef(row[:-1], row[1:])[0, 1] for row in u]
    assert np.abs(lag).max() < 4.5 / np.sqrt(n)
    x = (u[0] * 2.0 ** 32).astype(np.int64)
    bits = np.array([((x >> b) & 1).mean() for b in range(32)])
    assert np.abs(bits - 0.5).max() < 4.5 * np.sqrt(0.25 / n)
    # Neighbouring seeds at the same counter.
    many = JobStreams(range(40_000), CPU).uniform(np.arange(40_000), 1)[:, 0].numpy()
    assert abs(np.corrcoef(many[:-1], many[1:])[0, 1]) < 4.5 / np.sqrt(40_000)


def test_poisson_counts_have_poisson_moments():
    streams = JobStreams([11], CPU)
    k = streams.poisson1(streams.uniform([0], 200_000)[0]).double().numpy()
    assert abs(k.mean() - 1) < 0.01 and abs(k.var() - 1) < 0.02
    share_zero = (k == 0).mean()
    assert abs(share_zero - np.exp(-1)) < 0.005
    assert k.min() == 0 and k.max() <= 15


def test_planned_draws_are_the_numbers_the_calls_would_draw():
    lazy, planned = JobStreams([1, 2, 3], CPU), JobStreams([1, 2, 3], CPU)
    lazy.uniform([1], 4)
    planned.uniform([1], 4)
    draws = PlannedDraws(planned)
    places = [draws.take([0, 2], 6), draws.take([2, 2, 0], 2), draws.take([0, 0, 2], 2)]
    inputs = HostInputs()
    uniforms = draws.plan(inputs)
    for _ in range(2):  # a plan runs again and again: each run takes the next numbers
        expected = [lazy.uniform([0, 2], 6), lazy.uniform([2, 2, 0], 2),
                    lazy.uniform([0, 0, 2], 2)]
        u = uniforms(torch.as_tensor(inputs.fill()))
        for at, want in zip(places, expected, strict=True):
            assert torch.equal(u[at].view(want.shape), want)
        assert planned.state() == lazy.state()
    assert u.numel() == draws.size == 12 + 6 + 6


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_the_same_numbers_on_cuda():
    cpu, cuda = JobStreams([4, 8], CPU), JobStreams([4, 8], torch.device("cuda"))
    assert torch.equal(cpu.uniform([1, 0, 1], 300), cuda.uniform([1, 0, 1], 300).cpu())
    u = cpu.uniform_flat([0], [1000])
    assert torch.equal(cpu.poisson1(u), cuda.poisson1(u.cuda()).cpu())


def test_host_draws_are_the_device_draws_and_advance_the_same_counters():
    """`uniform_flat_host` (numpy) gives the bits `uniform_flat` (torch) gives, and
    Poisson(1) counts of them agree, so the bootstrap multiplicities drawn on the host are
    the ones a draw on the device would give."""
    seeds = [3, 1 << 40, 12345]
    device, host = JobStreams(seeds, CPU), JobStreams(seeds, CPU)
    device.uniform([1], 1 << 20)  # counters of different sizes, one past 2^20
    host.uniform([1], 1 << 20)
    for jobs, counts in (([0, 1, 2], [5, 0, 7]), ([2, 2, 0], [3, 4, 1000])):
        a = device.uniform_flat(jobs, counts).numpy()
        b = host.uniform_flat_host(jobs, counts)
        assert b.dtype == np.float64 and np.array_equal(a, b)
        assert np.array_equal(device.poisson1(torch.as_tensor(a)).numpy(), host.poisson1(b))
        assert device.state() == host.state()
    # The CDF's own values land where bucketize puts them (right: CDF[i] -> i + 1).
    cdf = torch.as_tensor(np.r_[0.0, np.nextafter(0.36787944117144233, 0), 0.36787944117144233,
                                0.7357588823428847, 0.9999999])
    assert np.array_equal(device.poisson1(cdf).numpy(), host.poisson1(cdf.numpy()))
