"""Packed jobs (workers/pack.py): a job run in a pack writes what it writes alone.

On the CPU backend with the CPU learner that is exact: the pack's batched physics, policy,
signals and learner updates compute, job by job, the numbers of the job's own process
(bit-identical Parquet), for K = 1 and for a pack of jobs that differ in policy (FT with
its goal critic among them), seed, humans and t_R. A job that fails in a pack is failed
alone. The Warp backend (on Warp's CPU device) is checked for agreement of outcomes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from workers.fleet import run_job
from workers.pack import pack_group, run_pack

SMALL_LEARNER = {"hidden": 32, "critic_hidden": 32, "batch": 32, "pretrain_steps": 20,
                 "human_capacity": 64}
STEPS = 50
# (policy, seed, humans, t_R): jobs that differ in everything a pack allows.
JOBS = [("asa", 3, 2, 5), ("ft", 4, 2, 5), ("fd", 5, 3, 2)]


def spec(policy: str, seed: int, humans: int, t_R: int, out: Path, **extra) -> dict:
    # FT's job also writes signals.json (its recorder runs where its policy runs).
    return {"task": "ball_balance", "network": "mixed_scarce", "policy": policy,
            "seed": seed, "n_robots": 6, "n_humans": humans, "t_R": t_R, "steps": STEPS,
            "threads": 1, "progress": False, "job_id": f"{policy}-s{seed}",
            "overrides": {"learner": SMALL_LEARNER}, "out_dir": str(out),
            "signals": policy == "ft", **extra}


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Each job alone, the three as one pack, the same pack again, and the pack with its
    allocation on two worker processes."""
    root = tmp_path_factory.mktemp("pack")
    for job in JOBS:
        run_job(spec(*job, root / "alone" / job[0]))
    results = {}
    for name, workers in (("pack", 0), ("again", 0), ("pooled", 2)):
        results[name] = run_pack([spec(*job, root / name / job[0]) for job in JOBS],
                                 allocation_workers=workers)
    return root, results


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pack", "pooled"])
def test_packed_jobs_write_what_they_write_alone(runs, name):
    root, results = runs
    assert [r["ok"] for r in results[name]] == [True, True, True]
    for (policy, seed, *_), result in zip(JOBS, results[name], strict=True):
        alone, packed = root / "alone" / policy, root / name / policy
        assert result["job_id"] == f"{policy}-s{seed}"
        # Bit for bit: the whole fleet history of the job, learning included.
        assert sha(packed / "timeseries.parquet") == sha(alone / "timeseries.parquet")
        a = json.loads((alone / "summary.json").read_text())
        b = json.loads((packed / "summary.json").read_text())
        assert b["final"] == a["final"] and b["job_id"] == a["job_id"]
        assert b["spec"] == {**a["spec"], "out_dir": str(packed)}
        assert b["learner_config"] == a["learner_config"]
        assert b["signal_shares"] == a["signal_shares"] and b["signal_shares"]
        assert set(b) == set(a)  # the same summary fields as a single job's
        assert (a["pack"]["jobs"], b["pack"]["jobs"]) == (1, 3)
        assert a["pack"]["gpu_peak_gib"] is None  # CPU learners
        if policy == "ft":
            assert sha(packed / "signals.json") == sha(alone / "signals.json")
        # The replay's robots share their consecutive transitions' observations: the
        # critic's 20,000 pretraining transitions take two each, the fleet's about one.
        replay = b["replay"]
        assert replay == a["replay"]
        fleet = replay["transitions"] - 20_000
        fresh = replay["observations"] - 2 * 20_000 - fleet  # first observations stored
        assert fleet > 0 and 0 <= fresh < 0.5 * fleet, replay
        frame = pd.read_parquet(packed / "timeseries.parquet")
        assert len(frame) == STEPS and frame["cum_human_effort"].iat[-1] > 0


@pytest.mark.slow
def test_same_pack_twice_gives_identical_files(runs):
    root, _ = runs
    for policy, *_ in JOBS:
        for name in ("timeseries.parquet",):
            assert sha(root / "pack" / policy / name) == sha(root / "again" / policy / name)


