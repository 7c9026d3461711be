"""The paper's figures from a sweep (rules.md#outputs), as PNG and PDF.

`FIGURES` (at the end) is the registry: one `FigureInfo` per figure (number, file stem,
caption, builder); `write_figures` draws each one the sweep supports, and the report page
takes its order and captions from it. What each shows:

- Figure 3 and Figures 6-10: one curve per policy over steps, in a grid of networks (rows)
  x tasks (columns); each curve is the mean over seeds with a one-standard-deviation band
  (sample std, ddof = 1; no band for one seed). Metrics: RoHE (3), cumulative human effort
  (6, the paper's "human actions"), idle time (7), hard resets (8), reward (9), successes (10).
- Figure 4: connection probabilities of each network of the sweep, robots in 10 consecutive
  groups (`workers.networks.group_means`), at t = 0 and, for time-varying networks, at the
  last step; drawn with `workers.networks.make_network` for the sweep's first seed.
- effort_matched: cumulative success against cumulative human effort per policy, networks x
  tasks (each job's curve and the mean over seeds of the success within each budget,
  `pipeline.read.effort`).
- Figure 5: percentage gain of ASA and n-ASA over the best baseline per network and task,
  and for the mean over networks (the numbers are in tables/gain_over_best_baseline.csv).
- Figures 11-13 (ablation sweeps): ASA on one network with n_humans, t_T or t_R varied, the
  other fields at the main variant's values; rows tasks, columns cumulative success, RoHE,
  cumulative hard resets, cumulative idle time; one curve per value.
- fleet_scale (the scale stage, beyond the paper): final RoHE, cumulative success and
  cumulative human effort against the fleet size N (log axis; H = N / 20), one line per
  policy with the mean over seeds and a one-standard-deviation error bar; rows the networks
  (and tasks), columns the three metrics (the numbers are in tables/scale.csv).
- Figure 2: the 2D toy (`pipeline.read.toy2d`).

Figures are drawn on `matplotlib.figure.Figure` objects with the Agg canvas (no pyplot
state, no display) and saved without timestamps, so the same sweep gives the same bytes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.read.effort import curve, panels, success_at_effort
from pipeline.read.labels import label as _label
from pipeline.read.plotting import new_figure, save_figure
from pipeline.read.results import (
    NETWORKS,
    OURS,
    POLICIES,
    TASKS,
    JobResult,
    Sweep,
    _order,
    ablation_groups,
    gain_over_best_baseline,
)

ABLATION_METRICS = (("cum_successes", "Cumulative success"), ("rohe", "RoHE"),
                    ("cum_hard_resets", "Cumulative hard resets"),
                    ("cum_idle", "Cumulative idle time"))
SCALE_METRICS = (("rohe", "RoHE"), ("cumulative_success", "Cumulative success"),
                 ("cumulative_human_effort", "Cumulative human effort"))
EFFORT_GRID_POINTS = 200  # budgets per mean curve of the effort-matched figure
# Policy -> (colour, line style, marker, line width). ASA and n-ASA often coincide (n-ASA is
# ASA with p = 1 on a perfect network): ASA is drawn wide and solid first, n-ASA narrow and
# dashed on top, with markers at offset steps, so both stay visible where they are equal.
POLICY_STYLES: dict[str, tuple[str, str, str | None, float]] = {
    "random": ("#7f7f7f", ":", None, 1.4), "ft": ("#8c564b", "-.", None, 1.3),
    "fe": ("#2ca02c", "--", None, 1.3), "fd": ("#1f77b4", "-", None, 1.3),
    "n_fd": ("#17becf", (0, (5, 1.5, 1, 1.5)), None, 1.3),
    "asa": ("#d62728", "-", "o", 2.6), "n_asa": ("#ff7f0e", (0, (4, 2)), "s", 1.3)}
POLICY_COLORS = {p: style[0] for p, style in POLICY_STYLES.items()}
DRAW_ORDER = ("random", "ft", "fe", "fd", "n_fd", "asa", "n_asa")  # later on top
MARKERS_PER_CURVE = 8
LEGEND_ENTRY_IN = 1.05  # width one legend entry needs at the default font size (inches)


def legend_columns(fig: Any, n_entries: int) -> int:
    """Legend columns that fit the figure's width: one row if it fits, else balanced rows."""
    fits = max(1, int(fig.get_figwidth() // LEGEND_ENTRY_IN))
    if n_entries <= fits:
        return n_entries
    rows = -(-n_entries // fits)
    return -(-n_entries // rows)


def mean_band(jobs: list[JobResult], column: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps (k,), mean (k,), std (k,)) of `column` over the jobs (one per seed), on the
    steps all of them share; std is NaN for a single job."""
    common = jobs[0].steps
    for job in jobs[1:]:
        common = np.intersect1d(common, job.steps)
    stack = np.stack([job.curves[column][np.searchsorted(job.steps, common)] for job in jobs])
    std = stack.std(axis=0, ddof=1) if len(jobs) > 1 else np.full(len(common), np.nan)
    return common, stack.mean(axis=0), std


def _policy_style(policy: str, n_points: int = 0) -> dict[str, Any]:
    """Line2D keyword arguments of a policy's curve (markers spread over `n_points`, each
    policy's offset so that two equal curves do not put their markers on one another)."""
    color, linestyle, marker, width = POLICY_STYLES.get(policy, ("k", "-", None, 1.3))
    style: dict[str, Any] = {"color": color, "linestyle": linestyle, "lw": width}
    if marker is not None:
        style.update(marker=marker, markersize=4.5 if width < 2 else 5.5,
                     markerfacecolor="white" if width < 2 else color)
        if n_points:
            every = max(1, n_points // MARKERS_PER_CURVE)
            style["markevery"] = ((DRAW_ORDER.index(policy) * every // 3) % every
                                  if policy in DRAW_ORDER else 0, every)
    return style


def _plot_band(ax: Any, steps: np.ndarray, mean: np.ndarray, std: np.ndarray, color: str,
               label: str, style: dict[str, Any] | None = None) -> None:
    ax.plot(steps, mean, label=label, **(style or {"color": color, "lw": 1.3}))
    if np.isfinite(std).any():
        ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2, lw=0)


def _clip_warmup(ax: Any, cells: list[list[JobResult]], column: str,
                 skip: float = 0.05) -> None:
    """Y limits from the curves after the first `skip` of the run: a ratio like RoHE swings
    wildly over the first steps (few successes over little effort) and would flatten the
    rest of the plot."""
    lows, highs = [], []
    for cell in cells:
        if not cell:
            continue
        steps, mean, std = mean_band(cell, column)
        late = steps >= skip * steps[-1]
        band = np.where(np.isfinite(std), std, 0.0)[late]
        lows.append((mean[late] - band).min())
        highs.append((mean[late] + band).max())
    if lows:
        low, high = min(lows), max(highs)
        pad = 0.05 * (high - low) if high > low else max(abs(high), 1.0) * 0.05
        ax.set_ylim(low - pad, high + pad)


def _grid_axes(fig: Any, n_rows: int, n_cols: int) -> np.ndarray:
    return np.asarray(fig.subplots(n_rows, n_cols, squeeze=False))


def curve_grid(jobs: list[JobResult], column: str, ylabel: str, title: str) -> Any:
    """Networks (rows) x tasks (columns), one mean curve with a std band per policy."""
    networks = _order({j.spec["network"] for j in jobs}, NETWORKS)
    tasks = _order({j.spec["task"] for j in jobs}, TASKS)
    policies = _order({j.spec["policy"] for j in jobs}, POLICIES)
    cells: dict[tuple[str, str, str], list[JobResult]] = {}
    for job in jobs:
        key = (job.spec["network"], job.spec["task"], job.spec["policy"])
        cells.setdefault(key, []).append(job)
    fig = new_figure(3.1 * len(tasks) + 0.6, 2.3 * len(networks) + 0.9)
    axes = _grid_axes(fig, len(networks), len(tasks))
    for r, network in enumerate(networks):
        for c, task in enumerate(tasks):
            ax = axes[r, c]
            for policy in _order(policies, DRAW_ORDER):
                cell = sorted(cells.get((network, task, policy), []), key=lambda j: j.job_id)
                if cell:
                    band = mean_band(cell, column)
                    _plot_band(ax, *band, POLICY_COLORS.get(policy, "k"), _label(policy),
                               _policy_style(policy, len(band[0])))
            if column == "rohe":
                _clip_warmup(ax, [cells.get((network, task, p), []) for p in policies], column)
    label_grid(axes, networks, tasks, ylabel, "step")
    policy_legend(fig, policies, title)
    return fig


def label_grid(axes: np.ndarray, networks: list[str], tasks: list[str], ylabel: str,
               xlabel: str) -> None:
    """Titles (tasks) on the top row, network + `ylabel` on the left, `xlabel` at the bottom."""
    for r, network in enumerate(networks):
        for c, task in enumerate(tasks):
            ax = axes[r, c]
            if r == 0:
                ax.set_title(_label(task))
            if c == 0:
                ax.set_ylabel(f"{_label(network)}\n{ylabel}")
            if r == len(networks) - 1:
                ax.set_xlabel(xlabel)
            ax.grid(alpha=0.3)


def policy_legend(fig: Any, policies: list[str], title: str) -> None:
    """One legend entry per policy below the panels, and the figure's title."""
    handles = [_legend_handle(POLICY_COLORS.get(p, "k"), _policy_style(p)) for p in policies]
    fig.legend(handles, [_label(p) for p in policies], loc="outside lower center",
               ncols=legend_columns(fig, len(policies)), frameon=False)
    fig.suptitle(title)


def _legend_handle(color: str, style: dict[str, Any] | None = None) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([], [], **(style or {"color": color, "lw": 2}))


def connection_probability_figure(specs: list[dict[str, Any]]) -> tuple[Any | None, list[str]]:
    """Figure 4: bars of the mean p of 10 robot groups per network (one spec per network,
    giving n_robots, seed, steps, data_dir and overrides.network_options). Returns (figure or None,
    notes about networks that could not be drawn)."""
    from workers.job import job_seeds
    from workers.networks import group_means, make_network

    drawn, notes = [], []
    for spec in specs:
        try:
            options = (spec.get("overrides") or {}).get("network_options") or {}
            network = make_network(spec["network"], int(spec.get("n_robots", 100)),
                                   seed=job_seeds(int(spec["seed"]))["network"], total_steps=int(spec.get("steps", 1)),
                                   data_dir=spec.get("data_dir"), **options)
        except (ValueError, OSError) as exc:
            notes.append(f"Figure 4: network {spec['network']} not drawn: {exc}")
            continue
        drawn.append((spec, network))
    if not drawn:
        return None, notes
    fig = new_figure(2.6 * len(drawn) + 0.4, 2.8)
    axes = _grid_axes(fig, 1, len(drawn))[0]
    n_groups = min(10, min(network.n_robots for _, network in drawn))
    for ax, (spec, network) in zip(axes, drawn, strict=True):
        groups = np.arange(n_groups)
        start = group_means(network.initial_p, n_groups)
        if network.time_varying:
            end = group_means(network.p(network.total_steps - 1), n_groups)
            ax.bar(groups - 0.2, start, 0.4, color="#1f77b4", label="t = 0")
            ax.bar(groups + 0.2, end, 0.4, color="#ff7f0e",
                   label=f"t = {network.total_steps - 1}")
            ax.legend(fontsize=7, frameon=False, loc="upper center", ncols=2)
        else:
            ax.bar(groups, start, 0.7, color="#1f77b4")
        ax.set_title(_label(spec["network"]))
        ax.set_ylim(0, 1.2 if network.time_varying else 1.05)
        ax.set_xticks(groups, [str(g + 1) for g in groups], fontsize=7)
        ax.set_xlabel("robot group")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("connection probability")
    n = int(drawn[0][0].get("n_robots", 100))
    fig.suptitle(f"Connection probabilities ({n} robots in {n_groups} groups, seed "
                 f"{drawn[0][0]['seed']})")
    return fig, notes


def gain_figure(gains: pd.DataFrame) -> Any:
    """Figure 5: rows RoHE and cumulative success, columns tasks; grouped bars per network
    (and the mean over networks) for ASA and n-ASA: 100 * (ours - best) / best."""
    tasks = _order(gains["task"], TASKS)
    networks = _order(gains.loc[gains["network"] != "mean", "network"], NETWORKS) + ["mean"]
    metrics = (("rohe", "RoHE gain over best baseline (%)"),
               ("cumulative_success", "Cum. success gain over best baseline (%)"))
    fig = new_figure(3.2 * len(tasks) + 0.6, 5.4)
    axes = _grid_axes(fig, 2, len(tasks))
    index = gains.set_index(["metric", "task", "network"])
    x = np.arange(len(networks))
    for r, (metric, ylabel) in enumerate(metrics):
        for c, task in enumerate(tasks):
            ax = axes[r, c]
            for k, ours in enumerate(OURS):
                values = [index[f"{ours}_gain_pct"].get((metric, task, n), np.nan)
                          for n in networks]
                ax.bar(x + (k - 0.5) * 0.38, np.nan_to_num(values, nan=0.0), 0.38,
                       color=POLICY_COLORS[ours], label=_label(ours))
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_xticks(x, [_label(n) if n != "mean" else "Mean" for n in networks],
                          rotation=45, ha="right", fontsize=7)
            if r == 0:
                ax.set_title(_label(task))
            if c == 0:
                ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(axis="y", alpha=0.3)
    handles = [_legend_handle(POLICY_COLORS[o]) for o in OURS]
    fig.legend(handles, [_label(o) for o in OURS], loc="outside lower center", ncols=2,
               frameon=False)
    fig.suptitle("Gain of ASA and n-ASA over the best baseline")
    return fig


def ablation_figure(group: dict[str, Any], field: str, symbol: str, number: int) -> Any:
    """Figures 11-13: rows tasks, columns the four ablation metrics, one curve per value."""
    jobs = group["jobs"]
    tasks = _order({j.spec["task"] for j in jobs}, TASKS)
    values = group["values"]
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    colors = {v: cmap(i / max(len(values) - 1, 1)) for i, v in enumerate(values)}
    fig = new_figure(3.0 * len(ABLATION_METRICS) + 0.4, 2.3 * len(tasks) + 0.9)
    axes = _grid_axes(fig, len(tasks), len(ABLATION_METRICS))
    for r, task in enumerate(tasks):
        for c, (column, ylabel) in enumerate(ABLATION_METRICS):
            ax = axes[r, c]
            for value in values:
                cell = [j for j in jobs if j.spec["task"] == task and j.spec.get(field) == value]
                if cell:
                    _plot_band(ax, *mean_band(cell, column), colors[value], f"{symbol}={value}")
            if r == 0:
                ax.set_title(ylabel)
            if c == 0:
                ax.set_ylabel(_label(task))
            if r == len(tasks) - 1:
                ax.set_xlabel("step")
            ax.grid(alpha=0.3)
    handles = [_legend_handle(colors[v]) for v in values]
    fig.legend(handles, [f"{symbol} = {v}" for v in values], loc="outside lower center",
               ncols=legend_columns(fig, len(values)), frameon=False)
    fig.suptitle(f"Figure {number}: {_label(group['policy'])} on {_label(group['network'])}, "
                 f"{symbol} varied")
    return fig


def scale_figure(table: pd.DataFrame) -> Any:
    """The scale stage (`pipeline.read.claims.scale_table`): rows (task, network), columns
    SCALE_METRICS; per policy the mean over seeds against N with a +-1 std bar, log x."""
    rows = [(t, n) for t in _order(table["task"], TASKS)
            for n in _order(table.loc[table["task"] == t, "network"], NETWORKS)]
    policies = _order(table["policy"], POLICIES)
    sizes = sorted({int(n) for n in table["n_robots"]})
    humans = dict(zip(table["n_robots"].astype(int), table["n_humans"].astype(int),
                      strict=False))
    several_tasks = table["task"].nunique() > 1
    fig = new_figure(3.2 * len(SCALE_METRICS) + 0.6, 2.5 * len(rows) + 1.0)
    axes = _grid_axes(fig, len(rows), len(SCALE_METRICS))
    for r, (task, network) in enumerate(rows):
        panel = table[(table["task"] == task) & (table["network"] == network)]
        for c, (metric, ylabel) in enumerate(SCALE_METRICS):
            ax = axes[r, c]
            for policy in _order(policies, DRAW_ORDER):
                line = panel[panel["policy"] == policy].sort_values("n_robots")
                if line.empty:
                    continue
                style = _policy_style(policy)
                style.pop("markevery", None)
                style.setdefault("marker", "o")
                ax.errorbar(line["n_robots"].to_numpy(np.float64),
                            line[f"{metric}_mean"].to_numpy(np.float64),
                            yerr=np.nan_to_num(line[f"{metric}_std"].to_numpy(np.float64)),
                            capsize=2.5, label=_label(policy), **style)
            ax.set_xscale("log")
            ax.set_xticks(sizes, [f"{n:,}\n(H={humans[n]:,})" for n in sizes], fontsize=7)
            ax.minorticks_off()
            if r == 0:
                ax.set_title(ylabel)
            if c == 0:
                ax.set_ylabel(f"{_label(task)}\n{_label(network)}" if several_tasks
                              else _label(network))
            if r == len(rows) - 1:
                ax.set_xlabel("robots N (humans H = N / 20)")
            ax.grid(alpha=0.3)
    policy_legend(fig, policies, "Fleet scale: final values against the fleet size (mean "
                  "over seeds, ±1 std)")
    return fig


def effort_figure(jobs: list[Any], title: str) -> Any:
    """Cumulative success against cumulative human effort: networks (rows) x tasks
    (columns); per policy each job's curve (thin) and the mean over seeds of S_e (thick)
    up to its seeds' smallest final effort (`pipeline.read.effort.success_at_effort`); a dotted
    line at the panel's base budget (the effort-matched table's largest budget)."""
    by_panel = panels(jobs)
    networks = _order({n for _, n in by_panel}, NETWORKS)
    tasks = _order({t for t, _ in by_panel}, TASKS)
    policies = _order({j.spec["policy"] for j in jobs}, POLICIES)
    fig = new_figure(max(3.1 * len(tasks) + 0.6, 5.0), 2.4 * len(networks) + 0.9)
    axes = np.asarray(fig.subplots(len(networks), len(tasks), squeeze=False))
    for r, network in enumerate(networks):
        for c, task in enumerate(tasks):
            ax = axes[r, c]
            panel = by_panel.get((task, network), [])
            finals = [float(curve(j)[0][-1]) for j in panel]
            for policy in policies:
                seeds = [j for j in panel if j.spec["policy"] == policy]
                if not seeds:
                    continue
                color = POLICY_COLORS.get(policy, "k")
                for job in seeds:
                    effort, success, _ = curve(job)
                    ax.plot(effort, success, color=color, lw=0.6, alpha=0.35)
                top = min(float(curve(j)[0][-1]) for j in seeds)
                if top > 0:
                    grid = np.linspace(0.0, top, EFFORT_GRID_POINTS)
                    mean = np.mean([success_at_effort(*curve(j), grid).success
                                    for j in seeds], axis=0)
                    ax.plot(grid, mean, color=color, lw=1.6)
            positive = [f for f in finals if f > 0]
            if positive:
                ax.axvline(min(positive), color="k", ls=":", lw=0.8)
    label_grid(axes, networks, tasks, "cumulative success", "cumulative human effort")
    policy_legend(fig, policies, title)
    return fig


# ----------------------------------------------------------------------------- registry


class NotDrawn(Exception):  # noqa: N818 - a figure's answer, not an error
    """A builder's way of saying the sweep lacks what the figure needs: the message goes to
    the notes (none when empty)."""


@dataclass
class FigureInputs:
    """What the builders read: the sweep, its main variant's finished jobs (`main`),
    Tables 1 and 3 (None when not built), and the notes the figures add."""

    sweep: Sweep
    frame: pd.DataFrame
    variant: str | None
    t1: pd.DataFrame | None
    t3: pd.DataFrame | None
    notes: list[str]

    @cached_property
    def main(self) -> list[JobResult]:
        return [j for j in self.sweep.jobs
                if self.variant is not None and self.sweep.variant(j.spec) == self.variant]

    @cached_property
    def ablation_groups(self) -> dict[str, dict[str, Any]]:
        return ablation_groups(self.sweep.jobs, self.variant, self.sweep.task_settings)


@dataclass(frozen=True)
class FigureInfo:
    """One figure: the paper's number (None for figures of our own), the file stem in
    figures/ (.png and .pdf), a caption, and its builder: `build(inputs, info)` returns a
    matplotlib Figure, None when there is nothing to draw, or raises NotDrawn. With
    `needs_jobs` it is drawn only when the main variant has finished jobs."""

    number: int | None
    stem: str
    caption: str
    build: Callable[[FigureInputs, FigureInfo], Any]
    needs_jobs: bool = False

    @property
    def name(self) -> str:
        """"Figure 3"; for an unnumbered figure its stem: "Figure effort-matched"."""
        return f"Figure {self.number if self.number is not None else self.stem.replace('_', '-')}"


def _toy(inputs: FigureInputs, info: FigureInfo) -> Any:
    from pipeline.read.toy2d import toy_figure

    return toy_figure()


def _curves(column: str, ylabel: str) -> Callable[[FigureInputs, FigureInfo], Any]:
    def build(inputs: FigureInputs, info: FigureInfo) -> Any:
        return curve_grid(inputs.main, column, ylabel,
                          f"Figure {info.number}: {ylabel} (mean over seeds, ±1 std)")

    return build


def _probabilities(inputs: FigureInputs, info: FigureInfo) -> Any:
    main = inputs.main
    first_seed = min(j.spec["seed"] for j in main)
    by_network = {}
    for job in main:  # the lowest seed's job of each network (first by job id)
        if job.spec["seed"] == first_seed and job.spec["network"] not in by_network:
            by_network[job.spec["network"]] = job.spec
    fig, notes = connection_probability_figure([by_network[n]
                                                for n in _order(by_network, NETWORKS)])
    inputs.notes.extend(notes)
    return fig


def _gains(inputs: FigureInputs, info: FigureInfo) -> Any:
    if inputs.t1 is None or inputs.t3 is None:
        return None
    gains = gain_over_best_baseline(inputs.t1, inputs.t3)
    if not gains[[f"{o}_gain_pct" for o in OURS]].notna().any().any():
        raise NotDrawn("no cell has ASA or n-ASA beside a baseline with a positive mean (the "
                       "gain over a best baseline of 0 is undefined).")
    return gain_figure(gains)


def _ablation(field: str, symbol: str) -> Callable[[FigureInputs, FigureInfo], Any]:
    def build(inputs: FigureInputs, info: FigureInfo) -> Any:
        group = inputs.ablation_groups.get(field)
        return None if group is None else ablation_figure(group, field, symbol, info.number)

    return build


def _effort(inputs: FigureInputs, info: FigureInfo) -> Any:
    return effort_figure(inputs.main, "Cumulative success against cumulative human effort")


def _scale(inputs: FigureInputs, info: FigureInfo) -> Any:
    from pipeline.read.claims import scale_rows, scale_table

    table = scale_table(scale_rows(inputs.frame, inputs.variant))
    return scale_figure(table) if len(table) else None


# Every figure `fleetpipe aggregate` draws, in the paper's order; the report page shows
# them in this order with these captions. A figure is added with one entry here.
FIGURES: tuple[FigureInfo, ...] = (
    FigureInfo(2, "fig02_submodular_toy", "the 2D toy: coverage of a submodular pick",
               _toy),
    FigureInfo(3, "fig03_rohe", "RoHE over steps", _curves("rohe", "RoHE"),
               needs_jobs=True),
    FigureInfo(4, "fig04_connection_probabilities", "connection probabilities of the "
               "sweep's networks, robots in 10 groups", _probabilities, needs_jobs=True),
    FigureInfo(5, "fig05_gain_over_best_baseline", "gain of ASA and n-ASA over the best "
               "baseline", _gains),
    FigureInfo(6, "fig06_cum_human_actions", "cumulative human actions",
               _curves("cum_human_effort", "Cumulative human actions"), needs_jobs=True),
    FigureInfo(7, "fig07_cum_idle_time", "cumulative idle time",
               _curves("cum_idle", "Cumulative idle time"), needs_jobs=True),
    FigureInfo(8, "fig08_cum_hard_resets", "cumulative hard resets",
               _curves("cum_hard_resets", "Cumulative hard resets"), needs_jobs=True),
    FigureInfo(9, "fig09_cum_reward", "cumulative reward",
               _curves("cum_reward", "Cumulative reward"), needs_jobs=True),
    FigureInfo(10, "fig10_cum_successes", "cumulative success",
               _curves("cum_successes", "Cumulative success"), needs_jobs=True),
    FigureInfo(11, "fig11_ablation_n_humans", "ablation: number of humans",
               _ablation("n_humans", "N_human")),
    FigureInfo(12, "fig12_ablation_t_T", "ablation: t_T", _ablation("t_T", "t_T")),
    FigureInfo(13, "fig13_ablation_t_R", "ablation: t_R", _ablation("t_R", "t_R")),
    FigureInfo(None, "effort_matched", "cumulative success against cumulative human "
               "effort", _effort, needs_jobs=True),
    FigureInfo(None, "fleet_scale", "fleet scale: RoHE, cumulative success and human effort "
               "against the number of robots N (H = N / 20 humans)", _scale),
)


def figure_info(stem: str) -> FigureInfo | None:
    """The registry entry whose file stem is `stem`, or None."""
    return next((info for info in FIGURES if info.stem == stem), None)


def _numbers(numbers: list[int]) -> str:
    """[3, 4, 6, 7, 8, 9, 10] -> "3, 4 and 6-10"."""
    runs: list[list[int]] = []
    for n in sorted(numbers):
        if runs and n == runs[-1][-1] + 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    parts = [f"{r[0]}-{r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in runs]
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def write_figures(sweep: Sweep, frame: pd.DataFrame, variant: str | None,
                  t1: pd.DataFrame | None, t3: pd.DataFrame | None,
                  out_dir: Path) -> tuple[list[Path], list[str]]:
    """Every figure of `FIGURES` the sweep supports into `out_dir`; returns (paths, notes
    on what was not drawn and why). A figure that fails is reported in the notes and does
    not stop the others (the tables are already written)."""
    paths: list[Path] = []
    notes: list[str] = []
    out_dir.mkdir(parents=True, exist_ok=True)
    inputs = FigureInputs(sweep, frame, variant, t1, t3, notes)
    no_jobs = [info for info in FIGURES if info.needs_jobs] if not inputs.main else []
    for info in FIGURES:
        if info in no_jobs:
            if info is no_jobs[0]:
                numbered = [i.number for i in no_jobs if i.number is not None]
                notes.append(f"Figure{'s' if len(numbered) > 1 else ''} "
                             f"{_numbers(numbered)} not drawn: no finished job.")
            continue
        try:
            fig = info.build(inputs, info)
        except NotDrawn as skip:
            if str(skip):
                notes.append(f"{info.name} not drawn: {skip}")
            continue
        except Exception as exc:  # noqa: BLE001 - one figure must not cost the others
            notes.append(f"{info.name} not drawn: {type(exc).__name__}: {exc}")
            continue
        if fig is not None:
            paths.extend(save_figure(fig, out_dir / info.stem))
    return paths, notes
