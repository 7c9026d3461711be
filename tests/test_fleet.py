"""The fleet loop (rules.md#fleet-step) on tiny scripted fleets (a pack of one job), and a short
real job twice."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pandas as pd
import pytest

from tasks.base import TaskStep
from workers.allocation import make_policy
from workers.assignment import StepEffort
from workers.fleet import run_job
from workers.learner import LearnerConfig
from workers.metrics import MetricsRecorder
from workers.networks import make_network
from workers.pack import fleet_loop
from workers.pack_allocation import InProcessAllocation
from workers.pack_learner import PackedLearner
from workers.timing import Timer

OBS, ACT = 3, 2


class ScriptedEnv:
    """N worlds whose violations happen at scripted (robot, step) pairs; episodes never end.

    Records the actions each step received, so tests can see idle (zero) and expert actions.
    """

    def __init__(self, n: int, violate_at: dict[int, int] | None = None,
                 reward: np.ndarray | None = None) -> None:
        self.n, self.obs_dim, self.act_dim = n, OBS, ACT
        self.reward = np.ones(n) if reward is None else np.asarray(reward, dtype=np.float64)
        self.action_low, self.action_high = -np.ones(ACT, np.float32), np.ones(ACT, np.float32)
        self.violate_at = violate_at or {}
        self.t = 0
        self.violation = np.zeros(n, dtype=bool)
        self.actions: list[np.ndarray] = []
        self.resets: list[np.ndarray] = []

    def _obs(self) -> np.ndarray:
        base = np.arange(self.n, dtype=np.float32)[:, None] + 1.0
        return np.hstack([base, np.full((self.n, 1), self.t, np.float32),
                          self.violation[:, None].astype(np.float32)])

    def reset(self, mask: np.ndarray | None) -> np.ndarray:
        mask = np.ones(self.n, bool) if mask is None else mask
        self.resets.append(mask.copy())
        self.violation[mask] = False
        return self._obs()

    def step(self, actions: np.ndarray) -> TaskStep:
        self.actions.append(actions.copy())
        for robot, when in self.violate_at.items():
            if when == self.t:
                self.violation[robot] = True
        self.t += 1
        zeros = np.zeros(self.n, dtype=bool)
        return TaskStep(self._obs(), self.reward.copy(), self.violation.copy(), zeros, zeros)


class CountingExpert:
    """Expert supervisor that returns a fixed action and counts the states it labelled."""

    def __init__(self) -> None:
        self.labelled = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.labelled += len(obs)
        return np.full((len(obs), ACT), 0.5, np.float32)


def tiny_learner(seed: int = 0) -> PackedLearner:
    """The learner of one job (the engine's learner with K = 1)."""
    config = LearnerConfig(members=2, hidden=8, critic_hidden=8, batch=4, pretrain_steps=0,
                           critic_pretrain_steps=0, replay_capacity=4096, event_capacity=512,
                           human_capacity=64, normalize_obs=False)
    return PackedLearner(OBS, ACT, -np.ones(ACT), np.ones(ACT), [config], [seed], [False])


def only_violators(n: int, humans: int, steps: int):
    """fd with signals thresholded away: only violating robots (after t_W = 0) get listed."""
    return make_policy("fd", {"u_thresh": 1e9, "r_thresh": 1e9, "t_W": 0}, n, humans,
                       np.ones(n), np.random.default_rng(0), steps)


def run(env, learner, policy, humans, steps, *, t_T=1, t_R=3, t_B=5, network=None,
        expert=None, on_end_step=None):
    """The engine's loop on one job of `env.n` robots; returns (its frame, the expert).
    on_end_step(held (N,) bool, effort StepEffort): called as each step's assignment closes."""
    from types import SimpleNamespace

    network = network or make_network("always", env.n, seed=0, total_steps=steps)
    expert = expert or CountingExpert()
    job = SimpleNamespace(spec={"n_humans": humans, "t_T": t_T, "t_B": t_B}, policy=policy,
                          allocator=policy, hyper={}, every_step=False, network=network,
                          link_rng=np.random.default_rng(1), uses_goal=False)
    allocation = InProcessAllocation([job], env.n)
    if on_end_step is not None:
        pack, close = allocation.pack, allocation.pack.end_step

        def end_step(jobs):
            efforts = close(jobs)
            on_end_step(pack.holder[0] >= 0, StepEffort(*(int(x) for x in efforts[0])))
            return efforts

        pack.end_step = end_step
    recorder = MetricsRecorder(steps, n_humans=humans, n_robots=env.n)
    errors: dict[int, str] = {}
    alive = np.ones(1, dtype=bool)
    fleet_loop(env, env.reset(None), expert, learner, allocation, recorder,
               np.full(env.n, t_R, dtype=np.int64), steps, ["scripted"], alive,
               errors.__setitem__, Timer(), lambda t, trained: None)
    assert alive[0], errors
    return recorder.to_frame(), expert


def test_hard_reset_costs_t_R_idle_steps_and_no_data():
    env = ScriptedEnv(2, violate_at={0: 3})
    learner = tiny_learner()
    frame, expert = run(env, learner, only_violators(2, 1, 12), humans=1, steps=12, t_R=3)
    # Violation during step 3's physics; the human comes at step 4 -> hard reset.
    assert frame["violations"].tolist()[3] == 1 and frame["cum_violations"].iat[-1] == 1
    assert frame["hard_resets"].tolist() == [0, 0, 0, 0, 1] + [0] * 7
    assert frame["idle"].tolist() == [0, 0, 0, 0, 1, 1, 1] + [0] * 5
    # Robot 0 idled with zero actions for exactly t_R steps, then reset once.
    zero = [bool(np.all(a[0] == 0)) for a in env.actions]
    assert zero[4:7] == [True, True, True] and not zero[7]
    assert [bool(r[0]) for r in env.resets[1:]] == [True] and not env.resets[1][1]
    # The human held it through the hard reset (keep rule), then was free: effort 3.
    assert frame["human_effort"].tolist() == [0, 0, 0, 0, 1, 1, 1] + [0] * 5
    assert expert.labelled == 0 and learner.human.size[0] == 0


def test_violating_robot_waits_idle_until_a_human_comes():
    env = ScriptedEnv(3, violate_at={1: 0})
    frame, _ = run(env, tiny_learner(), only_violators(3, 0, 6), humans=0, steps=6)
    assert frame["idle"].tolist() == [0, 1, 1, 1, 1, 1]
    assert all(np.all(a[1] == 0) for a in env.actions[1:])
    assert frame["cum_hard_resets"].iat[-1] == 0


def test_reward_sums_over_all_robots_idle_ones_included():
    """rules.md#rohe-reward / Eq. 3: rohe_reward's reward is the sum over all robots, also
    those idling (robots 1 and 2 violate at steps 0 and 2; the one human keeps failing on
    robot 1's dead link, so both wait idle)."""
    from workers.metrics import rohe_reward

    n, steps = 4, 10
    env = ScriptedEnv(n, violate_at={1: 0, 2: 2}, reward=[1.0, 10.0, 100.0, 1000.0])
    policy = make_policy("fd", {"u_thresh": 1e9, "r_thresh": 1e9, "t_W": 0}, n, 1,
                         np.array([1.0, 0.0, 1.0, 1.0]), np.random.default_rng(0), steps)
    # Robot 1's link never connects (p = 0); fd's first-H rule keeps the human on it.
    network = make_network("always", n, seed=0, total_steps=steps)
    network.p = lambda t: np.array([1.0, 0.0, 1.0, 1.0])
    frame, _ = run(env, tiny_learner(), policy, humans=1, steps=steps, t_R=3, t_B=1,
                   network=network)
    assert frame["idle"].tolist() == [0, 1, 1] + [2] * 7
    assert frame["failed_attempts"].tolist() == [0] + [1] * 9
    assert frame["reward"].tolist() == [1111.0] * steps
    assert frame["cum_reward"].iat[-1] == 11110.0
    effort = frame["cum_human_effort"].to_numpy()
    np.testing.assert_array_equal(frame["rohe_reward"].to_numpy(),
                                  rohe_reward(1111.0 * np.arange(1, steps + 1), effort, 1 / n))


def test_human_data_only_from_held_non_violating_robots():
    n, humans, steps = 6, 2, 40
    env = ScriptedEnv(n, violate_at={0: 5, 3: 17})
    learner = tiny_learner()
    held_log: list[tuple[np.ndarray, np.ndarray]] = []

    def log(held, effort):
        held_log.append((held.copy(), env.violation.copy()))

    policy = make_policy("random", {"budget": humans * steps, "std_frac": 0.0}, n, humans,
                         np.ones(n), np.random.default_rng(3), steps)
    frame, expert = run(env, learner, policy, humans, steps, t_T=3, on_end_step=log)
    expected = sum(int((held & ~viol).sum()) for held, viol in held_log)
    assert expected > 0 and frame["cum_hard_resets"].iat[-1] >= 1
    assert expert.labelled == expected == learner.human.size[0]
    # Always-on links: effort is exactly the humans holding a robot each step.
    assert frame["human_effort"].tolist() == [int(h.sum()) for h, _ in held_log]


def test_effort_accounting_matches_protocol_with_failing_links():
    n, humans, steps = 20, 3, 60
    env = ScriptedEnv(n)
    efforts = []

    policy = make_policy("random", {"budget": humans * steps, "std_frac": 0.0}, n, humans,
                         np.ones(n), np.random.default_rng(5), steps)
    network = make_network("mixed_scarce", n, seed=2, total_steps=steps)
    frame, _ = run(env, tiny_learner(), policy, humans, steps, t_T=2, network=network,
                   on_end_step=lambda held, effort: efforts.append(effort))
    assert frame["cum_failed_attempts"].iat[-1] > 0
    assert frame["human_effort"].tolist() == [e.holding + e.failures + e.blocked_at_start
                                              for e in efforts]
    assert frame["failed_attempts"].tolist() == [e.failures for e in efforts]
    assert frame["attempts"].tolist() == [e.attempts for e in efforts]


def test_no_humans_no_data_no_training():
    env = ScriptedEnv(5, violate_at={2: 4})
    learner = tiny_learner()
    rng = np.random.default_rng(0)
    demo_obs = rng.normal(size=(64, OBS)).astype(np.float32)
    learner.pretrain(demo_obs, np.tanh(demo_obs[:, :ACT]), steps=3)  # 64 pairs > batch 4
    frame, expert = run(env, learner, only_violators(5, 0, 30), humans=0, steps=30)
    assert learner.fleet_samples[0] == 0 and learner.updates_done[0] == 0
    assert expert.labelled == 0 and frame["cum_human_effort"].iat[-1] == 0
    assert frame["cum_attempts"].iat[-1] == 0 and frame["rohe"].iat[-1] == 0


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_short_job_twice_identical_parquet(tmp_path):
    spec = {"task": "ball_balance", "network": "mixed_scarce", "policy": "asa", "seed": 7,
            "n_robots": 20, "n_humans": 3, "steps": 200, "threads": 1, "progress": False,
            "overrides": {"learner": {"hidden": 64, "critic_hidden": 64, "batch": 64,
                                      "pretrain_steps": 50}}}
    a = run_job({**spec, "out_dir": str(tmp_path / "a")})
    # The second run also records the signals: watching them must not change the job.
    b = run_job({**spec, "out_dir": str(tmp_path / "b"), "signals": True})
    signals = json.loads((tmp_path / "b" / "signals.json").read_text())
    assert set(signals["signals"]) == {"uncertainty", "risk"}  # asa: no goal critic
    assert 0 < signals["signals"]["risk"]["count"] <= 20 * 200
    assert set(signals["thresholds"]) == {"u_thresh", "r_thresh"}
    assert not (tmp_path / "a" / "signals.json").exists()
    fa, fb = tmp_path / "a" / "timeseries.parquet", tmp_path / "b" / "timeseries.parquet"
    pd.testing.assert_frame_equal(pd.read_parquet(fa), pd.read_parquet(fb))
    assert _sha(fa) == _sha(fb)
    assert a["final"] == b["final"] and a["job_id"] == b["job_id"]
    # Every job's summary carries the share of robot-steps passing each threshold, counted
    # from the job itself; signals.json's shares (float32 copies) agree.
    assert a["signal_shares"] == b["signal_shares"]
    assert set(a["signal_shares"]) == {"u_thresh", "r_thresh"}
    for key, entry in a["signal_shares"].items():
        assert entry["robot_steps"] == signals["signals"]["risk"]["count"]
        assert entry["share"] == pytest.approx(signals["thresholds"][key]["share_above"],
                                               abs=2 / entry["robot_steps"])
    frame = pd.read_parquet(fa)
    assert len(frame) == 200 and frame["cum_human_effort"].iat[-1] > 0
    assert (frame["rohe"] >= 0).all()


@pytest.mark.parametrize("patch, field", [
    ({"task": "walker"}, "task"), ({"network": "wifi"}, "network"),
    ({"policy": "greedy"}, "policy"), ({"task": "humanoid", "policy": "ft"}, "policy"),
    ({"n_humans": 30}, "n_humans"), ({"steps": 0}, "steps"), ({"t_T": -1}, "t_T"),
    ({"seed": 1.5}, "seed"),
    ({"overrides": {"learner": {"pretrain_pairs": 10}}}, "overrides.learner.pretrain_pairs"),
    ({"overrides": {"learner": {"pretrain_pairs": 500.5}}}, "overrides.learner.pretrain_pairs"),
    ({"overrides": {"learner": {"batchh": 5}}}, "overrides.learner.batchh"),
])
def test_bad_job_spec_is_refused_naming_the_field(patch, field, tmp_path):
    from workers.job_spec import resolve_spec

    spec = {"task": "ball_balance", "network": "always", "policy": "asa", "seed": 0,
            "n_robots": 20, "out_dir": str(tmp_path), **patch}
    with pytest.raises(ValueError, match=f"'{field}'"):
        resolve_spec(spec)
    assert not any(tmp_path.iterdir())


# A short float32 CPU job whose output is pinned: a change in the numbers (code, MuJoCo,
# torch, numpy) or in the file encoding (pandas, pyarrow) fails here. Regenerate after a
# deliberate change with: PIN_PRINT=1 python -m pytest tests/test_fleet.py -k pinned -s
# The digits hold for one CPU kind with the locked versions, not across kinds: torch,
# oneDNN and MKL pick float32 kernels by instruction set, which round sums in other orders,
# and one bit grows over a job into other numbers (measured: forcing
# ATEN_CPU_CAPABILITY=default ONEDNN_MAX_CPU_ISA=SSE41 MKL_ENABLE_INSTRUCTIONS=SSE4_2 on
# an AVX2 machine changes the content hash). The pins are per kind: the CPU vendor and
# torch's kernel set (`cpu_kind()`), because MKL chooses its kernels by vendor too (an AMD
# EPYC with AVX-512 gave the AVX2 EPYC's digits, a Xeon with AVX-512 others); on a kind
# without a pin the test skips.
PINNED_SPEC = {"task": "ball_balance", "network": "mixed_scarce", "policy": "asa", "seed": 3,
               "n_robots": 10, "n_humans": 2, "steps": 300, "threads": 1, "progress": False,
               "precision": "float32",
               "overrides": {"learner": {"hidden": 64, "critic_hidden": 64, "batch": 64,
                                         "pretrain_steps": 50, "critic_pretrain_steps": 50},
                             "policy_params": {"t_W": 30, "u_thresh": 0.0003,
                                               "r_thresh": 0.1, "threshold": 0.01}}}
# 2026-12-21, the counter-based sampling streams (workers/job_streams.py) moved every number;
# the pins were remade on the two AMD EPYCs at hand (AVX2 only, and AVX-512 without AMX: the
# same digits). The Xeon pin of 2026-12-16 could not be remade without such a CPU:
# `PIN_PRINT=1` there adds it.
_AMD = ("fb6284ee5353e5f5c3c370f7611c0a2c3c6a214acfa3262e063a6f49dd57928e",
        "7f1137514c5de11374de08956903a25a76549aeacbb898da75db8a96637b0e7e")
PINNED_SHA256 = {  # (vendor, kernel set): (content, file or None)
    ("AuthenticAMD", "AVX2"): _AMD,
    ("AuthenticAMD", "AVX512"): _AMD,
}


def cpu_kind() -> tuple[str, str]:
    """(CPU vendor from /proc/cpuinfo, torch's CPU kernel set), what the float32 digits
    depend on here."""
    import torch

    vendor = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("vendor_id"):
                vendor = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return vendor, torch.backends.cpu.get_cpu_capability()


def frame_content_sha256(frame: pd.DataFrame) -> str:
    """sha256 over the column names, dtypes and values of a frame (not the file encoding)."""
    digest = hashlib.sha256()
    for name in frame.columns:
        values = np.ascontiguousarray(frame[name].to_numpy())
        digest.update(f"{name}:{values.dtype.str}:".encode())
        digest.update(values.tobytes())
    return digest.hexdigest()


@pytest.mark.slow
def test_pinned_job_parquet_sha256(tmp_path):
    kind = cpu_kind()
    if kind not in PINNED_SHA256 and not os.environ.get("PIN_PRINT"):
        pytest.skip(f"pinned on {', '.join('/'.join(k) for k in PINNED_SHA256)} CPUs only; "
                    f"this one is {'/'.join(kind)} (bit-equality holds within one CPU kind)")
    summary = run_job({**PINNED_SPEC, "out_dir": str(tmp_path)})
    path = tmp_path / "timeseries.parquet"
    frame = pd.read_parquet(path)
    # The content pin covers the columns before the appended instability counters (so the
    # pins of CPU kinds not at hand stay checkable); no world of this job blew up.
    assert not frame["cum_instabilities"].any()
    late = ["instabilities", "cum_instabilities"]
    content, file = frame_content_sha256(frame.drop(columns=late)), _sha(path)
    if os.environ.get("PIN_PRINT"):
        print(f"\nPINNED_SHA256[{kind!r}] = ({content!r},\n    {file!r})")
        if kind not in PINNED_SHA256:
            return
    pinned_content, pinned_file = PINNED_SHA256[kind]
    assert summary["learner_config"]["precision_resolved"] == summary["precision"] == "float32"
    assert summary["learner_config"]["cuda_graphs"] is False  # CUDA graphs: CUDA only
    assert summary["final"]["cumulative_human_effort"] > 0  # the pin covers allocation too
    # Numbers first: if this holds and the next fails, only pandas/pyarrow's encoding moved.
    assert content == pinned_content, "the job's numbers changed (see requirements.lock)"
    if pinned_file is not None:
        assert file == pinned_file, "same numbers, other Parquet bytes (pandas/pyarrow)"


def test_summary_records_the_commit_the_job_started_with(tmp_path, monkeypatch, request):
    import subprocess

    from workers import job, pack

    job.library_versions.cache_clear()  # read once per process: this test fakes git
    request.addfinalizer(job.library_versions.cache_clear)

    real_run, real_loop = subprocess.run, pack.fleet_loop
    head = {"commit": "a" * 40}

    def git(args, **kwargs):
        if args[0] == "git" and "rev-parse" in args:
            return subprocess.CompletedProcess(args, 0, stdout=head["commit"], stderr="")
        if args[0] == "git" and "status" in args:
            return subprocess.CompletedProcess(args, 0, stdout="", stderr="")
        return real_run(args, **kwargs)

    def fleet_loop_while_head_moves(*args, **kwargs):
        head["commit"] = "b" * 40  # e.g. a `git pull` while a sweep runs
        return real_loop(*args, **kwargs)

    monkeypatch.setattr(job.subprocess, "run", git)
    monkeypatch.setattr(pack, "fleet_loop", fleet_loop_while_head_moves)
    spec = {"task": "ball_balance", "network": "always", "policy": "random", "seed": 0,
            "n_robots": 4, "n_humans": 1, "steps": 3, "threads": 1, "progress": False,
            "out_dir": str(tmp_path),
            "overrides": {"learner": {"hidden": 16, "critic_hidden": 16, "batch": 16,
                                      "pretrain_pairs": 100, "pretrain_steps": 2,
                                      "critic_pretrain_steps": 2}}}
    summary = run_job(spec)
    assert head["commit"] == "b" * 40  # the loop ran
    assert summary["versions"]["git_commit"] == "a" * 40
    assert json.loads((tmp_path / "summary.json").read_text())["versions"] == summary["versions"]