@pytest.mark.slow
def test_pack_of_one_is_the_job(runs, tmp_path):
    root, _ = runs
    (result,) = run_pack([spec(*JOBS[1], tmp_path / "ft")])
    assert result["ok"]
    assert sha(tmp_path / "ft" / "timeseries.parquet") == sha(
        root / "alone" / "ft" / "timeseries.parquet")


def break_fd_at_step_20(monkeypatch, action) -> None:
    """Make the fd job's policy call `action()` (raise, exit) when it first allocates at
    step 20 or later (it is called on steps with a free human)."""
    import workers.pack as pack

    class Breaking(pack.JobParts):
        def __init__(self, job_spec):
            super().__init__(job_spec)
            if self.spec["policy"] == "fd":
                inner = self.allocator

                class Broken:
                    def allocate(self, signals, assignment, connect):
                        if signals.t >= 20:
                            action()
                        return inner.allocate(signals, assignment, connect)

                self.allocator = Broken()

    monkeypatch.setattr(pack, "JobParts", Breaking)


@pytest.mark.slow
@pytest.mark.parametrize("workers", [0, 2])
def test_a_failing_job_fails_alone(runs, tmp_path, monkeypatch, workers):
    """One job's policy raises at step 20 and another job's spec is invalid: both are
    recorded failed, the third finishes with the files it writes alone (allocation in the
    pack's process, or on two workers)."""
    root, _ = runs

    def explode():
        raise RuntimeError("policy exploded at step 20")

    break_fd_at_step_20(monkeypatch, explode)
    bad_spec = spec("asa", 9, 2, 5, tmp_path / "bad", n_humans=99)  # more humans than robots
    specs = [spec(*JOBS[0], tmp_path / "asa"), bad_spec, spec(*JOBS[2], tmp_path / "fd")]
    results = run_pack(specs, allocation_workers=workers)
    assert [r["ok"] for r in results] == [True, False, False]
    assert "n_humans" in results[1]["traceback"]
    assert "policy exploded at step 20" in results[2]["traceback"]
    assert not (tmp_path / "fd" / "summary.json").exists()
    assert sha(tmp_path / "asa" / "timeseries.parquet") == sha(
        root / "alone" / "asa" / "timeseries.parquet")


@pytest.mark.slow
def test_a_dead_allocation_worker_fails_only_its_jobs(runs, tmp_path, monkeypatch):
    """The worker allocating job 2 exits at step 20 (as a crash or the OOM killer would end
    it): job 2 is recorded failed with the worker's exit code; jobs 0 and 1, on the other
    worker, finish with the files they write alone. The two workers are the jobs' own
    setting, as a sweep sets it for a pack."""
    import os

    root, _ = runs
    break_fd_at_step_20(monkeypatch, lambda: os._exit(3))
    results = run_pack([{**spec(*job, tmp_path / job[0]), "allocation_workers": 2}
                        for job in JOBS])
    assert [r["ok"] for r in results] == [True, True, False]
    assert "exited (code 3)" in results[2]["traceback"]
    for policy in ("asa", "ft"):
        assert sha(tmp_path / policy / "timeseries.parquet") == sha(
            root / "alone" / policy / "timeseries.parquet")


def test_pack_group_separates_what_cannot_share_a_pack(tmp_path):
    base = spec("asa", 0, 2, 5, tmp_path)
    same = [base, {**base, "policy": "ft", "seed": 3, "n_humans": 4, "t_R": 1},
            {**base, "overrides": {"learner": {**SMALL_LEARNER, "gamma_risk": 0.7}}}]
    assert len({pack_group(s) for s in same}) == 1
    apart = [{**base, "n_robots": 7}, {**base, "steps": 60}, {**base, "backend": "gpu"},
             {**base, "overrides": {"learner": {**SMALL_LEARNER, "hidden": 16}}}]
    assert all(pack_group(s) != pack_group(base) for s in apart)
    with pytest.raises(ValueError, match="share"):
        run_pack([base, apart[0]])


