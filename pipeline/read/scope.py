"""What a comparison with the paper compares: the subset of tasks, networks and seeds a
sweep holds and the settings that differ from the paper's, in one line for every table
that sets our numbers beside the paper's (e.g. "ours: 1 of 4 tasks (ball_balance), mean
over 2 of 5 networks (always, mixed_scarce), 2 seeds (paper: 3), T = 1,000 (paper:
10,000), 20 robots (paper: 100), 2 humans (paper: 5)")."""

from __future__ import annotations

import pandas as pd

PAPER_TASKS = ("allegro_hand", "anymal", "ball_balance", "humanoid")
PAPER_NETWORKS = ("always", "mixed_scarce", "ookla", "5g", "changing_scarce")
PAPER_SEEDS = 3
PAPER_SETTINGS = (("steps", "T = {:,}", 10_000), ("n_robots", "{:,} robots", 100),
                  ("n_humans", "{:,} humans", 5), ("t_T", "t_T = {}", 5), ("t_R", "t_R = {}", 5))


def _subset(present: list[str], universe: tuple[str, ...], noun: str) -> str:
    ordered = [v for v in universe if v in present] + sorted(v for v in present
                                                             if v not in universe)
    known = sum(v in universe for v in present)
    return f"{known} of {len(universe)} {noun} ({', '.join(ordered)})"


def seeds_text(counts: pd.Series) -> str:
    """'2 seeds' or '1-3 seeds per cell', with the paper's count beside it."""
    if counts.empty:
        return "no seeds"
    low, high = int(counts.min()), int(counts.max())
    text = f"{low} seed{'s' if low != 1 else ''}" if low == high else f"{low}-{high} seeds per cell"
    return text + ("" if low == high == PAPER_SEEDS else f" (paper: {PAPER_SEEDS})")


def scope(frame: pd.DataFrame) -> dict[str, object]:
    """The subset and settings of the jobs in `frame` (one row per job: task, network,
    policy, seed and the setting columns of `pipeline.read.aggregate.results_frame`):
    {tasks, networks, seeds_per_cell: [min, max], settings: {field: value(s)}, line}."""
    tasks = sorted(set(frame["task"]))
    networks = sorted(set(frame["network"]))
    counts = frame.groupby(["task", "network", "policy"])["seed"].nunique()
    parts = [f"ours: {_subset(tasks, PAPER_TASKS, 'tasks')}",
             f"mean over {_subset(networks, PAPER_NETWORKS, 'networks')}",
             seeds_text(counts)]
    settings = {}
    for column, fmt, paper in PAPER_SETTINGS:
        if column not in frame:
            continue
        values = sorted(set(frame[column].tolist()))
        settings[column] = values
        if values != [paper]:
            shown = "/".join(fmt.format(v) for v in values)
            parts.append(f"{shown} (paper: {paper:,})")
    return {"tasks": tasks, "networks": networks,
            "seeds_per_cell": [int(counts.min()), int(counts.max())] if len(counts) else [0, 0],
            "settings": settings, "line": ", ".join(parts)}
