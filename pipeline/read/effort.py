"""Effort-matched comparison: success at equal human effort, so that a policy cannot win
by calling humans less (RoHE = 100 S / (1 + E) rewards a small E as much as a large S).

Success within an effort budget. A job's run is the curve t -> (E(t), S(t)) of cumulative
human effort and cumulative success (both non-decreasing). Its success at budget e is the
most success it had while its effort was at most e:
    S_e = max { S(t) : E(t) <= e },
linear between the recorded rows (`curve` points of the job, pipeline.read.aggregate keeps
CURVE_POINTS evenly spaced rows). `step_e` is when that happened (steps elapsed); a job whose
final effort is below e never spent the budget and keeps its final success (flagged
`reached = False`: it had the whole run, the others less).

Budgets. Per task x network panel: the base budget is the smallest final effort of any job
of the panel that called a human at all (jobs with zero final effort are flagged), and the
budgets are FRACTIONS of it, so every other job of the panel reaches every budget. Per
policy and budget: the mean of S_e over seeds with a 95% bootstrap interval
(`pipeline.read.intervals`), the mean step at which it was reached, and how many seeds never
reached it. Written by `fleetpipe aggregate` as tables/effort_matched.{md,csv}; the figure
(figures/effort_matched.{png,pdf}) is `pipeline.read.figures.effort_figure`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from pipeline.read.intervals import bootstrap
from pipeline.read.labels import label as _label
from pipeline.read.labels import ordered

FRACTIONS = (0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class AtBudget:
    """Per budget (b,): success within it, the step it was reached at, whether it was."""

    success: np.ndarray
    step: np.ndarray
    reached: np.ndarray


def success_at_effort(effort: np.ndarray, success: np.ndarray, steps: np.ndarray,
                      budgets: np.ndarray) -> AtBudget:
    """S_e and step_e of one job (module docstring) at each budget e >= 0.

    effort, success, steps: (k,) rows of the job in step order (effort and success
    non-decreasing; a row holds the counters after step `steps`, 0-based); budgets: (b,).
    `step` is in steps elapsed: the run starts from (E, S) = (0, 0) after 0 steps."""
    effort = np.concatenate([[0.0], np.asarray(effort, dtype=np.float64)])
    success = np.concatenate([[0.0], np.asarray(success, dtype=np.float64)])
    steps = np.concatenate([[0.0], np.asarray(steps, dtype=np.float64) + 1.0])
    budgets = np.asarray(budgets, dtype=np.float64)
    if np.any(np.diff(effort) < 0):
        raise ValueError("cumulative effort must be non-decreasing")
    if np.any(budgets < 0):
        raise ValueError("effort budgets must be >= 0")
    k = np.searchsorted(effort, budgets, side="right")  # first row with effort > budget
    inside = k < len(effort)
    last = np.minimum(k, len(effort)) - 1  # last row with effort <= budget
    nxt = np.minimum(k, len(effort) - 1)
    span = effort[nxt] - effort[last]
    frac = np.where(inside & (span > 0), (budgets - effort[last]) / np.where(span > 0, span, 1),
                    0.0)
    out_success = success[last] + frac * (success[nxt] - success[last])
    out_step = steps[last] + frac * (steps[nxt] - steps[last])
    reached = effort[-1] >= budgets
    return AtBudget(out_success, out_step, reached)


def curve(job: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (job.curves["cum_human_effort"], job.curves["cum_successes"],
            np.asarray(job.steps, dtype=np.float64))


def panels(jobs: list[Any]) -> dict[tuple[str, str], list[Any]]:
    panels: dict[tuple[str, str], list[Any]] = {}
    for job in sorted(jobs, key=lambda j: j.job_id):
        panels.setdefault((job.spec["task"], job.spec["network"]), []).append(job)
    return panels


def panel_budgets(panel: list[Any], fractions: tuple[float, ...]) -> np.ndarray | None:
    """The budgets of one task x network panel: `fractions` of the smallest final effort of
    any of its jobs that called a human (module docstring); None when none did."""
    finals = np.array([curve(j)[0][-1] for j in panel])
    positive = finals[finals > 0]
    if positive.size == 0:
        return None
    return float(positive.min()) * np.asarray(fractions, dtype=np.float64)


def seed_success_at_effort(jobs: list[Any], fraction: float = 1.0) -> pd.DataFrame:
    """One row per job of every panel that has a budget: task, network, policy, seed,
    budget (`fraction` of the panel's base budget), success (S_e within it), reached. The
    per-seed values behind one column of `effort_matched_table` (claim (a) at equal effort,
    `pipeline.read.claims`)."""
    rows = []
    for (task, network), panel in panels(jobs).items():
        budgets = panel_budgets(panel, (fraction,))
        if budgets is None:
            continue
        for job in panel:
            at = success_at_effort(*curve(job), budgets)
            rows.append({"task": task, "network": network, "policy": job.spec["policy"],
                         "seed": int(job.spec["seed"]), "budget": float(budgets[0]),
                         "success": float(at.success[0]), "reached": bool(at.reached[0])})
    return pd.DataFrame(rows, columns=["task", "network", "policy", "seed", "budget",
                                       "success", "reached"])


def effort_matched_table(jobs: list[Any], fractions: tuple[float, ...] = FRACTIONS
                         ) -> pd.DataFrame:
    """One row per task x network x budget x policy: task, network, fraction, budget,
    policy, n_seeds, success_mean, success_low, success_high (95% over seeds),
    step_mean (steps elapsed when the budget was reached, mean over seeds), n_not_reached,
    final_effort_mean, final_success_mean. `jobs` (one variant): objects with job_id,
    spec {task, network, policy, seed}, steps and curves {cum_human_effort,
    cum_successes} (pipeline.read.aggregate.JobResult)."""
    rows = []
    for (task, network), panel in panels(jobs).items():
        budgets = panel_budgets(panel, fractions)
        if budgets is None:
            continue
        by_policy: dict[str, list[Any]] = {}
        for job in panel:
            by_policy.setdefault(job.spec["policy"], []).append(job)
        for policy in ordered(by_policy, "policy"):
            seeds = sorted(by_policy[policy], key=lambda j: j.spec["seed"])
            at = [success_at_effort(*curve(j), budgets) for j in seeds]
            success = np.stack([a.success for a in at])  # (seeds, budgets)
            step = np.stack([a.step for a in at])
            reached = np.stack([a.reached for a in at])
            for b, fraction in enumerate(fractions):
                interval = bootstrap({"s": success[:, b]}, lambda m: m["s"])
                rows.append({
                    "task": task, "network": network, "fraction": float(fraction),
                    "budget": float(budgets[b]), "policy": policy, "n_seeds": len(seeds),
                    "success_mean": interval.estimate,
                    "success_low": interval.low if len(seeds) > 1 else np.nan,
                    "success_high": interval.high if len(seeds) > 1 else np.nan,
                    "step_mean": float(step[:, b].mean()),
                    "n_not_reached": int((~reached[:, b]).sum()),
                    "final_effort_mean": float(np.mean([curve(j)[0][-1] for j in seeds])),
                    "final_success_mean": float(np.mean([curve(j)[1][-1] for j in seeds]))})
    columns = ["task", "network", "fraction", "budget", "policy", "n_seeds", "success_mean",
               "success_low", "success_high", "step_mean", "n_not_reached",
               "final_effort_mean", "final_success_mean"]
    out = pd.DataFrame(rows, columns=columns)
    if out.empty:
        return out
    rank = {"task": {t: i for i, t in enumerate(ordered(out["task"], "task"))},
            "network": {n: i for i, n in enumerate(ordered(out["network"], "network"))},
            "policy": {p: i for i, p in enumerate(ordered(out["policy"], "policy"))}}
    out = out.assign(**{f"_{k}": out[k].map(v) for k, v in rank.items()})
    out = out.sort_values(["_task", "_network", "fraction", "_policy"], kind="stable")
    return out.drop(columns=[f"_{k}" for k in rank]).reset_index(drop=True)


def _num(x: float, digits: int = 1) -> str:
    return "-" if x != x else f"{x:,.{digits}f}"


def effort_matched_markdown(table: pd.DataFrame, title: str, scope_line: str | None) -> str:
    """tables/effort_matched.md: per panel, one row per policy, one column per budget
    ('mean [low, high]', † = some seeds never spent the budget)."""
    lines = [f"# {title}", ""]
    if scope_line:
        lines += [f"Scope: {scope_line}.", ""]
    lines += ["Success within an effort budget: the most cumulative success a job had while "
              "its cumulative human effort was at most the budget (linear between recorded "
              "rows); mean over seeds [95% bootstrap interval]. Budgets are fractions of the "
              "smallest final effort of any job of the panel that called a human, so every "
              "job spends them (except those marked †, which stayed below: their final "
              "success). 'Steps elapsed (1)': mean over seeds of when the largest budget was reached.",
              ""]
    if table.empty:
        return "\n".join(lines + ["No job called a human: nothing to compare.", ""])
    for (task, network), panel in table.groupby(["task", "network"], sort=False):
        fractions = sorted(set(panel["fraction"]))
        budgets = {f: panel.loc[panel["fraction"] == f, "budget"].iloc[0] for f in fractions}
        lines += [f"## {_label(task)}, {_label(network)}", ""]
        head = ["Policy", "Seeds", *[f"E ≤ {_num(budgets[f], 0)} ({f:g})" for f in fractions],
                "Steps elapsed (1)", "Final effort", "Final success"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for policy, rows in panel.groupby("policy", sort=False):
            rows = rows.set_index("fraction")
            cells = []
            for f in fractions:
                r = rows.loc[f]
                text = _num(r["success_mean"])
                if r["success_low"] == r["success_low"]:
                    text += f" [{_num(r['success_low'])}, {_num(r['success_high'])}]"
                cells.append(text + (" †" if r["n_not_reached"] else ""))
            last = rows.loc[fractions[-1]]
            lines.append("| " + " | ".join([_label(policy), str(int(last["n_seeds"])),
                                           *cells, _num(last["step_mean"], 0),
                                           _num(last["final_effort_mean"], 0),
                                           _num(last["final_success_mean"])]) + " |")
        lines.append("")
    return "\n".join(lines)


def effort_outputs(jobs: list[Any], sweep_name: str, scope_line: str | None) -> dict[str, str]:
    """{file name: text} of the effort-matched table (tables/effort_matched.md and .csv)."""
    table = effort_matched_table(jobs)
    title = f"Success at equal human effort ({sweep_name})"
    return {"effort_matched.md": effort_matched_markdown(table, title, scope_line),
            "effort_matched.csv": table.to_csv(index=False, lineterminator="\n")}
