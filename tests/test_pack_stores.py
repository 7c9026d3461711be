"""The stacked stores of a pack (workers/pack_stores.py): bootstrap lists follow their
scheme and batches come from them, per job; replay rings keep the newest rows and
oversample events, per job."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from workers.job_streams import JobStreams
from workers.pack_stores import PackedBootstrap, PackedReplay

CPU = torch.device("cpu")


def test_bootstrap_lists_follow_the_scheme_and_batches_come_from_them():
    e, n = 5, 20_000
    for scheme, mean_multiplicity in (("poisson", 1.0), ("bernoulli", 0.5)):
        data = PackedBootstrap(2, e, 1, 1, scheme, JobStreams([0, 1], CPU), CPU, capacity=16)
        rows = torch.arange(n, dtype=torch.float32)[:, None]
        for chunk in (slice(0, 7000), slice(7000, 7001), slice(7001, n)):  # grows from 16
            k = chunk.stop - chunk.start
            data.add([0, 1], torch.cat([rows[chunk], rows[chunk] + n]),
                     torch.cat([-rows[chunk], -rows[chunk] - n]), [k, k])
        counts = data.member_count.double().view(2, e) / n
        assert torch.allclose(counts, torch.full((2, e), mean_multiplicity,
                                                 dtype=torch.float64), atol=0.02)
        distinct_share = 1 - np.exp(-1) if scheme == "poisson" else 0.5
        slots = data.member_index.shape[1]
        for lst in range(2 * e):
            index = data.member_index[lst, :data.member_count[lst]]
            assert int(index.min()) >= 0 and int(index.max()) < n
            assert abs(index.unique().numel() / n - distinct_share) < 0.02
        obs, act = data.sample([0, 1], 4000)
        assert obs.shape == (2, e, 4000, 1) and torch.equal(act, -obs)
        for j in range(2):
            for m in range(e):
                lst = j * e + m
                own = set((data.member_index.view(-1)[lst * slots:lst * slots + int(
                    data.member_count[lst])] + j * n).tolist())
                assert set(obs[j, m, :, 0].long().tolist()) <= own
        # The two jobs' lists differ (their own streams), members' lists too.
        assert not torch.equal(data.member_count[:e], data.member_count[e:])
        if scheme == "bernoulli":  # a member holds each sample at most once
            index = data.member_index[0, :data.member_count[0]]
            assert index.unique().numel() == index.numel()


def test_replay_rings_keep_the_newest_rows_and_oversample_events():
    replay = PackedReplay(2, 1, 1, capacity=10, event_capacity=4, device=CPU)
    ids = torch.arange(15, dtype=torch.float32)[:, None]
    violation = (torch.arange(15) % 5 == 0).float().numpy()  # rows 0, 5, 10
    obs = torch.cat([ids, ids + 1000])
    flags = np.concatenate([violation, np.zeros(15)])  # job 1 never violates
    replay.add(np.array([0, 1]), np.array([15, 15]), obs, obs, flags, obs + 100, flags,
               np.zeros(30))
    assert replay.all.size.tolist() == [10, 10]
    assert replay.events["violation"].size.tolist() == [3, 0]
    assert sorted(replay.all.gather(torch.arange(10))[:, 0].tolist()) == list(range(5, 15))
    streams = JobStreams([0, 1], CPU)
    batch = replay.sample([0, 1], [False, False], [0.25, 0.25], 400, streams)  # violations
    assert batch.shape == (2, 400, 6)  # obs, act, next_obs, violation, done, success
    torch.testing.assert_close(batch[:, :, 2], batch[:, :, 0] + 100)  # next_obs
    assert set(batch[0, :100, 0].tolist()) <= {0.0, 5.0, 10.0}
    assert batch[0, :100, 3].eq(1).all()  # the violation flag
    assert 0.05 < float(batch[0, 100:, 3].mean()) < 0.4  # rows 5, 10 of the 10 kept
    assert set(batch[1, :, 0].tolist()) <= set(range(1005, 1015))  # none held: uniform
    assert streams.state() == [400, 400]


def _transitions(rng, robots: int, steps: int, d: int = 3):
    """A fleet's transitions, (robots, obs, next_obs, continues) a step: each step some
    robots act; a robot's obs is its last next_obs (it continues) unless it was reset (done)
    or did not act the step before."""
    state = rng.normal(size=(robots, d)).astype(np.float32)
    acted = np.zeros(robots, dtype=bool)
    out = []
    for _ in range(steps):
        acting = rng.random(robots) < 0.8
        fresh = ~acted & acting
        state[fresh] = rng.normal(size=(int(fresh.sum()), d))  # a reset or a human's spell
        ids = np.flatnonzero(acting)
        nxt = (state[ids] + 0.1).astype(np.float32)
        done = rng.random(ids.size) < 0.05
        out.append((ids, state[ids].copy(), nxt, acted[ids].copy()))
        state[ids] = nxt
        acted[:] = False
        acted[ids[~done]] = True  # a done robot resets: its next obs is new
    return out


@pytest.mark.parametrize("grows", [True, False])
def test_transition_store_gives_back_whole_rows_and_shares_continuing_observations(grows):
    """Transitions added with their robots come back as the whole rows they were (obs, act,
    next_obs, flags), bit for bit; where the store grows, a transition that starts from its
    robot's last next_obs adds one observation, not two (and the store grows past its
    first rows when needed); where it wraps, the newest `capacity` transitions stay."""
    from workers.pack_stores import TransitionStore

    rng = np.random.default_rng(0)
    robots, d, a = 6, 3, 2
    steps = _transitions(rng, robots, 40, d)
    total = sum(ids.size for ids, *_ in steps)
    cap = total if grows else 50
    store = TransitionStore(2, cap, d, a, CPU, grows=grows, robots=robots if grows else 0)
    first_rows = store.states.capacity
    whole = []
    for ids, obs, nxt, _ in steps:
        counts = np.array([ids.size, 1])  # job 1: one transition a step, no robots
        o = np.concatenate([obs, obs[:1] + 7]).astype(np.float32)
        n_ = np.concatenate([nxt, nxt[:1] + 7]).astype(np.float32)
        tail = rng.normal(size=(ids.size + 1, a + 3)).astype(np.float32)
        store.add(np.array([0, 1]), counts, torch.from_numpy(o), torch.from_numpy(tail),
                  torch.from_numpy(n_), np.r_[ids, 0] if grows else None, o, n_)
        whole.append(np.concatenate([o, tail[:, :a], n_, tail[:, a:]], axis=1))
    rows = np.concatenate([w[:-1] for w in whole])  # job 0's
    rows_1 = np.stack([w[-1] for w in whole])  # job 1's, one a step
    held = int(store.size[0])
    got = store.gather(torch.arange(held)).numpy() if grows else None
    if grows:
        assert held == total and np.array_equal(got, rows)
        continuing = sum(int(c.sum()) for *_, c in steps)
        assert continuing > total / 2
        assert store.states.size[0] == 2 * total - continuing  # one observation each
        job_1 = store.gather(cap + torch.arange(len(steps))).numpy()
        assert np.array_equal(job_1, rows_1)
    else:
        assert held == cap and store.states.size[0] == 2 * cap
        newest = rows[-cap:]
        order = (np.arange(cap) + store.tail.next[0]) % cap  # oldest first
        assert np.array_equal(store.gather(torch.as_tensor(order)).numpy(), newest)
    assert store.states.capacity >= first_rows


def test_a_ring_in_step_reuses_the_placement_and_another_ring_cannot():
    """Two rings of one capacity fed the same jobs and counts: the second, given the first's
    placement, writes exactly where it would have alone (also past a wrap and when a job
    adds more rows than its ring holds); a ring of another capacity or write position
    refuses it."""
    from workers.pack_stores import PackedRings

    dev = torch.device("cpu")
    first, second, alone = (PackedRings(3, 5, 2, dev) for _ in range(3))
    rng = np.random.default_rng(0)
    for counts in ([2, 0, 3], [4, 1, 0], [7, 2, 1], [1, 1, 1]):
        counts = np.asarray(counts)
        jobs = np.flatnonzero(counts)
        rows = torch.as_tensor(rng.normal(size=(int(counts.sum()), 2)), dtype=torch.float32)
        placed = first.add(jobs, counts[jobs], rows)
        second.add(jobs, counts[jobs], rows * 2, placed)
        alone.add(jobs, counts[jobs], rows * 2)
        assert np.array_equal(second.next, alone.next) and np.array_equal(second.size, alone.size)
        for j in range(3):  # the rows written so far (the rest of a ring is unset)
            assert torch.equal(second.data[j, :alone.size[j]], alone.data[j, :alone.size[j]])
    other = PackedRings(3, 6, 2, dev)
    one = np.array([0]), np.array([1]), torch.zeros(1, 2)
    with pytest.raises(ValueError, match="another ring's placement"):
        other.add(*one, first.add(*one))  # another capacity
    first.add(*one)
    with pytest.raises(ValueError, match="another ring's placement"):
        alone.add(*one, first.add(*one))  # two adds behind `first`
