"""Effort-matched comparison: success within an effort budget on curves whose answer is
known, the budget table, and the files `aggregate` writes."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_sweep import make_sweep

from pipeline.read.aggregate import aggregate_sweep
from pipeline.read.effort import effort_matched_table, success_at_effort
from pipeline.read.results import JobResult


def test_linear_curve():
    t = np.arange(1, 11, dtype=float)
    at = success_at_effort(2 * t, t, t - 1, np.array([0.0, 5.0, 20.0, 25.0]))
    np.testing.assert_allclose(at.success, [0.0, 2.5, 10.0, 10.0])
    np.testing.assert_allclose(at.step, [0.0, 2.5, 10.0, 10.0])
    assert at.reached.tolist() == [True, True, True, False]


def test_success_made_without_effort_counts_within_the_budget():
    effort = np.array([0.0, 0.0, 5.0, 5.0, 5.0, 10.0])
    success = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    at = success_at_effort(effort, success, np.arange(6.0), np.array([0.0, 2.5, 5.0, 7.5]))
    # At the end of each flat stretch of effort: 2 successes for free, 5 within effort 5.
    np.testing.assert_allclose(at.success, [2.0, 2.5, 5.0, 5.5])
    np.testing.assert_allclose(at.step, [2.0, 2.5, 5.0, 5.5])  # steps elapsed
    with pytest.raises(ValueError, match="non-decreasing"):
        success_at_effort(effort[::-1], success, np.arange(6.0), np.array([1.0]))


def job(policy: str, seed: int, effort_rate: float, success_rate: float, steps: int = 100,
        network: str = "always") -> JobResult:
    t = np.arange(steps, dtype=np.int64)
    spec = {"task": "ball_balance", "network": network, "policy": policy, "seed": seed}
    curves = {"cum_human_effort": effort_rate * (t + 1.0),
              "cum_successes": success_rate * (t + 1.0)}
    return JobResult(f"ball_balance-{network}-{policy}-s{seed}", spec, steps, {}, t, curves)


def test_a_policy_cannot_win_by_calling_humans_less():
    # FD calls humans at 1 per step and succeeds at 1 per step; ASA calls 2 per step and
    # succeeds 1.5 per step: more final success, less at equal effort. Random never calls.
    jobs = [job("fd", s, 1.0, 1.0 + 0.1 * s) for s in (0, 1)]
    jobs += [job("asa", s, 2.0, 1.5) for s in (0, 1)]
    jobs += [job("random", 0, 0.0, 0.2)]
    table = effort_matched_table(jobs, fractions=(0.5, 1.0))
    assert set(table["budget"]) == {50.0, 100.0}  # FD's final effort, the smallest positive
    row = table.set_index(["policy", "fraction"])
    assert row.loc[("fd", 1.0), "success_mean"] == pytest.approx(105.0)
    assert row.loc[("fd", 1.0), "success_low"] == pytest.approx(100.0)
    assert row.loc[("fd", 1.0), "success_high"] == pytest.approx(110.0)
    assert row.loc[("asa", 1.0), "success_mean"] == pytest.approx(75.0)
    assert row.loc[("asa", 1.0), "step_mean"] == pytest.approx(50.0)
    assert row.loc[("asa", 0.5), "success_mean"] == pytest.approx(37.5)
    assert row.loc[("asa", 1.0), "final_success_mean"] == pytest.approx(150.0)
    assert row.loc[("random", 1.0), "n_not_reached"] == 1  # never spent it: final success
    assert row.loc[("random", 1.0), "success_mean"] == pytest.approx(20.0)
    assert np.isnan(row.loc[("random", 1.0), "success_low"])  # one seed: no interval
    assert table["policy"].tolist()[:3] == ["random", "fd", "asa"]  # the paper's order


@pytest.mark.slow
def test_aggregate_writes_effort_table_and_figure(tmp_path):
    make_sweep(tmp_path, tasks=("ball_balance",), policies=("fd", "asa"), seeds=(0, 1))
    result = aggregate_sweep(tmp_path, figures=True)
    table = (tmp_path / "tables" / "effort_matched.md").read_text()
    assert "## Ball Balance, Always" in table and "## Ball Balance, Mixed-Scarce" in table
    assert "Scope: ours: 1 of 4 tasks (ball_balance)" in table
    assert str(tmp_path / "figures" / "effort_matched.png") in result["figures"]
    csv = (tmp_path / "tables" / "effort_matched.csv").read_text().splitlines()
    assert csv[0].startswith("task,network,fraction,budget,policy,n_seeds,success_mean")
    assert len(csv) == 1 + 2 * 4 * 2  # networks x fractions x policies
