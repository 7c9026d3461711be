"""`fleetpipe bench precision`: the KS distance, the seed-spread rule, the learners compared
on the CPU (float32 against bfloat16, float32 itself reproducible), a job per precision,
and bad options refused before any work."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.bench.precision import (
    ks_distance,
    measure_jobs,
    measure_learners,
    train_learner,
    within_spread,
)
from pipeline.cli import app

TINY = {"pretrain_steps": 20, "critic_pretrain_steps": 10, "batch": 32}


def test_ks_distance_is_the_largest_cdf_gap():
    assert ks_distance([1.0, 2.0, 3.0], [3.0, 1.0, 2.0]) == 0.0
    assert ks_distance([0.0, 1.0], [2.0, 3.0]) == 1.0
    # F_a(2) = 1/2, F_b(2) = 0; nowhere larger
    assert ks_distance([1, 2, 3, 4], [3, 4, 5, 6]) == 0.5
    rng = np.random.default_rng(0)
    same = ks_distance(rng.normal(size=4000), rng.normal(size=4000))
    shifted = ks_distance(rng.normal(size=4000), rng.normal(0.5, size=4000))
    assert same < 0.05 < 0.15 < shifted < 0.25  # Phi(0.25) - Phi(-0.25) = 0.197
    with pytest.raises(ValueError, match="non-empty"):
        ks_distance([], [1.0])


def test_within_spread_needs_every_distance_at_most_the_seeds():
    spread = {"ks_uncertainty": 0.05, "ks_risk": 0.04, "bc_loss_diff": 1e-3,
              "action_diff": 0.02}
    assert within_spread({**spread, "action_diff": 0.5}, spread)  # actions are not judged
    assert not within_spread({**spread, "ks_risk": 0.041}, spread)
    assert not within_spread({**spread, "bc_loss_diff": 2e-3}, spread)


def test_learners_by_precision_on_the_cpu():
    """float32 of one seed twice gives the same bits (the yardstick is not noise); bfloat16
    changes the digits a little, far less than another seed does."""
    a, _ = train_learner("ball_balance", "float32", 0, "cpu", 12, 40, 50, TINY)
    b, _ = train_learner("ball_balance", "float32", 0, "cpu", 12, 40, 50, TINY)
    assert a.updates_done > 0  # the gate opened (12 x 40 labels > batch 32)
    obs = np.random.default_rng(1).normal(size=(50, a.obs_dim)).astype(np.float32)
    assert np.array_equal(a.act(obs)[0], b.act(obs)[0])
    result = measure_learners("ball_balance", "cpu", ["bfloat16"], [0, 1], updates=12,
                              labels=40, transitions=50, held_out=300, overrides=TINY)
    rows = {(r["precision"], r["seed"]): r for r in result["rows"]}
    assert set(rows) == {("float32", 0), ("float32", 1), ("bfloat16", 0), ("bfloat16", 1)}
    assert rows["float32", 0]["vs_float32"] is None
    for seed in (0, 1):
        d = rows["bfloat16", seed]["vs_float32"]
        assert 0 < d["action_diff"] < result["spread"]["action_diff"]
        assert 0 <= d["ks_uncertainty"] <= 1 and 0 <= d["ks_risk"] <= 1
    assert result["spread"]["action_diff"] > 0 and result["trained_updates"] > 0
    assert set(result["within_spread"]) == {"bfloat16"}
    for r in result["rows"]:
        assert r["uncertainty_q"] == sorted(r["uncertainty_q"])
        assert np.isfinite(r["bc_loss"]) and r["bc_loss"] >= 0


def test_a_job_per_precision_reads_its_summary(tmp_path):
    seen = []
    rows = measure_jobs("ball_balance", "cpu", "cpu", ["bfloat16"], [0], steps=6, robots=3,
                        humans=1, policy="random", network="always", overrides=TINY,
                        on_row=seen.append)
    assert [(r["precision"], r["resolved"]) for r in rows] == [("float32", "float32"),
                                                                ("bfloat16", "bfloat16")]
    assert seen == rows  # each row as its job ended
    for r in rows:
        assert r["effort"] >= 0 and r["successes"] >= 0
        assert r["rohe"] == pytest.approx(100 * r["successes"] / (1 + r["effort"]))


@pytest.mark.parametrize("args, option, says", [
    (["--precision", "tf32"], "--precision", "CUDA"),
    (["--precision", "auto"], "--precision", "name it"),
    (["--task", "walker"], "--task", "ball_balance"),
    (["--seeds", "0,0"], "--seeds", "distinct"),
    (["--job-policy", "greedy"], "--job-policy", "asa"),
    (["--job-network", "wifi"], "--job-network", "always"),
    (["--job-steps", "5", "--backend", "cpu,gpu"], "--backend", "one backend"),
])
def test_bad_options_are_refused_before_any_work(args, option, says, monkeypatch):
    import pipeline.bench.precision as bench

    monkeypatch.setattr(bench, "run", lambda *a, **k: pytest.fail("work started"))
    result = CliRunner().invoke(app, ["bench", "precision", *args])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert option in result.output and says in result.output
