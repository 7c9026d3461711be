"""The committed paper-scale runs (artifacts/paper/TASK/) agree with themselves: their Tables 1
and 3 equal a recomputation from the job summaries beside them (pandas only, no pipeline
code), and the numbers their README quotes are those tables' numbers."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

PAPER_RUNS = Path(__file__).resolve().parents[1] / "artifacts" / "paper"
RUNS = sorted(p for p in PAPER_RUNS.iterdir() if (p / "jobs").is_dir()) if PAPER_RUNS.is_dir() else []


def _finals(run: Path) -> pd.DataFrame:
    rows = []
    for path in sorted(run.glob("jobs/*/summary.json")):
        summary = json.loads(path.read_text())
        spec, final = summary["spec"], summary["final"]
        rows.append({"task": spec["task"], "network": spec["network"], "policy": spec["policy"],
                     "seed": spec["seed"], "rohe": float(final["rohe"]),
                     "cs": float(final["cumulative_success"])})
    return pd.DataFrame(rows)


def _stats(groups) -> pd.DataFrame:
    return pd.DataFrame({"rohe_mean": groups["rohe"].mean(), "rohe_std": groups["rohe"].std(ddof=1),
                         "cumulative_success_mean": groups["cs"].mean(),
                         "cumulative_success_std": groups["cs"].std(ddof=1),
                         "n_seeds": groups["seed"].count()}).reset_index()


def _assert_same(committed: pd.DataFrame, recomputed: pd.DataFrame, keys: list[str]) -> None:
    merged = committed.merge(recomputed, on=keys, how="outer", validate="one_to_one",
                             suffixes=("", "_by_hand"), indicator=True)
    assert (merged["_merge"] == "both").all(), merged[merged["_merge"] != "both"][keys]
    for column in ("rohe_mean", "rohe_std", "cumulative_success_mean", "cumulative_success_std"):
        np.testing.assert_allclose(merged[column], merged[f"{column}_by_hand"], rtol=1e-9,
                                   atol=1e-12, equal_nan=True, err_msg=column)
    assert (merged["n_seeds"] == merged["n_seeds_by_hand"]).all()


@pytest.mark.parametrize("run", RUNS, ids=[r.name for r in RUNS])
def test_tables_equal_a_recomputation_from_the_job_summaries(run):
    finals = _finals(run)
    manifest = json.loads((run / "manifest.json").read_text())
    grid = manifest["config"]["grid"]
    assert len(finals) == len(set(finals["network"])) * len(set(finals["policy"])) * len(
        grid.get("seeds", [0, 1, 2]))
    _assert_same(pd.read_csv(run / "tables" / "table3.csv"),
                 _stats(finals.groupby(["network", "policy", "task"])),
                 ["network", "policy", "task"])
    per_seed = finals.groupby(["policy", "task", "seed"])[["rohe", "cs"]].mean().reset_index()
    _assert_same(pd.read_csv(run / "tables" / "table1.csv"),
                 _stats(per_seed.groupby(["policy", "task"])), ["policy", "task"])


@pytest.mark.parametrize("run", RUNS, ids=[r.name for r in RUNS])
def test_the_readme_quotes_table1(run):
    """Each row `| Policy | RoHE ± std | success ± std |` of the README's Table 1 matches
    tables/table1.csv to the digits it prints."""
    table1 = pd.read_csv(run / "tables" / "table1.csv").set_index("policy")
    labels = {"Random": "random", "FE": "fe", "FD": "fd", "FT": "ft", "n-FD": "n_fd",
              "n-ASA": "n_asa", "ASA": "asa"}
    row = re.compile(r"^\| (\S+) \| ([\d.]+) ± ([\d.]+) \| ([\d,]+) ± ([\d,]+) \|$")
    quoted = [row.match(line).groups() for line in (run / "README.md").read_text().splitlines()
              if row.match(line)]
    assert {labels[q[0]] for q in quoted} == set(table1.index)
    for label, rohe, rohe_std, cs, cs_std in quoted:
        ours = table1.loc[labels[label]]
        assert f"{ours['rohe_mean']:.2f}" == rohe and f"{ours['rohe_std']:.2f}" == rohe_std
        assert f"{ours['cumulative_success_mean']:,.0f}" == cs
        assert f"{ours['cumulative_success_std']:,.0f}" == cs_std
