"""Reading a sweep's results and their statistics: the numbers behind the tables and figures.

`load_sweep(SWEEP)` reads every finished job (`pipeline.run.manifest.read_jobs` decides which
are), keeping its final values and downsampled curves; the functions below turn them into
the paper's tables as DataFrames (`pipeline.read.render` writes them, `pipeline.read.figures` draws
them, `pipeline.read.aggregate` runs the stage). Definitions: `pipeline/read/aggregate.py`'s
docstring.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.read.labels import PAPER_ORDER
from pipeline.run.manifest import downsample_indices, read_jobs
from workers.allocation import PROPOSED
from workers.job_spec import SETTING_DEFAULTS

REFERENCE_DIR = Path(__file__).resolve().parent / "reference"
POLICIES = PAPER_ORDER["policy"]  # the paper's row order
OURS = PROPOSED  # compared with the best of the others
TASKS = PAPER_ORDER["task"]
NETWORKS = PAPER_ORDER["network"]
# The fields that make two jobs of one cell different experiments, with the default values
# (rules.md#defaults).
SPEC_DEFAULTS: dict[str, Any] = {**{k: SETTING_DEFAULTS[k] for k in (
    "n_robots", "n_humans", "steps", "t_T", "t_R", "t_B", "backend")}, "overrides": {}}
VARIANT_FIELDS = tuple(SPEC_DEFAULTS)
# Final values read from the last Parquet row: name in the tables -> Parquet column.
FINAL_COLUMNS = {
    "rohe": "rohe", "cumulative_success": "cum_successes",
    "cumulative_human_effort": "cum_human_effort", "cumulative_idle": "cum_idle",
    "cumulative_hard_resets": "cum_hard_resets", "cumulative_reward": "cum_reward",
}
CURVE_COLUMNS = ("rohe", "cum_human_effort", "cum_idle", "cum_hard_resets", "cum_reward",
                 "cum_successes")
ABLATION_FIELDS = ("n_humans", "t_T", "t_R")  # Figures 11, 12, 13
ABLATION_FINALS = ("rohe", "cumulative_success", "cumulative_hard_resets", "cumulative_idle")
CURVE_POINTS = 400  # points kept per curve for the figures
METRICS = (("rohe", "RoHE"), ("cumulative_success", "Cumulative success"))


# --- reading a sweep ---------------------------------------------------------------------------

@dataclass(frozen=True)
class JobResult:
    """One finished job: its spec, final values and downsampled curves.

    `steps` (k,) int64 and each `curves[column]` (k,) float64 hold k <= CURVE_POINTS evenly
    spaced rows of the timeseries, always including the last one."""

    job_id: str
    spec: dict[str, Any]
    n_steps: int
    final: dict[str, float]
    steps: np.ndarray
    curves: dict[str, np.ndarray]


@dataclass
class Sweep:
    """What a sweep folder holds. `planned` maps job id -> spec for every job the manifest
    lists (empty without a manifest); `failed` job id -> error, `unfinished` the planned jobs
    neither finished nor failed, `unreadable` job id -> why its files could not be read."""

    path: Path
    jobs: list[JobResult]
    planned: dict[str, dict[str, Any]] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    unfinished: list[str] = field(default_factory=list)
    unreadable: dict[str, str] = field(default_factory=dict)
    manifest_name: str | None = None

    @cached_property
    def task_settings(self) -> dict[str, frozenset[str]]:
        """`task_learner_settings` of every job the folder knows (planned or finished)."""
        return task_learner_settings([*self.planned.values(), *(j.spec for j in self.jobs)])

    def variant(self, spec: dict[str, Any]) -> str:
        """`variant_of(spec)` in this sweep: a task's own learner settings left out."""
        return variant_of(spec, self.task_settings)

    @property
    def name(self) -> str:
        """The manifest's sweep name, else the folder's name."""
        return self.manifest_name or self.path.resolve().name


