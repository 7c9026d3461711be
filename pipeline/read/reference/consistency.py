"""Where the paper's own tables disagree with each other (docs/paper_notes.md).

The paper says Table 1 is Table 3 averaged over the five networks; in several cells it is
not. This module computes, from table1.csv and table3.csv alone:
- every Table 1 cell that differs from the network mean of Table 3 by more than rounding
  (both tables have two decimals, so a mean of five rounded values and its rounded
  report differ by at most 0.01);
- the headline ratios (the paper's "up to 1.25x, 1.31x, 1.83x and 3.37x": best of ASA /
  n-ASA over the best baseline, RoHE per task) from Table 1 and from Table 3's means;
- Table 3 rows that repeat another policy's numbers exactly;
- every pair of policies that Table 1 and Table 3's network means rank in opposite orders
  (per task and metric).

`python -m pipeline.read.reference.consistency` prints the Markdown that docs/paper_notes.md
quotes (a test checks that the document holds it verbatim).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
ROUNDING = 0.0101  # two-decimal tables: |mean of rounded - rounded mean| <= 0.01
OURS = ("asa", "n_asa")
METRICS = ("rohe", "cumulative_success")


def tables() -> tuple[pd.DataFrame, pd.DataFrame]:
    return pd.read_csv(HERE / "table1.csv"), pd.read_csv(HERE / "table3.csv")


def table1_vs_table3() -> pd.DataFrame:
    """Cells where Table 1 != mean of Table 3 over networks beyond rounding: policy, task,
    metric, table1, table3_mean, n_networks, difference (Table 1 - mean)."""
    t1, t3 = tables()
    means = t3.groupby(["policy", "task"], sort=False).agg(
        rohe=("rohe", "mean"), cumulative_success=("cumulative_success", "mean"),
        n_networks=("network", "nunique")).reset_index()
    merged = t1.merge(means, on=["policy", "task"], suffixes=("", "_t3"))
    rows = []
    for r in merged.itertuples(index=False):
        for metric in METRICS:
            a, b = getattr(r, metric), getattr(r, f"{metric}_t3")
            if abs(a - b) > ROUNDING:
                rows.append({"policy": r.policy, "task": r.task, "metric": metric,
                             "table1": a, "table3_mean": round(b, 3),
                             "n_networks": r.n_networks, "difference": round(a - b, 3)})
    return pd.DataFrame(rows)


def headline_ratios() -> pd.DataFrame:
    """Per task: best of ours / best baseline RoHE, from Table 1 and from Table 3's means."""
    t1, t3 = tables()
    sources = {"table1": t1, "table3_mean": t3.groupby(["policy", "task"], as_index=False)[
        "rohe"].mean()}
    rows = []
    for task in t1["task"].drop_duplicates():
        row = {"task": task}
        for name, table in sources.items():
            cells = table[table["task"] == task].set_index("policy")["rohe"]
            ours = cells[cells.index.isin(OURS)]
            base = cells[~cells.index.isin(OURS)]
            row[f"{name}_ours"] = f"{ours.idxmax()} {ours.max():.2f}"
            row[f"{name}_baseline"] = f"{base.idxmax()} {base.max():.2f}"
            row[f"{name}_ratio"] = round(ours.max() / base.max(), 2)
        rows.append(row)
    return pd.DataFrame(rows)


def repeated_rows() -> pd.DataFrame:
    """Table 3 (network, task) cells where two policies have identical numbers."""
    _, t3 = tables()
    rows = []
    for (network, task), cells in t3.groupby(["network", "task"], sort=False):
        seen: dict[tuple, str] = {}
        for r in cells.itertuples(index=False):
            key = (r.rohe, r.cumulative_success)
            if key in seen:
                rows.append({"network": network, "task": task, "policies": f"{seen[key]}, "
                             f"{r.policy}", "rohe": r.rohe,
                             "cumulative_success": r.cumulative_success})
            else:
                seen[key] = r.policy
    return pd.DataFrame(rows)


def ranking_changes() -> pd.DataFrame:
    """Per task and metric, each pair of policies in opposite orders in Table 1 and in the
    network mean of Table 3: task, metric, table1 ('a x > b y'), table3_mean ('b y > a x',
    three decimals). Ties in either table are no ranking and are left out."""
    t1, t3 = tables()
    means = t3.groupby(["policy", "task"], as_index=False)[list(METRICS)].mean()
    rows = []
    for task in t1["task"].drop_duplicates():
        one = t1[t1["task"] == task].set_index("policy")
        three = means[means["task"] == task].set_index("policy")
        policies = [p for p in one.index if p in three.index]
        for metric in METRICS:
            for i, a in enumerate(policies):
                for b in policies[i + 1:]:
                    d1 = one.loc[a, metric] - one.loc[b, metric]
                    d3 = three.loc[a, metric] - three.loc[b, metric]
                    if d1 * d3 >= 0:
                        continue
                    hi, lo = (a, b) if d1 > 0 else (b, a)
                    rows.append({"task": task, "metric": metric,
                                 "table1": f"{hi} {one.loc[hi, metric]:g} > "
                                           f"{lo} {one.loc[lo, metric]:g}",
                                 "table3_mean": f"{lo} {three.loc[lo, metric]:.3f} > "
                                                f"{hi} {three.loc[hi, metric]:.3f}"})
    return pd.DataFrame(rows, columns=["task", "metric", "table1", "table3_mean"])


def _markdown(frame: pd.DataFrame) -> str:
    head = list(frame.columns)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in row)
              + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def report() -> str:
    """The Markdown block docs/paper_notes.md quotes."""
    return "\n\n".join([
        "Table 1 cells that are not the network mean of Table 3 (beyond rounding):",
        _markdown(table1_vs_table3()),
        "Best of ASA / n-ASA over the best baseline (RoHE), from Table 1 and from Table 3's "
        "network means:",
        _markdown(headline_ratios()),
        "Table 3 rows that repeat another policy's numbers:",
        _markdown(repeated_rows()),
        "Pairs of policies that Table 1 and Table 3's network means rank in opposite orders:",
        _markdown(ranking_changes())]) + "\n"


if __name__ == "__main__":
    print(report(), end="")