def test_pack_group_separates_precisions_as_they_stand_on_the_device(tmp_path):
    base = spec("asa", 0, 2, 5, tmp_path)
    cuda = {**base, "device": "cuda"}
    # auto is tf32 on CUDA and float32 on the CPU: the same pack as those written out.
    assert pack_group(cuda) == pack_group({**cuda, "precision": "tf32"})
    assert pack_group(base) == pack_group({**base, "precision": "float32"})
    groups = {pack_group(cuda), pack_group({**cuda, "precision": "float32"}),
              pack_group({**cuda, "precision": "bfloat16"}), pack_group(base),
              pack_group({**base, "precision": "bfloat16"})}
    assert len(groups) == 5
    with pytest.raises(ValueError, match="share"):
        run_pack([base, {**base, "precision": "bfloat16"}])


def test_packed_env_resets_each_job_from_its_own_seed():
    """The physics of a job's worlds in a pack is the physics of its own env, exactly."""
    from tasks import make_task
    from tasks.packed_env import make_packed_task

    seeds, n = [11, 12, 13], 4
    alone = [make_task("ball_balance", n, seed=s, nthread=1) for s in seeds]
    packed = make_packed_task("ball_balance", n, seeds, nthread=1)
    rng = np.random.default_rng(0)
    obs = packed.reset(None)
    for j, env in enumerate(alone):
        assert np.array_equal(env.reset(None), obs[j * n:(j + 1) * n])
    for _ in range(60):
        actions = rng.uniform(-1, 1, size=(3 * n, 3))
        step = packed.step(actions)
        done = step.done | step.violation
        obs = packed.reset(done) if done.any() else step.obs
        for j, env in enumerate(alone):
            rows = slice(j * n, (j + 1) * n)
            single = env.step(actions[rows])
            assert np.array_equal(single.obs, step.obs[rows])
            assert np.array_equal(single.reward, step.reward[rows])
            single_obs = env.reset(done[rows]) if done[rows].any() else single.obs
            assert np.array_equal(single_obs, obs[rows])


def assert_signals_match(packed, singles, goals, obs: np.ndarray, n: int) -> None:
    """The pack's actions, uncertainty, risk and goal risk at obs (K*N, D) equal, bit for
    bit, what each job's own learner gives at its N rows."""
    obs = obs.astype(np.float32)
    actions, uncertainty, actions_t = packed.act(obs)
    risk, goal_risk = packed.signals(obs, actions_t)
    for j, learner in enumerate(singles):
        rows = slice(j * n, (j + 1) * n)
        act_j, u_j = learner.act(obs[rows])
        assert np.array_equal(actions[rows], act_j) and np.array_equal(uncertainty[rows], u_j)
        assert np.array_equal(risk[rows], learner.risk(obs[rows], act_j))
        if goals[j]:
            assert np.array_equal(goal_risk[j], learner.goal_risk(obs[rows], act_j))
    # The fleet step's one call (one copy back from the device) gives the same numbers.
    fused = packed.act_and_signals(obs)
    assert fused[0].dtype == np.float32 and np.array_equal(fused[0], actions)
    assert np.array_equal(fused[1], uncertainty) and np.array_equal(fused[2], risk)
    assert fused[3].keys() == goal_risk.keys()
    assert all(np.array_equal(fused[3][j], goal_risk[j]) for j in goal_risk)


