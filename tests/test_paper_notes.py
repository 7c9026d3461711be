"""docs/paper_notes.md quotes what pipeline.read.reference.consistency computes from the
paper's tables, and the inconsistencies it names are the ones the CSVs hold."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.read.reference.consistency import (
    headline_ratios,
    ranking_changes,
    repeated_rows,
    report,
    table1_vs_table3,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "paper_notes.md"


def test_doc_quotes_the_generated_report():
    text = DOC.read_text()
    start = text.index("<!-- generated: python -m pipeline.read.reference.consistency -->\n")
    end = text.index("<!-- end generated -->")
    block = text[start:end].split("\n", 1)[1]
    assert block == report()


def test_known_inconsistencies():
    cells = table1_vs_table3().set_index(["policy", "task", "metric"])
    assert cells.loc[("n_asa", "ball_balance", "rohe"), "table1"] == 5.10
    assert cells.loc[("n_asa", "ball_balance", "rohe"), "table3_mean"] == pytest.approx(7.288)
    assert cells.loc[("asa", "humanoid", "rohe"), "table3_mean"] == pytest.approx(1.76)
    assert ("asa", "allegro_hand", "rohe") not in cells.index  # agrees within rounding
    ratios = headline_ratios().set_index("task")
    # The abstract's 3.37x is Table 1's humanoid cell; Table 3's means give 1.92.
    assert ratios.loc["humanoid", "table1_ratio"] == 3.37
    assert ratios.loc["humanoid", "table3_mean_ratio"] == 1.92
    assert ratios["table1_ratio"].tolist() == [1.25, 1.31, 1.83, 3.37]  # the paper's text
    assert repeated_rows()["policies"].unique().tolist() == ["fd, n_fd"]


def test_rankings_that_the_two_tables_reverse():
    """Table 1 and Table 3's network means rank these pairs in opposite orders (and no
    others); the reading says so instead of 'no ranking changes'."""
    changes = ranking_changes()
    pairs = {(r.task, r.metric, r.table1.split()[0], r.table3_mean.split()[0])
             for r in changes.itertuples(index=False)}
    assert pairs == {("humanoid", "rohe", "n_fd", "fd"), ("anymal", "rohe", "n_fd", "random"),
                     ("ball_balance", "cumulative_success", "random", "n_asa"),
                     ("ball_balance", "cumulative_success", "fd", "n_asa")}
    row = changes.set_index(["task", "metric"]).loc[("humanoid", "rohe")]
    assert row["table3_mean"] == "fd 0.918 > n_fd 0.872"
    assert changes.set_index(["task", "metric"]).loc[("anymal", "rohe"), "table3_mean"] == \
        "random 1.048 > n_fd 0.938"
    text = DOC.read_text()
    assert "do not change any ranking" not in text
    assert "FD\n    above n-FD (0.918 vs 0.872)" in text and "(1.048 vs 0.938)" in text