def read_job(job_dir: Path, curve_points: int = CURVE_POINTS) -> JobResult:
    """Read one finished job folder; raises ValueError when a file is missing or malformed."""
    import pyarrow.parquet as pq

    summary_path, parquet_path = job_dir / "summary.json", job_dir / "timeseries.parquet"
    try:
        summary = json.loads(summary_path.read_text())
        table = pq.read_table(parquet_path, columns=["step", *CURVE_COLUMNS])
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{type(exc).__name__}: {exc}") from exc
    # The driver's rule for a finished job (docs/DESIGN.md, "Sweep folder and hooks").
    if not isinstance(summary, dict) or not isinstance(summary.get("final"), dict):
        raise ValueError("summary.json has no 'final' metrics")
    if summary.get("job_id", job_dir.name) != job_dir.name:
        raise ValueError(f"summary.json is job {summary.get('job_id')!r}, not {job_dir.name!r}")
    spec = summary.get("spec")
    missing = [k for k in ("task", "network", "policy", "seed") if k not in (spec or {})]
    if missing:
        raise ValueError(f"summary.json spec lacks {missing}")
    if table.num_rows == 0 or table.num_rows != int(spec.get("steps", table.num_rows)):
        raise ValueError(f"timeseries.parquet has {table.num_rows} rows, expected "
                         f"{spec.get('steps')} (one per step)")
    columns = {c: table.column(c).to_numpy().astype(np.float64) for c in CURVE_COLUMNS}
    rows = downsample_indices(table.num_rows, curve_points)
    final = {name: float(columns[col][-1]) for name, col in FINAL_COLUMNS.items()}
    return JobResult(job_id=str(summary.get("job_id", job_dir.name)), spec=dict(spec),
                     n_steps=int(table.num_rows), final=final,
                     steps=table.column("step").to_numpy().astype(np.int64)[rows],
                     curves={c: v[rows] for c, v in columns.items()})


