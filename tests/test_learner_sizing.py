"""The learner sized for the fleet (rules.md#learner-fleet-scale): the rule's values, the
scale stage's jobs (the N = 100 ones unchanged), the dry-run's memory line, and the stated
learner memory against the tensors of a built learner."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import ConfigError, expand, job_id_of_spec, load_config, parse_config
from tasks.base import TASKS, task_info
from workers.learner_config import LearnerConfig
from workers.learner_sizing import (
    FLEET_SIZED_KEYS,
    RING_BUDGET_BYTES,
    fleet_learner,
    job_learner_memory,
    learner_memory,
    row_bytes,
)

SIZED_10K = {"replay_capacity": 20_000_000, "event_capacity": 2_000_000, "batch": 51_200,
             "pretrain_batch": 512}


@pytest.mark.parametrize("task", TASKS)
def test_the_paper_fleet_keeps_todays_learner(task: str) -> None:
    # N = 100, H = 5 at the paper's T and at the scale stage's: nothing changes.
    assert fleet_learner(task, 100, 5, 10_000) == {}
    assert fleet_learner(task, 100, 5, 2_000) == {}


def test_the_rule_at_1000_and_10000_robots() -> None:
    assert fleet_learner("ball_balance", 1000, 50, 2000) == {
        "replay_capacity": 2_000_000, "event_capacity": 200_000, "batch": 5120,
        "pretrain_batch": 512}
    assert fleet_learner("ball_balance", 10_000, 500, 2000) == SIZED_10K
    assert tuple(SIZED_10K) == FLEET_SIZED_KEYS  # what the scale table compares across N
    # The replay holds the whole run (N x T), the batch follows H, not N.
    assert fleet_learner("ball_balance", 10_000, 100, 2000)["batch"] == 10_240
    assert fleet_learner("ball_balance", 1000, 50, 10_000)["replay_capacity"] == 10_000_000
    # Rounded to the nearest integer: H = 6 -> 512 x 6 / 5 = 614.4.
    assert fleet_learner("ball_balance", 120, 6, 2000) == {"batch": 614, "pretrain_batch": 512}
    # Scaled from the configured learner, and a configured pretrain_batch is kept.
    assert fleet_learner("ball_balance", 1000, 50, 100, {"batch": 100, "pretrain_batch": 7}
                         ) == {"batch": 1000}


def test_the_rule_never_shrinks_the_configured_learner() -> None:
    tiny = load_config("quick_scale").config.defaults.learner
    assert fleet_learner("ball_balance", 20, 1, 100, tiny) == {}
    assert fleet_learner("ball_balance", 40, 2, 100, tiny) == {}
    # N x T = 8000 > 4096: the ring grows to the run, the event rings by the same factor.
    assert fleet_learner("ball_balance", 80, 4, 100, tiny) == {
        "replay_capacity": 8000, "event_capacity": 1000}
    assert fleet_learner("ball_balance", 20, 1, 100) == {}  # the paper's, at a small fleet


@pytest.mark.parametrize("task", ["ball_balance", "humanoid"])
def test_the_rings_stop_at_the_gpu_budget(task: str) -> None:
    sized = fleet_learner(task, 1_000_000, 50_000, 2000)
    rings = row_bytes(task) * (sized["replay_capacity"] + 2 * sized["event_capacity"])
    assert RING_BUDGET_BYTES - 3 * row_bytes(task) < rings <= RING_BUDGET_BYTES + 2 * row_bytes(task)
    assert sized["replay_capacity"] < 1_000_000 * 2000
    # At the stage's largest fleet the cap does not bind on any task.
    for name in TASKS:
        assert fleet_learner(name, 10_000, 500, 2000)["replay_capacity"] == 20_000_000


def test_bad_fleet_is_one_clear_line() -> None:
    for args, word in (((0, 0, 2000), "n_robots"), ((100, -1, 2000), "n_humans"),
                       ((100, 5, 0), "steps"), ((100.0, 5, 10), "n_robots")):
        with pytest.raises(ValueError, match=rf"^{word} must be an integer >= \d, got ") as e:
            fleet_learner("ball_balance", *args)
        assert "\n" not in str(e.value)
        with pytest.raises(ValueError, match=rf"^{word} must be"):
            learner_memory("ball_balance", *args)


def test_scale_stage_jobs_carry_the_rule() -> None:
    loaded = load_config("scale")
    jobs = expand(loaded, "scale")
    for job in jobs:
        n, h, t = (job.settings[k] for k in ("n_robots", "n_humans", "steps"))
        assert job.settings["learner"] == fleet_learner("ball_balance", n, h, t)
    big = [j for j in jobs if j.settings["n_robots"] == 10_000]
    assert len(big) == 24 and all(j.settings["learner"] == SIZED_10K for j in big)
    # The N = 100 jobs: the paper's learner, no learner key, the ids of the stage-less config
    # and of a plain `fleetpipe job` with the same settings.
    small = [j for j in jobs if j.settings["n_robots"] == 100]
    assert small and all(j.settings["learner"] == {} for j in small)
    plain = parse_config({k: v for k, v in loaded.raw.items() if k != "stages"})
    assert {j.job_id for j in expand(plain)} == {j.job_id for j in small}
    asa = next(j for j in small if (j.network, j.policy, j.seed) == ("always", "asa", 0))
    spec = {"task": "ball_balance", "network": "always", "policy": "asa", "seed": 0,
            "n_robots": 100, "n_humans": 5, "steps": 2000, "backend": "gpu", "device": "cuda",
            "overrides": {"policy_params": {"t_W": 350}}}
    assert job_id_of_spec(spec) == asa.job_id
    # The sized jobs' specs give back their ids (`fleetpipe job --overrides` with the
    # rule's learner is the sweep's job).
    assert all(job_id_of_spec(j.spec("/out")) == j.job_id for j in big[::5])
    assert big[0].spec("/out")["overrides"]["learner"] == SIZED_10K


def test_quick_scale_follows_the_rule() -> None:
    jobs = expand(load_config("quick_scale"), "scale")
    tiny = load_config("quick_scale").config.defaults.learner
    by_n = {j.settings["n_robots"]: j.settings["learner"] for j in jobs}
    assert by_n[20] == by_n[40] == tiny
    assert by_n[80] == {**tiny, "replay_capacity": 8000, "event_capacity": 1000}


def test_bad_learner_key_in_a_scale_config_names_its_yaml_key(tmp_path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"extends": "quick_scale", "name": "bad",
                                    "defaults": {"learner": {"bogus": 1}}}))
    # The config's own wording (the file, then one line per problem), not the stage's.
    with pytest.raises(ConfigError, match=r"\n  defaults\.learner\.bogus: unknown key \(got 1\)"
                       r" for job ball_balance/always/random/seed 0, stage scale=20; valid"):
        expand(load_config(str(path)), "scale")


def test_dry_run_prints_each_scale_jobs_learner_and_memory() -> None:
    result = CliRunner().invoke(app, ["sweep", "scale", "--stage", "scale", "--dry-run",
                                      "--only", "scale=100|10000,policy=asa,network=always",
                                      "--out", "/nonexistent"])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()[1:]
    assert len(lines) == 6
    big = [line for line in lines if "n_robots=10000" in line]
    small = [line for line in lines if "n_robots=100," in line]
    assert len(big) == len(small) == 3
    assert all("batch=51200 replay_capacity=20000000 event_capacity=2000000" in line
               and "replay 2.96 GB" in line and "total 3.28 GB" in line for line in big)
    assert all("batch=512 replay_capacity=1000000 event_capacity=100000" in line
               and "total 57 MB" in line for line in small)


def test_memory_at_the_stage_sizes() -> None:
    """ball_balance (D = 24, A = 3), T = 2000: the replay as rows of act, flags and two int64
    links (40 bytes) with the observations apart (96 bytes each): N x T + 20,000
    pretraining transitions and, where the ring holds them all (or all but a few: N =
    10,000's ring is N x T), 1.125 x its rows + N observations, the event stores 40-byte
    linked rows; a ring of 500,000 rows for 2 x 10^6 + 20,000 transitions wraps, and keeps
    two observations a row and whole 216-byte event rows."""
    cases = {100: (220_000, 100_000), 1000: (2_000_000, 200_000),
             10_000: (20_000_000, 2_000_000)}
    for n, (rows, event_rows) in cases.items():
        m = learner_memory("ball_balance", n, n // 20, 2000,
                           fleet_learner("ball_balance", n, n // 20, 2000))
        states = rows + -(-rows // 8) + n
        assert (m.replay_rows, m.state_rows) == (rows, states)
        assert (m.replay, m.events) == (40 * rows + 96 * states, 2 * 40 * event_rows)
    wraps = learner_memory("ball_balance", 1000, 50, 2000,
                           {"replay_capacity": 500_000, "event_capacity": 100_000})
    assert (wraps.replay_rows, wraps.state_rows) == (500_000, 1_000_000)
    assert (wraps.replay, wraps.events) == (40 * 500_000 + 96 * 10**6, 2 * 216 * 100_000)
    # FT's goal critic doubles the critics' share of the networks.
    one = learner_memory("ball_balance", 100, 5, 100)
    two = learner_memory("ball_balance", 100, 5, 100, goal_critic=True)
    critic = 2 * ((27 * 256 + 256) + (256 * 256 + 256) + 257)
    assert two.networks - one.networks == 4 * 4 * critic
    assert job_learner_memory("ball_balance", "ft", {"n_robots": 100, "n_humans": 5,
                                                     "steps": 100, "learner": {}}) == two


def _actual_bytes(learner) -> dict[str, int]:
    """nbytes of a PackedLearner's tensors, by the parts of `LearnerMemory`."""
    def size(ts) -> int:
        return sum(t.nbytes for t in ts)

    h = learner.human
    nets = [learner.actor.flat, learner.online.flat, learner.target.flat,
            learner.actor_adam.exp_avg, learner.actor_adam.exp_avg_sq,
            learner.critic_adam.exp_avg, learner.critic_adam.exp_avg_sq,
            learner._obs_mean, learner._obs_inv_std]
    return {"replay": learner.replay.all.nbytes(),
            "events": sum(r.nbytes() if hasattr(r, "nbytes") else r.data.nbytes
                          for r in learner.replay.events.values()),
            "human": size([h.obs, h.act, h.member_index, h.member_count]),
            "networks": size(nets)}


@pytest.mark.parametrize(("n", "goal"), [(1000, False), (10_000, False), (1000, True)])
def test_stated_memory_matches_a_built_learner(n: int, goal: bool) -> None:
    """The learner of a stage job (N = 1000 or 10,000, H = N / 20, T = 2000, ball_balance)
    built on the CPU: its rings as the job sizes them, its human dataset filled to H x T
    labels after the 5000 pretraining pairs (N = 1000; at N = 10,000 the rings stay
    unwritten, so the test holds well under its 4.3 GB of ring), against the estimate."""
    from workers.pack_learner import PackedLearner

    h, steps, task = n // 20, 2000, "ball_balance"
    sized = fleet_learner(task, n, h, steps)
    cfg = LearnerConfig.for_task(task, **sized)
    info = task_info(task)
    d, a = info.obs_dim, info.act_dim
    low, high = -np.ones(a, np.float32), np.ones(a, np.float32)
    learner = PackedLearner(d, a, low, high, [cfg], [0], [goal],
                            max_transitions=n * steps + 20_000, robots=n)
    if n <= 1000:  # the human dataset through its doublings, as the fleet fills it
        rng = np.random.default_rng(0)
        rows = rng.normal(size=(cfg.pretrain_pairs + h * steps, d)).astype(np.float32)
        acts = np.tanh(rows[:, :a])
        learner.add_human_data([0], [cfg.pretrain_pairs], rows[:cfg.pretrain_pairs],
                               acts[:cfg.pretrain_pairs])
        chunk = 20 * h
        for start in range(cfg.pretrain_pairs, len(rows), chunk):
            learner.add_human_data([0], [chunk], rows[start:start + chunk],
                                   acts[start:start + chunk])
        assert int(learner.human.size[0]) == len(rows)
    actual = _actual_bytes(learner)
    stated = learner_memory(task, n, h, steps, sized, goal_critic=goal)
    for part, value in actual.items():
        if part == "human" and n > 1000:
            continue  # not filled: its capacity is the initial one
        assert abs(getattr(stated, part) - value) <= 0.02 * value, (part, stated, actual)
    total = sum(actual.values()) if n <= 1000 else None
    if total is not None:
        assert abs(stated.total - total) <= 0.01 * total
    assert learner.replay.all.capacity == stated.replay_rows
    assert learner.replay.all.states.capacity == stated.state_rows
    assert learner.replay.events["violation"].capacity == stated.event_rows
    if n <= 1000:
        assert learner.human.obs.shape[1] == stated.human_rows
        assert learner.human.member_index.shape[1] == stated.index_slots
    del learner


def test_pretrain_batch_is_the_pretraining_minibatch() -> None:
    """pretrain_batch = b pretrains exactly as batch = b does; the update keeps `batch`."""
    from workers.learner import Learner

    rng = np.random.default_rng(1)
    d, a = 6, 2
    obs = rng.normal(size=(200, d)).astype(np.float32)
    act = np.tanh(obs[:, :a]).astype(np.float32)
    nxt = (obs + 0.1).astype(np.float32)
    flags = (obs[:, 0] > 1.0).astype(np.float32)
    small = dict(members=2, hidden=8, critic_hidden=8)
    learners = [Learner(d, a, -np.ones(a), np.ones(a), LearnerConfig(**small, **c))
                for c in ({"batch": 16}, {"batch": 64, "pretrain_batch": 16},
                          {"batch": 64})]
    for learner in learners:
        learner.pretrain(obs, act, steps=3)
        learner.pretrain_critic(obs, act, flags, nxt, flags, steps=3)
    tensors = [[t.detach().clone() for t in (lr.pack.actor.flat, lr.pack.online.flat)]
               for lr in learners]
    assert all(torch.equal(x, y) for x, y in zip(tensors[0], tensors[1], strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(tensors[0], tensors[2], strict=True))


def test_packing_plans_with_the_stated_peak() -> None:
    from pipeline.run.packing import job_device_bytes

    spec = {"task": "ball_balance", "policy": "asa", "n_robots": 10_000, "n_humans": 500,
            "steps": 2000, "overrides": {"learner": SIZED_10K}}
    peak = learner_memory("ball_balance", 10_000, 500, 2000, SIZED_10K).peak
    assert job_device_bytes(spec) == peak
    assert 5.35e9 < peak < 80e9 / 4  # four such jobs fit an 80 GB card with room left


def test_scale_table_takes_the_sized_learners_and_nothing_else() -> None:
    """The scale rows compare jobs that differ in N, H and the learner keys the stage sizes;
    a job whose learner differs in another key is another experiment."""
    import pandas as pd

    from pipeline.read.claims import scale_rows
    from pipeline.read.results import variant_of

    def row(n: int, learner: dict, job: str) -> dict:
        spec = {"task": "ball_balance", "network": "always", "policy": "asa", "seed": 0,
                "n_robots": n, "n_humans": n // 20, "steps": 2000,
                "overrides": {"learner": learner} if learner else {}}
        return {"job_id": job, "task": "ball_balance", "network": "always", "policy": "asa",
                "seed": 0, "n_robots": n, "n_humans": n // 20, "variant": variant_of(spec)}

    frame = pd.DataFrame([row(100, {}, "a"), row(100, {}, "a2"),
                          row(1000, fleet_learner("ball_balance", 1000, 50, 2000), "b"),
                          row(10_000, SIZED_10K, "c"),
                          row(10_000, {**SIZED_10K, "hidden": 64}, "d")])
    main = frame["variant"][0]
    assert scale_rows(frame, main)["job_id"].tolist() == ["a", "a2", "b", "c"]