def test_packed_learner_matches_the_jobs_learners():
    """Act, risk, goal risk and every update of a mixed pack of three equal each job's own
    learner (a pack of one, seen through `Learner`)."""
    from workers.learner import Learner, LearnerConfig
    from workers.pack_learner import PackedLearner

    cfg = LearnerConfig(hidden=16, critic_hidden=16, batch=16, pretrain_steps=3,
                        critic_pretrain_steps=2, human_capacity=8)
    d, a, n = 24, 3, 5
    low, high = -np.ones(a, np.float32), np.ones(a, np.float32)
    rng = np.random.default_rng(1)
    seeds, goals = [1, 2, 3], [False, True, False]
    configs = [cfg, cfg.model_copy(update={"gamma_risk": 0.8}), cfg]
    singles = [Learner(d, a, low, high, c, seed=s, goal_critic=g)
               for c, s, g in zip(configs, seeds, goals, strict=True)]
    packed = PackedLearner(d, a, low, high, configs, seeds, goals)
    demo = rng.normal(size=(40, d)).astype(np.float32), rng.uniform(-1, 1, (40, a))
    noisy = (rng.normal(size=(30, d)), rng.uniform(-1, 1, (30, a)), rng.random(30) < 0.2,
             rng.normal(size=(30, d)), rng.random(30) < 0.1, rng.random(30) < 0.2)
    for learner in singles:
        learner.pretrain(*demo)
        learner.pretrain_critic(*noisy)
    packed.pretrain(*demo)
    packed.pretrain_critic(*noisy)

    def check() -> None:
        assert_signals_match(packed, singles, goals, rng.normal(size=(3 * n, d)), n)

    check()
    for step in range(4):
        counts = [3, 0, 5] if step == 0 else [2, 4, 3]  # job 1 passes the gate later
        jobs = [j for j, c in enumerate(counts) if c]
        ho = rng.normal(size=(sum(counts), d)).astype(np.float32)
        ha = rng.uniform(-1, 1, (sum(counts), a)).astype(np.float32)
        packed.add_human_data(jobs, [counts[j] for j in jobs], ho, ha)
        edges = np.cumsum([0] + [counts[j] for j in jobs])
        for i, j in enumerate(jobs):
            singles[j].add_human_data(ho[edges[i]:edges[i + 1]], ha[edges[i]:edges[i + 1]])
        k = 7
        t = (rng.normal(size=(3 * k, d)), rng.uniform(-1, 1, (3 * k, a)),
             rng.random(3 * k) < 0.2, rng.normal(size=(3 * k, d)), rng.random(3 * k) < 0.1,
             rng.random(3 * k) < 0.2)
        packed.add_transitions(np.arange(3), np.full(3, k), *t)
        for j, learner in enumerate(singles):
            learner.add_transitions(*(x[j * k:(j + 1) * k] for x in t))
        trained = packed.update()
        assert list(trained) == [learner.update() for learner in singles]
        check()


def _trained_outputs(precision: str, jobs: list[int], device: str) -> list[tuple]:
    """Actions, uncertainty and risk of a pack of the seeds `jobs` (one job: alone) on
    `device` after pretraining and 6 updates on fixed data, per job."""
    from workers.learner import LearnerConfig
    from workers.pack_learner import PackedLearner

    cfg = LearnerConfig(hidden=64, critic_hidden=64, batch=32, pretrain_steps=20,
                        critic_pretrain_steps=10, precision=precision)
    d, a, n, k = 24, 3, 8, 40
    rng = np.random.default_rng(7)
    demo = rng.normal(size=(200, d)).astype(np.float32), rng.uniform(-1, 1, (200, a))
    noisy = (rng.normal(size=(100, d)), rng.uniform(-1, 1, (100, a)), rng.random(100) < 0.2,
             rng.normal(size=(100, d)), rng.random(100) < 0.1, rng.random(100) < 0.2)
    human = rng.normal(size=(6, 3 * 20, d)).astype(np.float32), rng.uniform(-1, 1, (6, 60, a))
    trans = [(rng.normal(size=(3 * k, d)), rng.uniform(-1, 1, (3 * k, a)),
              rng.random(3 * k) < 0.2, rng.normal(size=(3 * k, d)), rng.random(3 * k) < 0.1,
              rng.random(3 * k) < 0.2) for _ in range(6)]
    obs = rng.normal(size=(3 * n, d)).astype(np.float32)
    low, high = -np.ones(a, np.float32), np.ones(a, np.float32)
    packed = PackedLearner(d, a, low, high, [cfg] * len(jobs), jobs, [False] * len(jobs),
                           device=device)
    packed.pretrain(*demo)
    packed.pretrain_critic(*noisy)
    rows = [slice(20 * j, 20 * (j + 1)) for j in jobs]
    for step in range(6):
        packed.add_human_data(list(range(len(jobs))), [20] * len(jobs),
                              np.concatenate([human[0][step][r] for r in rows]),
                              np.concatenate([human[1][step][r] for r in rows]))
        t = trans[step]
        packed.add_transitions(np.arange(len(jobs)), np.full(len(jobs), k),
                               *(np.concatenate([x[j * k:(j + 1) * k] for j in jobs])
                                 for x in t))
        packed.update()
    x = np.concatenate([obs[j * n:(j + 1) * n] for j in jobs])
    actions, uncertainty, actions_t = packed.act(x)
    risk, _ = packed.signals(x, actions_t)
    return [(actions[i * n:(i + 1) * n], uncertainty[i * n:(i + 1) * n], risk[i * n:(i + 1) * n])
            for i in range(len(jobs))]