def load_sweep(sweep_dir: str | os.PathLike, curve_points: int = CURVE_POINTS) -> Sweep:
    """Every finished job of the sweep folder (sorted by job id) with its curves, and what
    the folder says about the others (`pipeline.run.manifest.read_jobs`)."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"sweep folder not found: {sweep_dir}")
    manifest_path = sweep_dir / "manifest.json"
    name = None
    if manifest_path.is_file():
        try:
            manifest = json.loads(manifest_path.read_text())
        except ValueError as exc:
            raise ValueError(f"{manifest_path} is not valid JSON: {exc}") from exc
        if not isinstance(manifest, dict):
            raise ValueError(f"{manifest_path}: expected a JSON object with 'jobs', got "
                             f"{type(manifest).__name__}")
        name = str(manifest["name"]) if manifest.get("name") else None
    jobs, planned, failed, unreadable, unfinished = [], {}, {}, {}, []
    for record in read_jobs(sweep_dir):
        if record.in_manifest:
            planned[record.job_id] = record.spec
        if record.state == "done":
            try:
                jobs.append(read_job(record.path, curve_points))
            except ValueError as exc:
                unreadable[record.job_id] = str(exc)
        elif record.state == "failed":
            failed[record.job_id] = (record.error or "").strip() or "(no error recorded)"
        elif record.state == "invalid":
            unreadable[record.job_id] = record.error or ""
        elif record.in_manifest:
            unfinished.append(record.job_id)
    return Sweep(sweep_dir, jobs, planned, failed, unfinished, unreadable, manifest_name=name)


# --- frames and tables ------------------------------------------------------------------------

def variant_of(spec: dict[str, Any],
               task_settings: dict[str, frozenset[str]] | None = None) -> str:
    """Canonical JSON of the fields that make a job a different experiment than its cell
    (everything but task, network, policy, seed); defaults fill absent fields. Policy
    hyperparameter overrides (`overrides.policy_params`) belong to the policy, like its section of
    configs/policies/<task>.yaml, so they do not make a variant: a sweep that tunes one
    policy still compares it with the others in one table. Likewise the learner settings
    `task_settings[task]` (`task_learner_settings`) belong to the task, like its defaults in
    workers.learner_config: a grid that pretrains each task on its own pair count is one
    experiment."""
    values = {k: spec.get(k, SPEC_DEFAULTS[k]) for k in VARIANT_FIELDS}
    if isinstance(values.get("overrides"), dict):
        values["overrides"] = {k: v for k, v in values["overrides"].items()
                               if k != "policy_params"}
        own = (task_settings or {}).get(str(spec.get("task")), frozenset())
        learner = values["overrides"].get("learner")
        if own and isinstance(learner, dict):
            learner = {k: v for k, v in learner.items() if k not in own}
            values["overrides"] = {**values["overrides"], "learner": learner}
            if not learner:
                del values["overrides"]["learner"]
    return json.dumps(values, sort_keys=True, default=str)


def task_learner_settings(specs: list[dict[str, Any]]) -> dict[str, frozenset[str]]:
    """Per task, the learner override keys (`overrides.learner`) that every job of that task
    among `specs` sets to one value: the config's setting for the task (e.g. its
    pretraining pairs), not an axis of the sweep. A key that varies within a task (an
    ablation over it) is not one."""
    values: dict[tuple[str, str], set[str]] = {}
    jobs: Counter[str] = Counter()  # per task
    setting: Counter[tuple[str, str]] = Counter()  # per (task, key): jobs that set it
    for spec in specs:
        task = str(spec.get("task"))
        jobs[task] += 1
        learner = (spec.get("overrides") or {}).get("learner") or {}
        for key, value in learner.items():
            setting[(task, key)] += 1
            values.setdefault((task, key), set()).add(
                json.dumps(value, sort_keys=True, default=str))
    out: dict[str, frozenset[str]] = {}
    for task in jobs:
        constant = {key for (t, key), seen in values.items()
                    if t == task and len(seen) == 1 and setting[(t, key)] == jobs[task]}
        out[task] = frozenset(constant)
    return out


def _cell_row(job_id: str, spec: dict[str, Any], variant: str) -> dict[str, Any]:
    row = {"job_id": job_id, "task": str(spec["task"]), "network": str(spec["network"]),
           "policy": str(spec["policy"]), "seed": int(spec["seed"]), "variant": variant}
    for key in VARIANT_FIELDS:
        if key != "overrides":
            row[key] = spec.get(key, SPEC_DEFAULTS[key])
    return row


def results_frame(sweep: Sweep) -> pd.DataFrame:
    """One row per finished job: job_id, task, network, policy, seed, variant, the variant
    fields, and the final values (FINAL_COLUMNS), sorted by job id."""
    rows = [{**_cell_row(j.job_id, j.spec, sweep.variant(j.spec)), **j.final}
            for j in sweep.jobs]
    columns = ["job_id", "task", "network", "policy", "seed", "variant",
               *[k for k in VARIANT_FIELDS if k != "overrides"], *FINAL_COLUMNS]
    return pd.DataFrame(rows, columns=columns)


def main_variant(variants: list[str]) -> str | None:
    """The variant with the most jobs; ties go to the centre of the ablations (the variant
    with the most jobs that differ from it in at most one ablation field: an ablation
    sweep's shared default cell, whatever its values), then to the one matching the default
    values (rules.md#defaults) in most fields, then to the smallest canonical string."""
    if not variants:
        return None
    counts = Counter(variants)
    parsed = {v: json.loads(v) for v in counts}

    def closeness(v: str) -> int:
        fields = parsed[v]
        return sum(json.dumps(fields[k], sort_keys=True) == json.dumps(SPEC_DEFAULTS[k])
                   for k in VARIANT_FIELDS)

    def one_axis_apart(a: dict[str, Any], b: dict[str, Any]) -> bool:
        if any(a[k] != b[k] for k in VARIANT_FIELDS if k not in ABLATION_FIELDS):
            return False
        return sum(a[k] != b[k] for k in ABLATION_FIELDS) <= 1

    def centrality(v: str) -> int:
        return sum(n for w, n in counts.items() if one_axis_apart(parsed[v], parsed[w]))

    return min(counts, key=lambda v: (-counts[v], -centrality(v), -closeness(v), v))


def _order(values, preferred: tuple[str, ...]) -> list[str]:
    """The distinct values, `preferred` ones first in its order, the rest alphabetically."""
    present = sorted(set(values))
    return [v for v in preferred if v in present] + [v for v in present if v not in preferred]


def _sort_cells(frame: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """Rows sorted by `keys` in the paper's orders (network 'mean' first), unknown names
    after the known ones, alphabetically."""
    orders = {"policy": POLICIES, "task": TASKS, "network": ("mean", *NETWORKS),
              "metric": tuple(m for m, _ in METRICS)}
    rank = {k: {v: i for i, v in enumerate(_order(frame[k], orders[k]))} for k in keys}
    sort_cols = [f"_{k}" for k in keys]
    frame = frame.assign(**{f"_{k}": frame[k].map(rank[k]) for k in keys})
    return frame.sort_values(sort_cols, kind="stable").drop(columns=sort_cols).reset_index(
        drop=True)


def table3(frame: pd.DataFrame) -> pd.DataFrame:
    """Per (network, policy, task): n_seeds, rohe_mean, rohe_std, cumulative_success_mean,
    cumulative_success_std (std over seeds, ddof = 1)."""
    keys = ["network", "policy", "task"]
    grouped = frame.groupby(keys, sort=True)
    out = grouped.agg(n_seeds=("seed", "nunique"), rohe_mean=("rohe", "mean"),
                      rohe_std=("rohe", "std"),
                      cumulative_success_mean=("cumulative_success", "mean"),
                      cumulative_success_std=("cumulative_success", "std")).reset_index()
    return _sort_cells(out, keys)


def table1(frame: pd.DataFrame) -> pd.DataFrame:
    """Per (policy, task): for each seed the mean over its networks, then over seeds:
    n_seeds, n_networks (fewest networks any seed has), rohe_mean, rohe_std,
    cumulative_success_mean, cumulative_success_std (ddof = 1)."""
    per_seed = frame.groupby(["policy", "task", "seed"], sort=True).agg(
        rohe=("rohe", "mean"), cumulative_success=("cumulative_success", "mean"),
        n_networks=("network", "nunique")).reset_index()
    out = per_seed.groupby(["policy", "task"], sort=True).agg(
        n_seeds=("seed", "nunique"), n_networks=("n_networks", "min"),
        rohe_mean=("rohe", "mean"), rohe_std=("rohe", "std"),
        cumulative_success_mean=("cumulative_success", "mean"),
        cumulative_success_std=("cumulative_success", "std")).reset_index()
    return _sort_cells(out, ["policy", "task"])


def best_baseline_ratios(table: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """Per group of `keys` (e.g. [task] or [network, task]) and metric: the best baseline
    (highest mean outside asa/n_asa), its mean, and asa / best and n_asa / best (NaN where a
    side is missing or the best is not positive). Reads columns policy, <metric>_mean."""
    rows = []
    for group, cells in table.groupby(keys, sort=True):
        group = group if isinstance(group, tuple) else (group,)
        means = cells.set_index("policy")
        for metric, _ in METRICS:
            col = f"{metric}_mean"
            base = means.loc[[p for p in means.index if p not in OURS], col].dropna()
            row = dict(zip(keys, group, strict=True))
            row["metric"] = metric
            if base.empty:
                row.update(best_baseline=None, best_baseline_mean=np.nan)
            else:
                # Highest mean; ties to the earlier policy of the paper's order.
                order = {p: i for i, p in enumerate(_order(base.index, POLICIES))}
                best = max(base.index, key=lambda p: (base[p], -order[p]))
                row.update(best_baseline=best, best_baseline_mean=float(base[best]))
            for ours in OURS:
                value = means[col].get(ours, np.nan)
                denom = row["best_baseline_mean"]
                row[f"{ours}_mean"] = float(value)
                row[f"{ours}_ratio"] = (float(value) / denom
                                        if denom == denom and denom > 0 else np.nan)
            rows.append(row)
    columns = [*keys, "metric", "best_baseline", "best_baseline_mean", "asa_mean", "asa_ratio",
               "n_asa_mean", "n_asa_ratio"]
    out = pd.DataFrame(rows, columns=columns)
    return _sort_cells(out, [*keys, "metric"])


def ablation_groups(jobs: list[JobResult], variant: str | None,
                    task_settings: dict[str, frozenset[str]] | None = None
                    ) -> dict[str, dict[str, Any]]:
    """For each ablation field (n_humans, t_T, t_R) with at least two values among the jobs
    that match the main variant in every other variant axis: {policy, network, values,
    jobs}. The policy/network pair is (asa, always) when present, else the pair with the
    most such jobs (ties: alphabetical)."""
    if variant is None:
        return {}
    base = json.loads(variant)
    out = {}
    for axis in ABLATION_FIELDS:
        matching = []
        for job in jobs:
            fields = json.loads(variant_of(job.spec, task_settings))
            if all(fields[k] == base[k] for k in VARIANT_FIELDS if k != axis):
                matching.append(job)
        pairs: dict[tuple[str, str], list[JobResult]] = {}
        for job in matching:
            pairs.setdefault((job.spec["policy"], job.spec["network"]), []).append(job)
        candidates = {pair: group for pair, group in pairs.items()
                      if len({j.spec.get(axis, base[axis]) for j in group}) >= 2}
        if not candidates:
            continue
        pair = ("asa", "always") if ("asa", "always") in candidates else min(
            candidates, key=lambda p: (-len(candidates[p]), p))
        group = sorted(candidates[pair], key=lambda j: j.job_id)
        out[axis] = {"policy": pair[0], "network": pair[1], "jobs": group,
                      "values": sorted({j.spec.get(axis, base[axis]) for j in group})}
    return out


def ablation_table(groups: dict[str, dict[str, Any]]) -> pd.DataFrame:
    """Final values of the ablation jobs (`ablation_groups`): per axis, task and value:
    policy, network, n_seeds and mean / sample std (ddof = 1) over seeds of RoHE,
    cumulative success, hard resets and idle time (the panels of Figures 11-13)."""
    rows = []
    for axis in ABLATION_FIELDS:
        if axis not in groups:
            continue
        group = groups[axis]
        for job in group["jobs"]:
            rows.append({"field": axis, "policy": group["policy"], "network": group["network"],
                         "task": job.spec["task"], "value": job.spec.get(axis), "seed": job.spec["seed"],
                         **{k: job.final[k] for k in ABLATION_FINALS}})
    columns = ["field", "policy", "network", "task", "value", "n_seeds"] + [
        f"{k}_{s}" for k in ABLATION_FINALS for s in ("mean", "std")]
    if not rows:
        return pd.DataFrame(columns=columns)
    frame = pd.DataFrame(rows)
    aggs: dict[str, Any] = {"n_seeds": ("seed", "nunique")}
    for k in ABLATION_FINALS:
        aggs[f"{k}_mean"] = (k, "mean")
        aggs[f"{k}_std"] = (k, "std")
    out = frame.groupby(["field", "policy", "network", "task", "value"], sort=True).agg(
        **aggs).reset_index()
    rank = {f: i for i, f in enumerate(ABLATION_FIELDS)}
    out = out.assign(_f=out["field"].map(rank), _t=out["task"].map(
        {t: i for i, t in enumerate(_order(out["task"], TASKS))}))
    out = out.sort_values(["_f", "_t", "value"], kind="stable").drop(columns=["_f", "_t"])
    return out[columns].reset_index(drop=True)


def reference_tables() -> tuple[pd.DataFrame, pd.DataFrame]:
    """The paper's Table 1 and Table 3 (pipeline/read/reference/*.csv) in our column names."""
    t1 = pd.read_csv(REFERENCE_DIR / "table1.csv")
    t3 = pd.read_csv(REFERENCE_DIR / "table3.csv")
    rename = {"rohe": "rohe_mean", "cumulative_success": "cumulative_success_mean"}
    return t1.rename(columns=rename), t3.rename(columns=rename)


def paper_comparison(t1: pd.DataFrame, t3: pd.DataFrame) -> pd.DataFrame:
    """Our means beside the paper's for every cell we have: network ('mean' = Table 1 level),
    policy, task, ours_rohe, paper_rohe, ours_cumulative_success, paper_cumulative_success."""
    ref1, ref3 = reference_tables()
    ours = pd.concat([t1.assign(network="mean"), t3], ignore_index=True)
    ref = pd.concat([ref1.assign(network="mean"), ref3], ignore_index=True)
    merged = ours.merge(ref, on=["network", "policy", "task"], how="left",
                        suffixes=("_ours", "_paper"))
    out = pd.DataFrame({
        "network": merged["network"], "policy": merged["policy"], "task": merged["task"],
        "n_seeds": merged["n_seeds"],
        "ours_rohe": merged["rohe_mean_ours"], "paper_rohe": merged["rohe_mean_paper"],
        "ours_cumulative_success": merged["cumulative_success_mean_ours"],
        "paper_cumulative_success": merged["cumulative_success_mean_paper"]})
    return _sort_cells(out, ["network", "task", "policy"])


def ratio_comparison(t1: pd.DataFrame, t3: pd.DataFrame) -> pd.DataFrame:
    """ASA / best baseline (and n-ASA / best baseline) for ours and the paper's, per task
    averaged over networks (network 'mean') and per network x task, for both metrics."""
    ref1, ref3 = reference_tables()
    ours = pd.concat([best_baseline_ratios(t1, ["task"]).assign(network="mean"),
                      best_baseline_ratios(t3, ["network", "task"])], ignore_index=True)
    paper = pd.concat([best_baseline_ratios(ref1, ["task"]).assign(network="mean"),
                       best_baseline_ratios(ref3, ["network", "task"])], ignore_index=True)
    keep = ["network", "task", "metric", "best_baseline", "best_baseline_mean", "asa_ratio",
            "n_asa_ratio"]
    merged = ours[keep].merge(paper[keep], on=["network", "task", "metric"], how="left",
                              suffixes=("_ours", "_paper"))
    return _sort_cells(merged, ["network", "task", "metric"])


def gain_over_best_baseline(t1: pd.DataFrame, t3: pd.DataFrame) -> pd.DataFrame:
    """Figure 5's numbers: 100 * (ours - best baseline) / best baseline per network ('mean' =
    Table 1 level) x task x metric, for ours in (asa, n_asa)."""
    frames = [best_baseline_ratios(t1, ["task"]).assign(network="mean"),
              best_baseline_ratios(t3, ["network", "task"])]
    ratios = pd.concat(frames, ignore_index=True)
    out = ratios[["network", "task", "metric", "best_baseline", "best_baseline_mean"]].copy()
    for ours in OURS:
        out[f"{ours}_gain_pct"] = 100.0 * (ratios[f"{ours}_ratio"] - 1.0)
    return out


# --- what is missing ---------------------------------------------------------------------------

def coverage_report(sweep: Sweep, frame: pd.DataFrame, variant: str | None) -> dict[str, Any]:
    """Which table cells have fewer seeds than planned, which are absent, which jobs failed,
    are unfinished or unreadable, and how many jobs other variants hold.

    Planned cells come from the manifest; without one, every (policy, task) pair present
    is expected on every network present, with the largest seed count of any cell."""
    main = frame[frame["variant"] == variant] if variant is not None else frame.iloc[0:0]
    have = main.groupby(["network", "policy", "task"])["seed"].nunique().to_dict()
    planned_main = [s for s in sweep.planned.values()
                    if {"task", "network", "policy", "seed"} <= set(s)
                    and sweep.variant(s) == variant]
    if planned_main:
        expected = Counter()
        seen = set()
        for s in planned_main:
            key = (s["network"], s["policy"], s["task"], s["seed"])
            if key not in seen:
                seen.add(key)
                expected[key[:3]] += 1
        source = "manifest"
    else:
        most = max(have.values(), default=0)
        pairs = set(zip(main["policy"], main["task"], strict=True))
        expected = Counter({(n, p, t): most for n in set(main["network"])
                            for p, t in pairs})
        source = "inferred from the finished jobs (no manifest)"
    fewer, absent = [], []
    for cell in sorted(expected):
        n = have.get(cell, 0)
        entry = {"network": cell[0], "policy": cell[1], "task": cell[2], "n_seeds": n,
                 "expected": expected[cell]}
        if n == 0:
            absent.append(entry)
        elif n < expected[cell]:
            fewer.append(entry)
    others = Counter(frame.loc[frame["variant"] != variant, "variant"]) if variant else Counter()
    return {"expected_from": source, "cells_fewer_seeds": fewer, "cells_missing": absent,
            "failed": dict(sorted(sweep.failed.items())), "unfinished": list(sweep.unfinished),
            "unreadable": dict(sorted(sweep.unreadable.items())),
            "other_variants": dict(sorted(others.items()))}
