"""Human effort beside the paper's: for each task, network and policy of a sweep, the effort
its jobs spent next to the effort the paper's Table 3 implies for that cell.

The paper prints RoHE = 100 S / (1 + E) and cumulative success S, not the effort E, so a
cell's effort is E = 100 S / RoHE - 1 (over the paper's T = 10,000 steps with H = 5
humans; `implied_efforts`). Two kinds of cell are flagged: one above H x T = 50,000, what
five humans can give, is capped there; one whose RoHE, printed to two decimals, leaves E
uncertain by more than 15% (+-0.005 / RoHE) is kept as printed. Both are means over seeds of
a ratio, so E is only approximate (docs/paper_notes.md).

Ours (`effort_against_paper`): the mean final cumulative human effort over a cell's seeds,
scaled to the paper's 10,000 steps and 5 humans (E x 10,000 / T x 5 / H), and its ratio to
the paper's; `within` says whether it lies within WITHIN (15%) of it, the tolerance a
calibrated sweep is held to (`fleetpipe calibrate`). Written by `fleetpipe aggregate` as
tables/effort_vs_paper.{md,csv}.
"""

from __future__ import annotations

import pandas as pd

from pipeline.read.labels import label as _label

REFERENCE_STEPS, REFERENCE_HUMANS = 10_000, 5  # the paper's T and H (Section 5)
WITHIN = 0.15  # relative: how close a calibrated effort must come to its target
PRECISE_WITHIN = 0.15  # a cell's printed RoHE must fix its effort this well (relative)


def implied_efforts() -> pd.DataFrame:
    """One row per Table 3 cell with a positive RoHE: network, task, policy, effort (per
    10,000 steps and 5 humans, capped at H x T), implied (before the cap), capped (bool),
    uncertainty (relative, from RoHE's two printed decimals) and note (why the cell needs
    care; empty when it does not)."""
    from pipeline.read.results import reference_tables

    t3 = reference_tables()[1]
    t3 = t3[t3["rohe_mean"] > 0]
    most = float(REFERENCE_STEPS * REFERENCE_HUMANS)
    implied = 100.0 * t3["cumulative_success_mean"] / t3["rohe_mean"] - 1.0
    out = pd.DataFrame({"network": t3["network"], "task": t3["task"], "policy": t3["policy"],
                        "implied": implied, "effort": implied.clip(lower=0.0, upper=most),
                        "capped": implied > most, "uncertainty": 0.005 / t3["rohe_mean"]})
    notes = []
    for r in out.itertuples():
        parts = []
        if r.capped:
            parts.append(f"Table 3 implies {r.implied:,.0f}, above H x T = {most:,.0f}: capped")
        if r.uncertainty > PRECISE_WITHIN:
            parts.append(f"RoHE printed to two decimals: E uncertain by "
                         f"+-{100 * r.uncertainty:.0f}%")
        notes.append("; ".join(parts))
    return out.assign(note=notes).reset_index(drop=True)


def effort_against_paper(frame: pd.DataFrame) -> pd.DataFrame:
    """Per (task, network, policy) of `frame` (one row per finished job, with task, network,
    policy, n_robots, n_humans, steps and cumulative_human_effort): n_seeds, ours (mean
    effort per 10,000 steps and 5 humans), paper (Table 3's, NaN where it has no cell),
    ratio (ours / paper), within (|ratio - 1| <= WITHIN) and the paper cell's note. Jobs of
    a cell with different lengths or human counts are scaled one by one."""
    columns = ["task", "network", "policy", "n_seeds", "ours", "paper", "ratio", "within",
               "note"]
    if frame.empty:
        return pd.DataFrame(columns=columns)
    scaled = frame["cumulative_human_effort"].astype(float) * (
        REFERENCE_STEPS / frame["steps"].astype(float)) * (
        REFERENCE_HUMANS / frame["n_humans"].astype(float))
    ours = (frame.assign(scaled=scaled).groupby(["task", "network", "policy"], sort=True)
            .agg(n_seeds=("scaled", "size"), ours=("scaled", "mean")).reset_index())
    paper = implied_efforts()[["task", "network", "policy", "effort", "note"]]
    merged = ours.merge(paper.rename(columns={"effort": "paper"}),
                        on=["task", "network", "policy"], how="left")
    merged["ratio"] = merged["ours"] / merged["paper"]
    merged["within"] = (merged["ratio"] - 1.0).abs() <= WITHIN
    merged["note"] = merged["note"].fillna("no Table 3 cell")
    return merged[columns]


def effort_against_paper_markdown(table: pd.DataFrame, title: str) -> str:
    """The table as markdown: one row per cell, the count of cells within WITHIN on top."""
    from pipeline.read.render import markdown_table

    known = table[table["paper"].notna()]
    lines = [f"# {title}", "",
             f"Human effort per 10,000 steps and 5 humans: ours (mean over seeds) beside the "
             f"effort the paper's Table 3 implies (100 S / RoHE - 1). "
             f"{int(known['within'].sum())} of {len(known)} cells with a Table 3 value are "
             f"within {100 * WITHIN:.0f}% of it.", ""]
    rows = [[_label(r.task), _label(r.network), _label(r.policy), str(int(r.n_seeds)),
             f"{r.ours:,.0f}", "-" if pd.isna(r.paper) else f"{r.paper:,.0f}",
             "-" if pd.isna(r.ratio) else f"{r.ratio:.2f}",
             "-" if pd.isna(r.paper) else ("yes" if r.within else "no"), r.note]
            for r in table.itertuples()]
    header = ["Task", "Network", "Policy", "Seeds", "Effort (ours)", "Effort (paper)",
              "Ours / paper", f"Within {100 * WITHIN:.0f}%", "Note"]
    return "\n".join(lines) + "\n" + markdown_table(header, rows)
