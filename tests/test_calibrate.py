"""Threshold calibration: the bisection on a known monotone effort, and the whole stage
(runs through the sweep, the calibrated file, the cache) with a job whose effort is a
known function of its thresholds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from calibration_fake_job import busy_fraction

from pipeline.config import expand, load_config
from pipeline.run.calibrate import (
    KNOBS,
    Search,
    Settings,
    calibration_steps,
    run_calibration,
    search,
    table3_budgets,
    target_effort,
)

FAKE_JOB = str(Path(__file__).with_name("calibration_fake_job.py")) + ":run_job"


def test_bisection_finds_a_known_threshold():
    # effort(x) = 1000 * 2**-x: the target 125 is at x = 3 exactly.
    s = Search("ball_balance", "fd", 125.0, {"u_thresh": 0.01, "r_thresh": 0.5}, KNOBS["fd"])
    flat = Search("ball_balance", "n_fd", 125.0, {"u_thresh": 0.01, "r_thresh": 0.5},
                  KNOBS["n_fd"])
    calls = []

    def evaluate(pairs):
        calls.append(len(pairs))
        for search_, x in pairs:
            search_.efforts[x] = 900.0 if search_ is flat else 1000.0 * 2.0 ** -x

    search([s, flat], evaluate, tolerance=0.01, max_rounds=20)
    assert s.best == pytest.approx(3.0, abs=0.02) and s.done and not s.note
    assert s.knob.values(s.base, 3.0) == {"u_thresh": 0.08, "r_thresh": 1.0}  # risk capped
    assert flat.best == 0.0  # no threshold moves it: the sweep's own values stay
    assert "below the least effort reached (900" in flat.note
    assert calls[0] == 6 and all(n == 1 for n in calls[1:])  # the flat one stops at round 0


def test_more_points_a_round_take_fewer_rounds_to_the_same_threshold():
    # effort(x) = 1000 * 2**-x, target 125 at x = 3; tolerance 0.2%.
    rounds = {}
    for points in (1, 5):
        s = Search("ball_balance", "fd", 125.0, {"u_thresh": 0.01, "r_thresh": 0.5},
                   KNOBS["fd"])
        calls = []

        def evaluate(pairs, calls=calls):
            calls.append(sorted(x for _, x in pairs))
            for search_, x in pairs:
                search_.efforts[x] = 1000.0 * 2.0 ** -x

        search([s], evaluate, tolerance=0.002, max_rounds=30, points=points)
        assert s.done and not s.note and s.best == pytest.approx(3.0, abs=0.005)
        span = KNOBS["fd"].span
        first = [-span, 0.0, span] if points == 1 else [-span, -span / 2, 0.0, span / 2, span]
        assert calls[0] == pytest.approx(first)
        assert all(len(c) == points for c in calls[1:])
        rounds[points] = len(calls)
    assert rounds[5] < rounds[1] / 2  # the bracket shrinks 6-fold a round, not 2-fold
    with pytest.raises(ValueError, match="points"):
        search([], lambda pairs: None, points=0)


def test_bisection_follows_an_effort_that_rises_or_turns():
    # Rising: effort(x) = 100 * 2**(x / 2) (more effort at higher thresholds, as FE's on
    # humanoid, where robots left alone fall and each hard reset holds a human): target
    # 400 at x = 4.
    rising = Search("humanoid", "fe", 400.0, {"u_thresh": 0.05}, KNOBS["fe"])
    # Turning: 1000 - 10 (x - 1)**2 is 990 at x = 0 and below the target 900 at both ends:
    # brackets on either side of x = 0, the target reached at x = 1 -+ sqrt(10).
    turning = Search("humanoid", "asa", 900.0, {"u_thresh": 0.05, "r_thresh": 0.5,
                                                "threshold": 0.2}, KNOBS["asa"])
    # Never reached: a peak of 700 at x = 5, below the target 900.
    unreachable = Search("humanoid", "fd", 900.0, {"u_thresh": 0.05, "r_thresh": 0.5},
                         KNOBS["fd"])
    curves = {id(rising): lambda x: 100.0 * 2.0 ** (x / 2.0),
              id(turning): lambda x: 1000.0 - 10.0 * (x - 1.0) ** 2,
              id(unreachable): lambda x: 700.0 - 20.0 * (x - 5.0) ** 2}

    def evaluate(pairs):
        for s, x in pairs:
            s.efforts[x] = curves[id(s)](x)

    search([rising, turning, unreachable], evaluate, tolerance=0.001, max_rounds=30)
    assert rising.done and rising.best == pytest.approx(4.0, abs=0.01)
    assert not rising.note  # monotone (rising) is not flagged
    assert turning.done and min(abs(turning.best - 1.0 - r) for r in (-10 ** 0.5, 10 ** 0.5)
                                ) < 0.03
    assert turning.note.startswith("effort not monotone in the thresholds: ")
    assert unreachable.done and unreachable.best == 0.0  # x = 0 (200, as x = 10) is nearest 900
    assert "budget above the most effort reached (200 at x = 0)" in unreachable.note


def test_targets_scale_with_steps_and_humans():
    assert target_effort(50_000, 10_000, 5) == 50_000
    assert target_effort(50_000, 500, 2) == pytest.approx(1000.0)


def test_table3_budgets_are_the_papers_implied_efforts_with_their_doubtful_cells_noted():
    budgets = table3_budgets("always", ["ball_balance", "humanoid"],
                             ["random", "fd", "ft", "asa"])
    effort, note = budgets[("ball_balance", "asa")]
    assert effort == pytest.approx(100 * 1785.67 / 10.87 - 1) and note == ""
    effort, note = budgets[("ball_balance", "ft")]  # 100 x 1437 / 2.87 - 1 = 50,069
    assert effort == 50_000 and "capped" in note
    effort, note = budgets[("humanoid", "random")]  # RoHE 0.01: +-50% from rounding
    assert effort == pytest.approx(100 * 1.67 / 0.01 - 1) and "uncertain by +-50%" in note
    effort, note = budgets[("humanoid", "ft")]  # the paper runs no ft on humanoid
    assert "no Table 3 cell" in note
    fd, asa = budgets[("humanoid", "fd")][0], budgets[("humanoid", "asa")][0]
    rnd = budgets[("humanoid", "random")][0]
    assert effort == pytest.approx((fd + asa + rnd) / 3)
    with pytest.raises(Exception, match="has no network 'wifi'"):
        table3_budgets("wifi", ["ball_balance"], ["asa"])


def test_calibration_runs_last_past_the_longest_warm_up():
    loaded = load_config("paper")
    assert {t: calibration_steps(loaded, t, "always")
            for t in ("ball_balance", "humanoid", "anymal", "allegro_hand")} == {
        "ball_balance": 1750 + 1000, "humanoid": 2500 + 1000, "anymal": 1000 + 1000,
        "allegro_hand": 2500 + 1000}


@pytest.mark.slow
def test_calibration_stage_with_a_known_effort(tmp_path: Path, local_ray) -> None:
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({
        "name": "tiny", "defaults": {"n_robots": 4, "n_humans": 2, "steps": 200},
        "grid": {"tasks": ["ball_balance"], "networks": ["always", "mixed_scarce"],
                 "policies": ["random", "fd", "ft", "n_fd"], "seeds": [0, 1]},
        "overrides": [{"match": {"policy": "fd"}, "set": {"policy_params": {"u_thresh": 0.001}}}]}))
    settings = Settings(steps=50, seeds=(0, 1), budget="ball_balance=25000", tolerance=0.02)
    info = run_calibration(config, settings, out=tmp_path / "cal", job_fn=FAKE_JOB,
                           command="fleetpipe calibrate tiny.yaml")
    results = {r["policy"]: r for r in info["results"]}
    # Target: 25,000 per 10,000 steps and 5 humans -> 50 over 50 steps with 2 humans, i.e.
    # half the humans busy: u_thresh 0.0003 for fd, thresh 0 for ft.
    assert results["fd"]["target"] == pytest.approx(50.0)
    assert abs(results["fd"]["effort"] - 50.0) <= 1.0
    u = results["fd"]["calibrated"]["u_thresh"]
    assert busy_fraction("fd", {"u_thresh": u}) == pytest.approx(0.5, abs=0.01)
    assert results["fd"]["sweep"]["u_thresh"] == 0.001 and results["fd"]["paper"]["u_thresh"] == 0.738
    assert abs(results["ft"]["calibrated"]["thresh"]) < 0.1
    assert results["n_fd"]["note"].startswith("budget below the least effort")
    # Random is searched too: 50 busy human-steps over the 50-step runs, i.e. a budget of
    # 50 there, and 200 over the jobs' 200 steps (25,000 * 200/10,000 * 2/5).
    assert results["random"]["calibrated"]["budget"] == pytest.approx(200.0, rel=0.02), results["random"]
    assert abs(results["random"]["effort"] - 50.0) <= 1.0
    assert results["random"]["evaluated"]  # it ran
    # Each evaluated point's mean cumulative success is reported beside its effort.
    assert results["fd"]["evaluated_success"].keys() == results["fd"]["evaluated"].keys()
    assert results["fd"]["success"] == results["fd"]["evaluated_success"][str(results["fd"]["x"])]
    # The calibrated file extends the config, carries the command, and loads.
    path = info["path"]
    assert path == tmp_path / "tiny_effort.yaml"
    text = path.read_text()
    assert "# Generated " in text and "by: fleetpipe calibrate tiny.yaml" in text
    assert f"success {results['fd']['success']:,.4g}" in text
    loaded = load_config(path)
    assert loaded.name == "tiny_effort"
    fd_jobs = [j for j in expand(loaded) if j.policy == "fd"]
    assert {j.settings["policy_params"]["u_thresh"] for j in fd_jobs} == {u}
    # n_fd kept the sweep's values: no override, so its jobs keep their ids.
    plain = {j.job_id for j in expand(load_config(config)) if j.policy == "n_fd"}
    assert plain == {j.job_id for j in expand(loaded) if j.policy == "n_fd"}
    assert yaml.safe_load(text)["overrides"] and all(
        o["match"]["policy"] != "n_fd" for o in yaml.safe_load(text)["overrides"])
    assert json.loads((tmp_path / "cal" / "calibration.json").read_text())["results"]
    # A rerun replays the search from the finished runs: nothing runs again.
    starts = sorted((tmp_path / "cal" / "jobs").glob("*/runs.log"))
    before = [p.read_text() for p in starts]
    again = run_calibration(config, settings, out=tmp_path / "cal", job_fn=FAKE_JOB,
                            command="fleetpipe calibrate tiny.yaml")
    assert [p.read_text() for p in starts] == before
    assert sorted((tmp_path / "cal" / "jobs").glob("*/runs.log")) == starts
    assert again["results"] == info["results"]
    assert not math.isnan(results["fd"]["relative_error"])
    # --write-to names the calibrated sweep after its file (configs/quick.yaml is one).
    named = run_calibration(config, settings, out=tmp_path / "cal", job_fn=FAKE_JOB,
                            write_to=tmp_path / "short.yaml", command="c")
    assert named["path"] == tmp_path / "short.yaml"
    assert load_config(named["path"]).name == "short"


def test_bad_calibration_input_is_one_clear_line(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from pipeline.cli import app

    runner = CliRunner()
    for args, message in ((["--budget", "ball_balance:5"], "is not 'task=effort'"),
                          (["--budget", "anymal=5"], "no budget for task(s) ball_balance"),
                          (["--seeds", "a,b"], "--seeds: 'a,b' is not"),
                          (["--network", "wifi"], "--network: 'wifi' is not one of"),
                          (["--policies", "fd,xyz"], "--policies: xyz not in the sweep's"),
                          (["--only", "task=nope"], "task 'nope' is not a known task"),
                          (["--only", "policy=fd", "--policies", "fe"], "selects no job")):
        result = runner.invoke(app, ["calibrate", "quick_ball_balance", "--out", str(tmp_path), *args])
        assert result.exit_code == 2, result.output
        assert message in result.output and "Traceback" not in result.output
    assert not any(tmp_path.iterdir())  # nothing ran


def test_calibration_on_a_folder_another_driver_holds_is_one_line(tmp_path: Path) -> None:
    # Two calibrations of one config share its runs folder; the second waits for nothing and
    # says why in one line, before any job runs.
    from typer.testing import CliRunner

    from pipeline.cli import app
    from pipeline.run.manifest import DriverLock, SweepFolder

    with DriverLock(SweepFolder(tmp_path / "cal")):
        result = CliRunner().invoke(app, ["calibrate", "quick_ball_balance", "--out",
                                          str(tmp_path / "cal"), "--job-fn", FAKE_JOB])
    assert result.exit_code == 2, result.output
    assert "another sweep driver" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "cal" / "jobs").exists()


def test_an_interrupted_calibration_says_how_to_resume_in_one_line(tmp_path: Path,
                                                                    monkeypatch) -> None:
    # The sweep runner reports an interruption (SIGTERM or Ctrl-C during a round's runs).
    from typer.testing import CliRunner

    import pipeline.run.ray_cluster
    import pipeline.run.sweep
    from pipeline.cli import app
    from pipeline.run.scheduler import SweepReport

    monkeypatch.setattr(pipeline.run.ray_cluster, "connect_ray", lambda address: False)
    monkeypatch.setattr(pipeline.run.sweep, "run_sweep", lambda cfg, out, **kw: SweepReport(
        Path(out), selected=1, skipped=0, interrupted=True))
    result = CliRunner().invoke(app, ["calibrate", "quick_ball_balance", "--out",
                                      str(tmp_path / "cal")])
    assert result.exit_code == 130, result.output
    assert "calibration interrupted" in result.output and "resumes it" in result.output
    assert "Traceback" not in result.output


@pytest.mark.slow
def test_sweep_calibrate_runs_the_calibrated_sweep(tmp_path: Path, local_ray) -> None:
    from typer.testing import CliRunner

    from pipeline.cli import app

    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({
        "name": "tiny", "defaults": {"n_robots": 4, "n_humans": 2, "steps": 600},
        "grid": {"tasks": ["ball_balance"], "networks": ["always"], "policies": ["fe"],
                 "seeds": [0]},
        "overrides": [{"match": {"policy": "fe"}, "set": {"policy_params": {"u_thresh": 0.01}}}]}))
    result = CliRunner().invoke(app, ["sweep", str(config), "--calibrate", "--job-fn", FAKE_JOB,
                                      "--no-tracking", "--out", str(tmp_path / "sweep")])
    assert result.exit_code == 0, result.output
    # The default budget: what the paper's Table 3 implies for fe on ball_balance on always
    # (100 x 1185 / 6.82 - 1 = 17,374 per 10,000 steps and 5 humans), i.e. a busy share of
    # 17,374 / 50,000 of the humans; the runs last fe's warm-up + 1,000 steps.
    text = (tmp_path / "tiny_effort.yaml").read_text()
    calibrated = yaml.safe_load(text)
    u = calibrated["overrides"][0]["set"]["policy_params"]["u_thresh"]
    share = (100 * 1185 / 6.82 - 1) / 50_000
    assert busy_fraction("fe", {"u_thresh": u}) == pytest.approx(share, rel=0.1)
    assert "Table 3 on always" in text
    summaries = list((tmp_path / "sweep" / "jobs").glob("*/summary.json"))
    assert len(summaries) == 1
    spec = json.loads(summaries[0].read_text())["spec"]
    assert spec["overrides"]["policy_params"]["u_thresh"] == u
    assert (tmp_path / "sweep" / "calibration" / "calibration.json").is_file()  # the stage's runs


@pytest.mark.slow
def test_sweep_calibrate_with_only_calibrates_the_selected_policies(tmp_path: Path,
                                                                    local_ray) -> None:
    from typer.testing import CliRunner

    from pipeline.cli import app

    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({
        "name": "tiny", "defaults": {"n_robots": 4, "n_humans": 2, "steps": 600},
        "grid": {"tasks": ["ball_balance"], "networks": ["always"], "policies": ["fd", "fe"],
                 "seeds": [0]}}))
    result = CliRunner().invoke(app, ["sweep", str(config), "--calibrate", "--only",
                                      "policy=fe", "--job-fn", FAKE_JOB, "--no-tracking",
                                      "--out", str(tmp_path / "sweep")])
    assert result.exit_code == 0, result.output
    calibrated = yaml.safe_load((tmp_path / "tiny_effort.yaml").read_text())
    assert [o["match"] for o in calibrated["overrides"]] == [
        {"task": "ball_balance", "policy": "fe"}]
    summaries = list((tmp_path / "sweep" / "jobs").glob("*/summary.json"))
    assert [json.loads(p.read_text())["spec"]["policy"] for p in summaries] == ["fe"]
    bad = CliRunner().invoke(app, ["sweep", str(config), "--calibrate", "--only", "policy=xyz",
                                   "--job-fn", FAKE_JOB, "--no-tracking",
                                   "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "xyz" in bad.output and "Traceback" not in bad.output
