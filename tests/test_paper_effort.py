"""Human effort beside the paper's: Table 3's implied efforts, cell by cell, and a sweep's
efforts scaled to the paper's 10,000 steps and 5 humans, recomputed by hand from the jobs'
files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from synthetic_sweep import make_sweep

from pipeline.read.aggregate import aggregate_sweep
from pipeline.read.paper_effort import (
    WITHIN,
    effort_against_paper,
    effort_against_paper_markdown,
    implied_efforts,
)
from pipeline.run.calibrate import table3_budgets


def _cell(frame: pd.DataFrame, network: str, task: str, policy: str) -> pd.Series:
    rows = frame[(frame.network == network) & (frame.task == task) & (frame.policy == policy)]
    assert len(rows) == 1
    return rows.iloc[0]


def test_implied_efforts_are_100_s_over_rohe_minus_1_with_the_doubtful_cells_noted():
    cells = implied_efforts()
    asa = _cell(cells, "always", "humanoid", "asa")  # Table 3: RoHE 2.28, success 530
    assert asa.effort == pytest.approx(100 * 530 / 2.28 - 1, rel=1e-12) and not asa.note
    ft = _cell(cells, "always", "ball_balance", "ft")  # 100 x 1437 / 2.87 - 1 = 50,069
    assert ft.capped and ft.effort == 50_000 and "capped" in ft.note
    assert ft.implied == pytest.approx(100 * 1437 / 2.87 - 1, rel=1e-12)
    random = _cell(cells, "always", "humanoid", "random")  # RoHE 0.01: +-50%
    assert random.uncertainty == pytest.approx(0.5) and "+-50%" in random.note
    # calibrate's budgets are these cells.
    budgets = table3_budgets("always", ["humanoid"], ["asa", "random"])
    assert budgets[("humanoid", "asa")] == (asa.effort, "")
    assert budgets[("humanoid", "random")][0] == random.effort


def test_efforts_are_scaled_job_by_job_to_the_papers_steps_and_humans():
    frame = pd.DataFrame({
        "task": ["humanoid"] * 3 + ["humanoid"], "network": ["always"] * 3 + ["wifi"],
        "policy": ["asa"] * 3 + ["asa"], "n_robots": [100, 100, 20, 100],
        "n_humans": [5, 5, 2, 5], "steps": [3500, 10_000, 1000, 10_000],
        "cumulative_human_effort": [7000.0, 20_000.0, 500.0, 1.0]})
    table = effort_against_paper(frame)
    always = _cell(table, "always", "humanoid", "asa")
    # 7000 x 10/3.5 = 20,000; 20,000; 500 x 10 x 5/2 = 12,500: mean 17,500.
    assert always.n_seeds == 3 and always.ours == pytest.approx(17_500.0, rel=1e-12)
    paper = 100 * 530 / 2.28 - 1
    assert always.paper == pytest.approx(paper) and always.ratio == pytest.approx(17_500 / paper)
    assert always.within == (abs(17_500 / paper - 1) <= WITHIN)  # 0.75: no
    assert not always.within
    missing = _cell(table, "wifi", "humanoid", "asa")
    assert np.isnan(missing.paper) and not missing.within and missing.note == "no Table 3 cell"
    text = effort_against_paper_markdown(table, "t")
    assert "0 of 1 cells with a Table 3 value are within 15%" in text
    assert "| Humanoid | Always | ASA | 3 | 17,500 | 23,245 | 0.75 | no |" in text
    assert effort_against_paper(frame.iloc[:0]).empty


def test_aggregate_writes_the_effort_table_from_the_jobs_files(tmp_path: Path):
    sweep = tmp_path / "s"
    make_sweep(sweep, tasks=("ball_balance",), networks=("always", "5g"),
               policies=("fd", "asa"), seeds=(0, 1))
    result = aggregate_sweep(sweep, figures=False)
    assert str(sweep / "tables" / "effort_vs_paper.md") in result["tables"]
    table = pd.read_csv(sweep / "tables" / "effort_vs_paper.csv")
    # By hand: each job's last cum_human_effort, scaled by 10,000 / T and 5 / H.
    hand: dict[tuple[str, str], list[float]] = {}
    for path in sorted(sweep.glob("jobs/*/summary.json")):
        spec = json.loads(path.read_text())["spec"]
        ts = pd.read_parquet(path.parent / "timeseries.parquet").sort_values("step")
        scaled = float(ts["cum_human_effort"].iloc[-1]) * 10_000 / spec["steps"] * 5 / spec["n_humans"]
        hand.setdefault((spec["network"], spec["policy"]), []).append(scaled)
    assert len(table) == len(hand) == 4
    for r in table.itertuples():
        assert r.ours == pytest.approx(np.mean(hand[(r.network, r.policy)]), rel=1e-12)
        assert r.n_seeds == 2
        assert r.paper == pytest.approx(_cell(implied_efforts(), r.network, r.task, r.policy).effort)
