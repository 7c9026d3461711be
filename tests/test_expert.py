"""Experts: weight files, the shipped ball_balance expert, PPO, evaluation, demonstrations."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest
import torch
from task_checks import rollout

from tasks.demos import (
    NoisyTransitions,
    expert_demonstrations,
    generate_expert_demonstrations,
    generate_noisy_transitions,
    noisy_transitions,
)
from tasks.experts import expert_path, load_expert
from tasks.experts.policy import Expert, read_expert_file, save_expert
from tasks.experts.ppo import PPOConfig, RunningMeanStd, train_ppo
from workers.expert_eval import random_policy, run_episodes

SHIPPED = expert_path("ball_balance")


def _tiny_expert() -> Expert:
    torch.manual_seed(0)
    return Expert(24, 3, [8, 8], np.linspace(-1, 1, 24), np.linspace(0.5, 2, 24), 5.0,
                  -np.ones(3), np.ones(3), task="ball_balance")


def test_weight_file_round_trip_with_weights_only(tmp_path):
    expert = _tiny_expert()
    path = tmp_path / "e.pt"
    save_expert(expert, path, {"note": "test"})
    blob = torch.load(path, weights_only=True)  # plain tensors and numbers only
    assert blob["train"] == {"note": "test"}
    loaded = load_expert("ball_balance", path=path)
    obs = np.random.default_rng(0).normal(size=(50, 24)).astype(np.float32) * 10
    out = loaded(obs)
    np.testing.assert_array_equal(out, expert(obs))
    assert out.shape == (50, 3) and out.dtype == np.float32
    assert out.min() >= -1 and out.max() <= 1
    with pytest.raises(ValueError, match="obs must have shape"):
        loaded(obs[:, :10])
    with pytest.raises(ValueError, match="holds the expert of"):
        load_expert("humanoid", path=path)
    with pytest.raises(FileNotFoundError, match="expert train"):
        load_expert("ball_balance", path=tmp_path / "missing.pt")


def test_running_mean_std_matches_numpy():
    rms = RunningMeanStd(3)
    x = np.random.default_rng(1).normal(2.0, 3.0, size=(1000, 3))
    for chunk in np.split(x, 10):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, x.mean(0), rtol=1e-6)
    np.testing.assert_allclose(rms.var, x.var(0), rtol=1e-4)


def test_ppo_smoke_writes_a_loadable_expert(tmp_path):
    cfg = PPOConfig(total_steps=2 * 16 * 8, n_envs=16, horizon=8, epochs=1, minibatches=2,
                    hidden=[8], critic_hidden=[8], log_every=1)
    summary = train_ppo("ball_balance", cfg, tmp_path / "bb.pt", tmp_path / "log.jsonl")
    assert summary["iterations"] == 2 and summary["steps"] == 256
    assert len((tmp_path / "log.jsonl").read_text().splitlines()) == 2
    expert = load_expert("ball_balance", path=tmp_path / "bb.pt")
    assert expert(np.zeros((2, 24), dtype=np.float32)).shape == (2, 3)


@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped expert yet")
def test_shipped_expert_loads_and_beats_random():
    blob = read_expert_file(SHIPPED)
    assert blob["obs_dim"] == 24 and blob["act_dim"] == 3
    assert SHIPPED.stat().st_size < 200_000  # small
    expert = load_expert("ball_balance")
    # 64 short episodes (200 of 500 steps) from the same initial states. The expert drops
    # the ball in 0.05 of its 500-step episodes (committed report) and in 7 of 64 short
    # ones (measured, AVX2): of 64 Binomial(64, 0.11), mean 7, sd 2.5, the bound 19 is 4.8
    # sd above (3.3 at p = 0.15); 16 worlds and a bound of 2 held on one CPU by luck.
    short = 64

    expert_viol, expert_ret, _ = rollout("ball_balance", expert, n=short, steps=200,
                                         nthread=None)
    random_viol, random_ret, _ = rollout("ball_balance", random_policy("ball_balance", 0),
                                         n=short, steps=200, nthread=None)
    assert expert_viol <= 0.3 and random_viol >= 0.75, (expert_viol, random_viol)
    assert expert_ret > 2 * random_ret


def test_run_episodes_counts_each_episode_once():
    # Random actions violate within the episode almost always; zero actions sometimes.
    result = run_episodes("ball_balance", lambda o: np.zeros((o.shape[0], 3)), 20, seed=0)
    assert set(result) == {"success_rate", "mean_return", "violation_rate",
                           "return_quantiles"}
    q = list(result["return_quantiles"].values())
    assert q == sorted(q) and q[0] >= 0 and q[-1] <= 500
    assert 0 <= result["success_rate"] <= 1 - result["violation_rate"] + 1e-12
    assert 0 < result["mean_return"] <= 500


@pytest.fixture()
def tiny_expert_file(tmp_path):
    path = tmp_path / "bb.pt"
    save_expert(_tiny_expert(), path)
    return path


def test_noisy_transitions_shapes_labels_and_determinism(tiny_expert_file):
    a = generate_noisy_transitions("ball_balance", n=4000, seed=0, expert_file=tiny_expert_file)
    b = generate_noisy_transitions("ball_balance", n=4000, seed=0, expert_file=tiny_expert_file)
    c = generate_noisy_transitions("ball_balance", n=4000, seed=1, expert_file=tiny_expert_file)
    assert isinstance(a, NoisyTransitions)
    assert a.obs.shape == a.next_obs.shape == (4000, 24) and a.act.shape == (4000, 3)
    assert a.violation.shape == a.done.shape == a.success.shape == (4000,)
    assert a.obs.dtype == a.act.dtype == np.float32 and a.violation.dtype == bool
    assert np.all(a.done[a.violation])  # a violation ends the episode
    assert a.violation.any()  # the tiny untrained expert drops balls within 100 steps
    # Violation labels agree with the next state's ball height (obs[8]).
    np.testing.assert_array_equal(a.violation, a.next_obs[:, 8] < 0.15)
    assert np.abs(a.act).max() <= 1
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.act, c.act)


def test_demonstrations_deterministic_and_cached(tiny_expert_file, tmp_path, monkeypatch):
    import tasks.demos as demos

    monkeypatch.setattr(demos, "cache_dir", lambda: tmp_path / "cache")
    obs, act = expert_demonstrations("ball_balance", n_pairs=300, seed=0,
                                     expert_file=tiny_expert_file)
    assert obs.shape == (300, 24) and act.shape == (300, 3)
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1
    # Expert labels: the actions are the expert's on those states.
    np.testing.assert_array_equal(act, load_expert("ball_balance",
                                                   path=tiny_expert_file)(obs))
    again = expert_demonstrations("ball_balance", n_pairs=300, seed=0,
                                  expert_file=tiny_expert_file)
    np.testing.assert_array_equal(again[0], obs)
    fresh = generate_expert_demonstrations("ball_balance", n_pairs=300, seed=0,
                                           expert_file=tiny_expert_file)
    np.testing.assert_array_equal(fresh[0], obs)
    data = noisy_transitions("ball_balance", n=80, seed=0, expert_file=tiny_expert_file)
    cached = noisy_transitions("ball_balance", n=80, seed=0, expert_file=tiny_expert_file)
    for x, y in zip(data, cached, strict=True):
        np.testing.assert_array_equal(x, y)


def test_cli_registers_expert_commands():
    from typer.testing import CliRunner

    from pipeline.cli import app

    out = CliRunner().invoke(app, ["expert", "--help"]).output
    assert "train" in out and "eval" in out


def test_demo_task_config_changes_only_the_demo_envs(tiny_expert_file):
    # Vertical drops: the first observation's horizontal ball velocity is exactly zero.
    obs, _ = generate_expert_demonstrations("ball_balance", 40, seed=0,
                                            expert_file=tiny_expert_file, worlds=40,
                                            task_config={"ball_speed_range": (0.0, 0.0)})
    np.testing.assert_array_equal(obs[:, 9:11], 0.0)
    thrown, _ = generate_expert_demonstrations("ball_balance", 40, seed=0,
                                               expert_file=tiny_expert_file, worlds=40)
    assert np.abs(thrown[:, 9:11]).max() > 0.5


def test_bc_study_rows_follow_the_designs(tiny_expert_file, monkeypatch):
    from workers import bc_study

    designs = (bc_study.Design("a", "two steps", pairs=60, worlds=20,
                               learner={"pretrain_steps": 2, "batch": 16}),
               bc_study.Design("b", "vertical", pairs=60, worlds=20,
                               demo_task_config={"ball_speed_range": (0.0, 0.0)},
                               learner={"pretrain_steps": 2, "batch": 16}))
    monkeypatch.setattr(bc_study, "designs_for", lambda task: designs)
    result = bc_study.run_study("ball_balance", episodes=4, seeds=(0, 1),
                                expert_file=tiny_expert_file)
    assert [r["design"] for r in result["rows"]] == ["a", "b"]
    for row in result["rows"]:
        assert len(row["per_seed"]) == 2
        for key, value in row["mean"].items():
            assert value == pytest.approx(np.mean([s[key] for s in row["per_seed"]]))
    table = bc_study.format_study(result)
    assert table.count("\n| BC: ") == 2 and "| expert |" in table


def test_report_cites_a_study_only_of_the_same_weights(tmp_path, monkeypatch):
    import json
    import shutil

    from tasks.experts import policy
    from workers import expert_eval as evaluate

    weights = tmp_path / "ball_balance.pt"
    shutil.copy(SHIPPED, weights)
    monkeypatch.setattr(policy, "expert_path", lambda task: weights)
    row = {"success_rate": 0.9, "mean_return": 300.0, "violation_rate": 0.1}
    results = {"expert": row, "random": row, "pretrained": row, "success_return": 350.0}
    study = {"weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
             "expert": row, "rows": [{"mean": {"success_rate": 0.5}},
                                     {"mean": {"success_rate": 0.7}}]}
    (tmp_path / "ball_balance.bc_study.json").write_text(json.dumps(study))
    md = evaluate.write_report("ball_balance", results, episodes=3, seed=0).read_text()
    assert "over 2 designs the pretrained success rate spans 0.50 to 0.70" in md
    study["weights_sha256"] = "0" * 64  # a study of other weights
    (tmp_path / "ball_balance.bc_study.json").write_text(json.dumps(study))
    md = evaluate.write_report("ball_balance", results, episodes=3, seed=0).read_text()
    assert "designs" not in md


def test_report_names_the_pretraining_pairs_and_the_papers_row(tmp_path, monkeypatch):
    import json
    import shutil

    from tasks.experts import policy
    from workers import expert_eval as evaluate

    weights = tmp_path / "ball_balance.pt"
    shutil.copy(SHIPPED, weights)
    monkeypatch.setattr(policy, "expert_path", lambda task: weights)
    row = {"success_rate": 0.9, "mean_return": 300.0, "violation_rate": 0.1}
    results = {"expert": row, "random": row, "pretrained": dict(row, success_rate=0.3),
               "pretrained_5000": dict(row, success_rate=0.6), "success_return": 350.0,
               "pretrain_pairs": 1000}
    md = evaluate.write_report("ball_balance", results, episodes=3, seed=0,
                               pairs_source="the grid's setting").read_text()
    assert "after `pretrain` on 1000 expert pairs of `tasks.demos` (the grid's setting)" in md
    assert "| pretrained_5000 | 0.60 |" in md and "| pretrained | 0.30 |" in md
    assert "--episodes 3 --seed 0 --report`" in md  # the default pairs: no option
    saved = json.loads(weights.with_suffix(".json").read_text())
    assert saved["pretrain_pairs"] == 1000 and saved["pretrain_pairs_source"] == "the grid's setting"
    md = evaluate.write_report("ball_balance", results, episodes=3, seed=0).read_text()
    assert "--seed 0 --pretrain-pairs 1000 --report`" in md  # given on the command line
    table = evaluate.format_table("ball_balance", results)
    assert "pretrained on 1000 expert pairs" in table and "\npretrained_5000 " in table
    # a 5000-pair evaluation has no reference row
    del results["pretrained_5000"], results["pretrain_pairs"]
    assert "pretrained_5000" not in evaluate.format_table("ball_balance", results)


def test_training_line_takes_a_hardware_string():
    from workers.expert_eval import _training_line

    train = {"hardware": "16 of 16 CPU cores, nets on a GPU", "steps": 10, "wall_s": 2.0}
    line = _training_line("ball_balance", train, {"seed": 0, "total_steps": 10, "n_envs": 2},
                          {})
    assert "on 16 of 16 CPU cores, nets on a GPU." in line and "--threads" not in line


def _tiny_ppo(**kw) -> PPOConfig:
    return PPOConfig(total_steps=4 * 16 * 8, n_envs=16, horizon=8, epochs=2, minibatches=2,
                     hidden=[8], critic_hidden=[8], log_every=1, physics_threads=1, **kw)


@pytest.mark.parametrize("schedule", ["linear", "adaptive"])
def test_ppo_resume_continues_the_same_run_bit_for_bit(tmp_path, schedule):
    from tasks.experts.ppo import checkpoint_path, read_checkpoint

    straight = train_ppo("ball_balance", _tiny_ppo(lr_schedule=schedule), tmp_path / "a.pt",
                         tmp_path / "a.jsonl")
    first = train_ppo("ball_balance", _tiny_ppo(stop_after=2, lr_schedule=schedule),
                      tmp_path / "b.pt", tmp_path / "b.jsonl")
    assert not first["finished"] and first["iterations"] == 2
    ckpt = read_checkpoint(checkpoint_path(tmp_path / "b.pt"))  # weights_only load
    assert ckpt["iteration"] == 2 and set(ckpt["rng"]) == {"torch", "cuda"}
    second = train_ppo("ball_balance", _tiny_ppo(lr_schedule=schedule), tmp_path / "b.pt",
                       tmp_path / "b.jsonl", resume=True)
    assert straight["finished"] and second["finished"] and second["iterations"] == 4
    a = read_expert_file(tmp_path / "a.pt")["state_dict"]
    b = read_expert_file(tmp_path / "b.pt")["state_dict"]
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    # The optimiser and the env went on identically too: the same log, line for line
    # (up to timings).
    import json

    def lines(name):
        drop = ("wall_s", "steps_per_s", "physics_s", "policy_s", "update_s")
        return [{k: v for k, v in json.loads(x).items() if k not in drop}
                for x in (tmp_path / name).read_text().splitlines()]

    assert lines("a.jsonl") == lines("b.jsonl")
    with pytest.raises(ValueError, match=r"other values of \['lr'\]"):
        train_ppo("ball_balance", _tiny_ppo(lr=1e-3, lr_schedule=schedule), tmp_path / "b.pt",
                  resume=True)
    with pytest.raises(FileNotFoundError, match="no training checkpoint"):
        train_ppo("ball_balance", _tiny_ppo(), tmp_path / "c.pt", resume=True)


def test_ppo_config_per_task():
    from tasks.experts.ppo import ppo_config

    assert ppo_config("ball_balance") == PPOConfig()
    humanoid = ppo_config("humanoid", n_envs=64, seed=None)
    assert humanoid.hidden == [256, 128] and humanoid.n_envs == 64 and humanoid.seed == 0
    assert humanoid.gamma == 0.99 and humanoid.reward_scale == 0.01
    with pytest.raises(ValueError, match="unknown PPO fields"):
        ppo_config("humanoid", n_env=3)


def test_cli_train_resumes_from_the_checkpoint(tmp_path):
    import json

    from typer.testing import CliRunner

    from pipeline.cli import app

    out = tmp_path / "bb.pt"
    base = ["expert", "train", "ball_balance", "--envs", "16", "--threads", "1",
            "--device", "cpu", "--out", str(out)]
    missing = CliRunner().invoke(app, [*base, "--resume"])
    assert missing.exit_code != 0 and "no training checkpoint" in missing.output
    first = CliRunner().invoke(app, [*base, "--steps", "1024"])  # 2 iterations of 16 x 32
    assert first.exit_code == 0, first.output
    assert json.loads(first.output.splitlines()[-1])["iteration"] == 2
    # A run killed after its checkpoint leaves log lines past it (and maybe a cut line):
    # the resume drops them rather than log those iterations twice.
    with open(out.with_suffix(".train.jsonl"), "a") as f:
        f.write(json.dumps({"iteration": 3, "steps": 1536}) + "\n" + '{"iteration": 4, "st')
    # --resume takes the checkpoint's settings (--envs 16 need not be repeated) and a
    # longer total.
    more = CliRunner().invoke(app, ["expert", "train", "ball_balance", "--out", str(out),
                                    "--device", "cpu", "--resume", "--steps", "2048"])
    assert more.exit_code == 0, more.output
    last = json.loads(more.output.splitlines()[-1])
    assert last["iteration"] == 4 and last["finished"] and last["config"]["n_envs"] == 16
    log = out.with_suffix(".train.jsonl").read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in log] == [2, 4]


def test_ppo_resume_may_switch_the_physics_backend(tmp_path):
    """A run started on MuJoCo C goes on on MuJoCo Warp (here Warp's CPU device): the
    checkpoint holds the worlds' state, not a backend's; the learning fields are kept."""
    import json

    from typer.testing import CliRunner

    from pipeline.cli import app

    first = train_ppo("ball_balance", _tiny_ppo(stop_after=2), tmp_path / "b.pt",
                      tmp_path / "b.jsonl")
    assert not first["finished"]
    second = train_ppo("ball_balance", _tiny_ppo(physics="gpu"), tmp_path / "b.pt",
                       tmp_path / "b.jsonl", resume=True)
    assert second["finished"] and second["iterations"] == 4
    log = [json.loads(x) for x in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in log] == [1, 2, 3, 4]
    assert all(np.isfinite(x["mean_return"]) for x in log if x["episodes"])
    # And back: Warp's checkpoint holds qpos, qvel, ctrl as its own state.
    longer = dataclasses.replace(_tiny_ppo(), total_steps=5 * 16 * 8)
    third = train_ppo("ball_balance", longer, tmp_path / "b.pt", tmp_path / "b.jsonl",
                      resume=True)
    assert third["finished"] and third["iterations"] == 5
    with pytest.raises(ValueError, match="physics must be 'cpu' or 'gpu'"):
        train_ppo("ball_balance", _tiny_ppo(physics="tpu"), tmp_path / "c.pt")
    bad = CliRunner().invoke(app, ["expert", "train", "ball_balance", "--physics", "tpu",
                                   "--out", str(tmp_path / "d.pt")])
    assert bad.exit_code == 2 and "--physics must be cpu or gpu, got 'tpu'" in bad.output


def test_cli_train_takes_ppo_fields_with_set(tmp_path):
    """--set KEY=VALUE reaches PPOConfig (here horizon 8: 16 x 8 steps an iteration);
    unknown fields, wrong types and malformed items exit 2 with the field named."""
    import json

    from typer.testing import CliRunner

    from pipeline.cli import app
    from tasks.experts.ppo import read_checkpoint

    out = tmp_path / "bb.pt"
    base = ["expert", "train", "ball_balance", "--envs", "16", "--threads", "1",
            "--device", "cpu", "--steps", "256", "--out", str(out)]
    ok = CliRunner().invoke(app, [*base, "--set", "horizon=8", "--set", "lr=1e-3",
                                  "--set", "hidden=[16, 16]"])
    assert ok.exit_code == 0, ok.output
    assert json.loads(ok.output.splitlines()[-1])["iteration"] == 2  # 256 / (16 x 8)
    saved = read_checkpoint(out.with_name("bb.ckpt.pt"))["config"]
    assert (saved["horizon"], saved["lr"], saved["hidden"]) == (8, 1e-3, [16, 16])
    for item, message in (("horizonx=8", "'horizonx' is not a PPO field"),
                          ("horizon=abc", "horizon='abc': expected an integer"),
                          ("lr=fast", "lr='fast': expected a number"),
                          ("hidden=[0]", "expected a list of positive integers"),
                          ("horizon", "expected KEY=VALUE, got 'horizon'")):
        bad = CliRunner().invoke(app, [*base, "--set", item])
        assert bad.exit_code == 2 and message in bad.output, (item, bad.output)


def test_pretraining_pairs_keep_50_steps_per_world(tiny_expert_file, tmp_path, monkeypatch):
    """Fewer pretraining pairs mean fewer worlds of the same 50-step episodes (500 pairs:
    10 worlds, the BC study's design); 5000 pairs are the 100 worlds of
    rules.md#demonstrations."""
    from tasks import demos

    assert [demos.demo_worlds(n) for n in (50, 51, 500, 1000, 5000)] == [1, 2, 10, 20, 100]
    with pytest.raises(ValueError, match="n_pairs"):
        demos.demo_worlds(0)
    monkeypatch.setattr(demos, "cache_dir", lambda: tmp_path)
    obs, act = demos.pretraining_pairs("ball_balance", 500, expert_file=tiny_expert_file)
    want = generate_expert_demonstrations("ball_balance", 500, expert_file=tiny_expert_file,
                                          worlds=10)
    assert obs.shape == (500, 24) and act.shape == (500, 3)
    np.testing.assert_array_equal(obs, want[0])
    np.testing.assert_array_equal(act, want[1])
    assert [p.name.split("-w")[1].split("-")[0] for p in tmp_path.glob("*pairs*.npz")] == ["10"]


def test_report_command_reproduces_the_training_config():
    """The training line of an expert report names every learning setting off the task's
    defaults: parsed back as the CLI parses it, it gives the same PPOConfig (run fields
    aside)."""
    import shlex

    from pipeline.commands.key_values import parse_key_values
    from tasks.experts.ppo import RUN_FIELDS, ppo_config
    from workers.expert_eval import train_command

    cfg = dataclasses.asdict(ppo_config(
        "allegro_hand", n_envs=1024, horizon=16, hidden=[256, 128], lr=1e-3,
        lr_schedule="linear", log_every=5, torch_threads=2, physics="gpu"))
    words = shlex.split(train_command("allegro_hand", cfg))
    assert words[:4] == ["fleetpipe", "expert", "train", "allegro_hand"]
    pairs = list(zip(words[4::2], words[5::2], strict=True))
    options = dict(pairs)
    assert options["--physics"] == "gpu"
    sets = [w for k, w in pairs if k == "--set"]
    assert sorted(s.split("=")[0] for s in sets) == ["hidden", "horizon", "lr", "lr_schedule"]
    again = dataclasses.asdict(ppo_config(
        "allegro_hand", total_steps=int(options["--steps"]), n_envs=int(options["--envs"]),
        **parse_key_values(sets)))
    assert {k: v for k, v in again.items() if k not in RUN_FIELDS} == {
        k: v for k, v in cfg.items() if k not in RUN_FIELDS}
    assert train_command("humanoid", dataclasses.asdict(ppo_config("humanoid"))) == (
        f"fleetpipe expert train humanoid --steps {ppo_config('humanoid').total_steps} "
        f"--envs {ppo_config('humanoid').n_envs}")


def test_bc_study_table_counts_goals_where_the_task_does():
    from workers import bc_study

    row = {"success_rate": 0.9, "mean_return": 2000.0, "violation_rate": 0.25}
    plain = {"seeds": [0], "episodes": 4, "expert": row,
             "rows": [{"design": "d", "why": "w", "mean": row}]}
    assert "goals per episode" not in bc_study.format_study(plain)
    goal = {**row, "successes_per_episode": 7.5}
    counted = {**plain, "expert": goal,
               "rows": [{"design": "d", "why": "w", "mean": {**goal,
                                                              "successes_per_episode": 4.25}}]}
    lines = bc_study.format_study(counted).splitlines()
    assert lines[0].endswith("| goals per episode | design |")
    assert lines[2] == "| expert | 0.900 | 2000.0 | 0.250 | 7.50 | the supervisor itself |"
    assert lines[3] == "| BC: d | 0.900 | 2000.0 | 0.250 | 4.25 | w |"
    assert all(line.count("|") == 7 for line in lines[:4])