@pytest.mark.skipif(not __import__("torch").cuda.is_available(), reason="needs CUDA")
def test_tf32_pack_agrees_with_the_jobs_alone_on_cuda_and_float32_is_unchanged():
    """On CUDA a TF32 pack of three and each job alone (TF32 too) agree to relative 1e-2
    (absolute 1e-3) on actions, uncertainty and risk after pretraining and 6 updates; TF32
    is not bit-exact there, as batched and single matmuls tile differently. A float32
    learner built after a TF32 one computes as one built before any (IEEE matmuls again)."""
    import torch

    before = _trained_outputs("float32", [0], "cuda")
    packed = _trained_outputs("tf32", [0, 1, 2], "cuda")
    assert torch.backends.cuda.matmul.fp32_precision == "tf32"
    for j in range(3):
        (alone,) = _trained_outputs("tf32", [j], "cuda")
        for got, want in zip(packed[j], alone, strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-2, atol=1e-3)
    after = _trained_outputs("float32", [0], "cuda")
    assert torch.backends.cuda.matmul.fp32_precision == "ieee"
    for got, want in zip(after[0], before[0], strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    # TF32 computes other digits than float32 (it is in use), within the tolerance.
    assert any(not np.array_equal(x, y) for x, y in zip(packed[0], before[0], strict=True))


def test_trained_outputs_of_a_cpu_pack_equal_the_jobs_alone():
    # The CUDA test's scenario on the CPU in float32: packed equals alone bit for bit.
    packed = _trained_outputs("float32", [0, 1, 2], "cpu")
    for j in range(3):
        (alone,) = _trained_outputs("float32", [j], "cpu")
        assert all(np.array_equal(x, y) for x, y in zip(packed[j], alone, strict=True))


@pytest.mark.parametrize("robots", [5, 6, 7])
def test_packed_signals_match_the_jobs_learners_at_any_robot_count(robots):
    """Risk and goal risk are sigmoids, actions tanhs: on the CPU an elementwise kernel can
    give an element 1 ulp more or less by where it falls in the tensor, so the pack applies
    them job by job. 100 random states per robot count; before that, 1 ulp differed in 41% of
    risk calls at 6 robots."""
    from workers.learner import Learner, LearnerConfig
    from workers.pack_learner import PackedLearner

    cfg = LearnerConfig(hidden=32, critic_hidden=32)
    d, a = 24, 3
    low, high = -np.ones(a, np.float32), np.ones(a, np.float32)
    seeds, goals = [1, 2, 3], [False, True, False]
    singles = [Learner(d, a, low, high, cfg, seed=s, goal_critic=g)
               for s, g in zip(seeds, goals, strict=True)]
    packed = PackedLearner(d, a, low, high, [cfg] * 3, seeds, goals)
    rng = np.random.default_rng(robots)
    n = robots
    for _ in range(100):
        assert_signals_match(packed, singles, goals, rng.normal(size=(3 * n, d)), n)


@pytest.mark.slow
def test_warp_backend_pack_agrees_with_jobs_alone(tmp_path):
    """The GPU path (MuJoCo Warp, here on Warp's CPU device, as CI runs it): the pack's
    K x N worlds in one Warp data give each job its own outcome. On Warp's CPU device that
    is exact; on CUDA, contact order and the batched kernels leave float32 rounding."""
    pytest.importorskip("mujoco_warp")
    jobs = JOBS[:2]
    for job in jobs:
        run_job(spec(*job, tmp_path / "alone" / job[0], backend="gpu", steps=20))
    results = run_pack([spec(*job, tmp_path / "pack" / job[0], backend="gpu", steps=20)
                        for job in jobs])
    assert all(r["ok"] for r in results)
    for policy, *_ in jobs:
        alone = pd.read_parquet(tmp_path / "alone" / policy / "timeseries.parquet")
        packed = pd.read_parquet(tmp_path / "pack" / policy / "timeseries.parquet")
        pd.testing.assert_frame_equal(packed, alone)
