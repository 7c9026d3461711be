"""Aggregation: the paper's tables (and, through `pipeline.figures`, its figures) from a sweep.

`aggregate_sweep(SWEEP)` reads every finished job (`SWEEP/jobs/<job_id>/summary.json` and
`timeseries.parquet`, docs/DESIGN.md "Job output") and writes

    SWEEP/tables/table1.{md,csv,tex}      per policy x task, averaged over networks
    SWEEP/tables/table3.{md,csv,tex}      per network x policy x task
    SWEEP/tables/paper_comparison.{md,csv,tex}   our numbers beside the paper's
    SWEEP/tables/asa_vs_best_baseline.{md,csv,tex}  ASA (and n-ASA) / best baseline, both
    SWEEP/tables/gain_over_best_baseline.csv     the numbers behind Figure 5
    SWEEP/tables/NOTES.md, report.json    what is missing, failed or left out
    SWEEP/figures/fig02 .. fig13 (.png and .pdf)

Definitions (SPEC section 7):
- A job's final values are the last row of its Parquet (the source of truth); `rohe` is
  100 * cum_successes / (1 + cum_human_effort).
- Table 3 cell (network, policy, task): mean and sample standard deviation (ddof = 1; empty
  with one seed) over seeds of the final RoHE and the final cumulative success.
- Table 1 cell (policy, task): for each seed the mean over the networks that seed has,
  then mean and sample std over seeds (the paper's Table 1 is the network mean of Table 3).
- A sweep may mix variants (jobs that differ in n_humans, t_T, t_R, t_B, n_robots, steps,
  backend or overrides: the ablations). Tables 1 and 3 use the main variant: the one with
  the most jobs, ties going to the variant closest to SPEC's defaults; the others are
  counted in the notes and drawn in Figures 11-13.
- Best baseline: the policy outside {asa, n_asa} with the highest mean in that cell.
Everything is sorted before it is written, so the output is a function of the finished jobs
alone: aggregating the same jobs twice gives byte-identical tables and figures.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tasks.atomic import write_text_atomic

REFERENCE_DIR = Path(__file__).resolve().parent / "reference"
POLICIES = ("random", "ft", "fe", "fd", "n_fd", "n_asa", "asa")  # the paper's row order
OURS = ("asa", "n_asa")
TASKS = ("allegro_hand", "anymal", "ball_balance", "humanoid")
NETWORKS = ("always", "mixed_scarce", "ookla", "5g", "changing_scarce")
LABELS = {
    "random": "Random", "ft": "FT", "fe": "FE", "fd": "FD", "n_fd": "n-FD",
    "n_asa": "n-ASA", "asa": "ASA",
    "allegro_hand": "Allegro Hand", "anymal": "ANYmal", "ball_balance": "Ball Balance",
    "humanoid": "Humanoid",
    "always": "Always", "mixed_scarce": "Mixed-Scarce", "ookla": "Ookla", "5g": "5G",
    "changing_scarce": "Changing-Scarce", "gilbert_elliott": "Gilbert-Elliott",
}
SPEC_DEFAULTS: dict[str, Any] = {"n_robots": 100, "n_humans": 5, "steps": 10_000, "t_T": 5,
                                 "t_R": 5, "t_B": 5, "backend": "cpu", "overrides": {}}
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
FAILED_STATES = {"failed", "error", "crashed"}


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

    @property
    def name(self) -> str:
        """The manifest's sweep name, else the folder's name."""
        return self.manifest_name or self.path.resolve().name


def _read_manifest(sweep_dir: Path) -> tuple[str | None, dict[str, dict[str, Any]]]:
    """(sweep name, job id -> {spec, state, error}) from SWEEP/manifest.json (layout in
    pipeline/manifest.py: {name, jobs: {id: {state, error, spec, ...}}}; a list of entries
    with job_id is read too); (None, {}) without a manifest. A job folder's error.txt (the
    traceback of its last failed attempt) marks it failed and gives the error text."""
    path = sweep_dir / "manifest.json"
    if not path.is_file():
        return None, {}
    try:
        manifest = json.loads(path.read_text())
    except ValueError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(manifest, dict):
        raise ValueError(f"{path}: expected a JSON object with 'jobs', got {type(manifest).__name__}")
    jobs = manifest.get("jobs") or {}
    if isinstance(jobs, list):
        jobs = {str(j.get("job_id")): j for j in jobs if isinstance(j, dict)}
    out = {}
    for job_id, entry in sorted(jobs.items()):
        entry = entry if isinstance(entry, dict) else {"state": entry}
        state = str(entry.get("state") or entry.get("status") or "")
        error = str(entry.get("error") or entry.get("traceback") or "")
        error_file = sweep_dir / "jobs" / str(job_id) / "error.txt"
        if error_file.is_file():
            state = "failed"
            try:
                error = error_file.read_text() or error
            except OSError:
                pass
        out[str(job_id)] = {"spec": entry.get("spec") or {}, "state": state, "error": error}
    name = manifest.get("name")
    return (str(name) if name else None), out


def _downsample(n_rows: int, points: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_rows - 1, min(points, n_rows)).round().astype(np.int64))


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
    rows = _downsample(table.num_rows, curve_points)
    final = {name: float(columns[col][-1]) for name, col in FINAL_COLUMNS.items()}
    return JobResult(job_id=str(summary.get("job_id", job_dir.name)), spec=dict(spec),
                     n_steps=int(table.num_rows), final=final,
                     steps=table.column("step").to_numpy().astype(np.int64)[rows],
                     curves={c: v[rows] for c, v in columns.items()})


def load_sweep(sweep_dir: str | os.PathLike, curve_points: int = CURVE_POINTS) -> Sweep:
    """Every finished job of the sweep folder (sorted by job id), and what the manifest says
    about the others."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"sweep folder not found: {sweep_dir}")
    name, manifest = _read_manifest(sweep_dir)
    jobs, unreadable, failed = [], {}, {}
    jobs_dir = sweep_dir / "jobs"
    folders = sorted(p for p in jobs_dir.iterdir() if p.is_dir()) if jobs_dir.is_dir() else []
    finished = set()
    for folder in folders:
        if not (folder / "summary.json").is_file():
            if (folder / "error.txt").is_file():  # failed (also without a manifest)
                try:
                    failed[folder.name] = folder.joinpath("error.txt").read_text().strip()
                except OSError as exc:
                    failed[folder.name] = f"(error.txt unreadable: {exc})"
            continue
        try:
            job = read_job(folder, curve_points)
        except ValueError as exc:
            unreadable[folder.name] = str(exc)
            continue
        jobs.append(job)
        finished.add(job.job_id)
    jobs.sort(key=lambda j: j.job_id)
    for job_id, entry in manifest.items():
        if job_id not in finished and entry["state"].lower() in FAILED_STATES:
            failed.setdefault(job_id, entry["error"].strip() or "(no error recorded)")
    for job_id in finished:
        failed.pop(job_id, None)  # an error.txt left from an attempt before the one that finished
    unfinished = sorted(j for j in manifest if j not in finished and j not in failed
                        and j not in unreadable)
    planned = {j: e["spec"] for j, e in manifest.items()}
    return Sweep(sweep_dir, jobs, planned, failed, unfinished, unreadable, manifest_name=name)


# --- frames ------------------------------------------------------------------------------------

def variant_of(spec: dict[str, Any]) -> str:
    """Canonical JSON of the fields that make a job a different experiment than its cell
    (everything but task, network, policy, seed); defaults fill absent fields. Policy
    hyperparameter overrides (`overrides.policy`) belong to the policy, like its section of
    configs/policies/<task>.yaml, so they do not make a variant: a sweep that tunes one
    policy still compares it with the others in one table."""
    values = {k: spec.get(k, SPEC_DEFAULTS[k]) for k in VARIANT_FIELDS}
    if isinstance(values.get("overrides"), dict):
        values["overrides"] = {k: v for k, v in values["overrides"].items() if k != "policy"}
    return json.dumps(values, sort_keys=True, default=str)


def _cell_row(job_id: str, spec: dict[str, Any]) -> dict[str, Any]:
    row = {"job_id": job_id, "task": str(spec["task"]), "network": str(spec["network"]),
           "policy": str(spec["policy"]), "seed": int(spec["seed"]), "variant": variant_of(spec)}
    for key in VARIANT_FIELDS:
        if key != "overrides":
            row[key] = spec.get(key, SPEC_DEFAULTS[key])
    return row


def results_frame(sweep: Sweep) -> pd.DataFrame:
    """One row per finished job: job_id, task, network, policy, seed, variant, the variant
    fields, and the final values (FINAL_COLUMNS), sorted by job id."""
    rows = [{**_cell_row(j.job_id, j.spec), **j.final} for j in sweep.jobs]
    columns = ["job_id", "task", "network", "policy", "seed", "variant",
               *[k for k in VARIANT_FIELDS if k != "overrides"], *FINAL_COLUMNS]
    return pd.DataFrame(rows, columns=columns)


def main_variant(variants: list[str]) -> str | None:
    """The variant with the most jobs; ties go to the one matching SPEC's defaults in most
    fields, then to the smallest canonical string."""
    if not variants:
        return None
    counts = Counter(variants)

    def closeness(v: str) -> int:
        fields = json.loads(v)
        return sum(json.dumps(fields[k], sort_keys=True) == json.dumps(SPEC_DEFAULTS[k])
                   for k in VARIANT_FIELDS)

    return min(counts, key=lambda v: (-counts[v], -closeness(v), v))


def _order(values, preferred: tuple[str, ...]) -> list[str]:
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


def ablation_groups(jobs: list[JobResult], variant: str | None) -> dict[str, dict[str, Any]]:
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
            fields = json.loads(variant_of(job.spec))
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
    """The paper's Table 1 and Table 3 (pipeline/reference/*.csv) in our column names."""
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


# --- what is missing ---------------------------------------------------------------------------

def coverage_report(sweep: Sweep, frame: pd.DataFrame, variant: str | None) -> dict[str, Any]:
    """Which table cells have fewer seeds than planned, which are absent, which jobs failed,
    are unfinished or unreadable, and how many jobs other variants hold.

    Planned cells come from the manifest; without one, every (policy, task) pair present
    is expected on every network present, with the largest seed count of any cell."""
    main = frame[frame["variant"] == variant] if variant is not None else frame.iloc[0:0]
    have = main.groupby(["network", "policy", "task"])["seed"].nunique().to_dict()
    planned_main = [s for s in sweep.planned.values()
                    if {"task", "network", "policy", "seed"} <= set(s) and variant_of(s) == variant]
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


def _notes(sweep: Sweep, frame: pd.DataFrame, variant: str | None,
           report: dict[str, Any]) -> list[str]:
    """Human-readable lines for the tables' notes and the command output."""
    notes = [f"{len(sweep.jobs)} finished job(s) in sweep {sweep.name!r}."]
    if variant is not None:
        fields = json.loads(variant)
        notes.append("Tables 1 and 3 use the variant " + ", ".join(
            f"{k}={json.dumps(v, sort_keys=True)}" for k, v in fields.items())
            + f" ({int((frame['variant'] == variant).sum())} jobs).")
    for v, n in report["other_variants"].items():
        notes.append(f"{n} job(s) of another variant left out of Tables 1 and 3 "
                     f"(see Figures 11-13): {v}")
    if report["failed"]:
        notes.append(f"{len(report['failed'])} job(s) failed:")
        notes += [f"  - {j}: {e.strip().splitlines()[-1][:200] if e.strip() else e}"
                  for j, e in report["failed"].items()]
    if report["unfinished"]:
        notes.append(f"{len(report['unfinished'])} planned job(s) not finished: "
                     + ", ".join(report["unfinished"][:20])
                     + (" ..." if len(report["unfinished"]) > 20 else ""))
    if report["unreadable"]:
        notes.append(f"{len(report['unreadable'])} job folder(s) unreadable:")
        notes += [f"  - {j}: {e}" for j, e in report["unreadable"].items()]
    if report["cells_fewer_seeds"]:
        notes.append(f"{len(report['cells_fewer_seeds'])} cell(s) with fewer seeds than "
                     f"expected ({report['expected_from']}), marked with * in the tables:")
        notes += [f"  - {c['network']} / {c['policy']} / {c['task']}: {c['n_seeds']} of "
                  f"{c['expected']}" for c in report["cells_fewer_seeds"]]
    if report["cells_missing"]:
        notes.append(f"{len(report['cells_missing'])} cell(s) without any finished job:")
        notes += [f"  - {c['network']} / {c['policy']} / {c['task']} ({c['expected']} seeds "
                  "expected)" for c in report["cells_missing"]]
    if not (report["failed"] or report["unfinished"] or report["unreadable"]
            or report["cells_fewer_seeds"] or report["cells_missing"]):
        notes.append("Complete: every expected cell has all its seeds.")
    if variant is not None and json.loads(variant)["steps"] != SPEC_DEFAULTS["steps"]:
        notes.append(f"Runs have T = {json.loads(variant)['steps']} steps; the paper's numbers "
                     f"are at T = {SPEC_DEFAULTS['steps']}, so absolute values differ in scale.")
    notes.append("Std is the sample standard deviation over seeds (ddof = 1), empty for one "
                 "seed; Table 1 averages each seed over its networks first.")
    return notes


# --- rendering ---------------------------------------------------------------------------------

def _fmt(mean: float, std: float, digits: int = 2) -> str:
    if mean != mean:  # NaN
        return "-"
    if std != std:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _fmt_num(value: float, digits: int = 2) -> str:
    return "-" if value is None or value != value else f"{value:.{digits}f}"


def _label(name: str) -> str:
    return LABELS.get(name, name)


def _wide_cells(table: pd.DataFrame, row_keys: list[str], short: set[tuple]) -> tuple[
        list[str], list[list[str]]]:
    """Header and rows of a paper-style wide table: one row per `row_keys` value, for each
    task a RoHE and a cumulative-success column with 'mean ± std' (* = fewer seeds)."""
    tasks = _order(table["task"], TASKS)
    header = [k.capitalize() for k in row_keys]
    for task in tasks:
        header += [f"{_label(task)} RoHE", f"{_label(task)} Cum. success"]
    rows = []
    index = table.set_index([*row_keys, "task"])
    row_values = table[row_keys].drop_duplicates().itertuples(index=False, name=None)
    for values in row_values:
        row = [_label(v) for v in values]
        for task in tasks:
            key = (*values, task)
            if key not in index.index:
                row += ["-", "-"]
                continue
            cell = index.loc[key]
            mark = "*" if key in short else ""
            row += [_fmt(cell["rohe_mean"], cell["rohe_std"]) + mark,
                    _fmt(cell["cumulative_success_mean"], cell["cumulative_success_std"]) + mark]
        rows.append(row)
    return header, rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _tex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("%", r"\%"), ("&", r"\&"),
                 ("#", r"\#"), ("$", r"\$")):
        text = text.replace(a, b)
    return text.replace("±", r"$\pm$")


def latex_table(header: list[str], rows: list[list[str]], caption: str, notes: list[str],
                n_key_columns: int) -> str:
    """A booktabs table (needs \\usepackage{booktabs}); notes go in leading % comments."""
    spec = "l" * n_key_columns + "r" * (len(header) - n_key_columns)
    lines = [f"% {_tex_escape(n)}" for n in notes]
    lines += [r"\begin{table}[t]", r"\centering", r"\small", rf"\begin{{tabular}}{{{spec}}}",
              r"\toprule", " & ".join(_tex_escape(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(_tex_escape(c) for c in r) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{_tex_escape(caption)}}}",
              r"\end{table}"]
    return "\n".join(lines) + "\n"


def _write_text(path: Path, text: str) -> Path:
    return write_text_atomic(path, text)


def _write_csv(path: Path, frame: pd.DataFrame) -> Path:
    return _write_text(path, frame.to_csv(index=False, lineterminator="\n"))


def _write_table(tables_dir: Path, stem: str, frame: pd.DataFrame, header: list[str],
                 rows: list[list[str]], caption: str, notes: list[str],
                 n_key_columns: int) -> list[Path]:
    md = f"# {caption}\n\n" + markdown_table(header, rows)
    if notes:
        md += "\nNotes:\n\n" + "\n".join(
            n if n.startswith("  - ") else f"- {n}" for n in notes) + "\n"
    return [_write_csv(tables_dir / f"{stem}.csv", frame),
            _write_text(tables_dir / f"{stem}.md", md),
            _write_text(tables_dir / f"{stem}.tex",
                        latex_table(header, rows, caption, notes, n_key_columns))]


def _comparison_rows(comp: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    header = ["Network", "Policy", "Task", "Seeds", "RoHE (ours)", "RoHE (paper)",
              "Cum. success (ours)", "Cum. success (paper)"]
    rows = [[_label(r.network) if r.network != "mean" else "mean of networks",
             _label(r.policy), _label(r.task), str(int(r.n_seeds)), _fmt_num(r.ours_rohe),
             _fmt_num(r.paper_rohe), _fmt_num(r.ours_cumulative_success),
             _fmt_num(r.paper_cumulative_success)] for r in comp.itertuples()]
    return header, rows


def _ratio_rows(ratios: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    header = ["Network", "Task", "Metric", "Best baseline (ours)", "ASA / best (ours)",
              "n-ASA / best (ours)", "Best baseline (paper)", "ASA / best (paper)",
              "n-ASA / best (paper)"]
    rows = []
    for r in ratios.itertuples():
        rows.append([_label(r.network) if r.network != "mean" else "mean of networks",
                     _label(r.task), dict(METRICS)[r.metric],
                     _label(r.best_baseline_ours) if isinstance(r.best_baseline_ours, str)
                     else "-", _fmt_num(r.asa_ratio_ours), _fmt_num(r.n_asa_ratio_ours),
                     _label(r.best_baseline_paper) if isinstance(r.best_baseline_paper, str)
                     else "-", _fmt_num(r.asa_ratio_paper), _fmt_num(r.n_asa_ratio_paper)])
    return header, rows


# --- the stage ---------------------------------------------------------------------------------

def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return _json_safe(obj.item())
    return obj


def aggregate_sweep(sweep_dir: str | os.PathLike, figures: bool = True) -> dict[str, Any]:
    """Rebuild the tables (and, with `figures`, the figures) of a sweep folder from its
    finished jobs; works on a partial sweep and says what is missing.

    Returns {tables: [paths], figures: [paths], notes: [lines], missing: {...}, failed:
    {job id: error}, n_jobs: int, variant: str | None}. Deterministic: same jobs, same
    bytes."""
    sweep = load_sweep(sweep_dir)
    frame = results_frame(sweep)
    variant = main_variant(frame["variant"].tolist())
    report = coverage_report(sweep, frame, variant)
    notes = _notes(sweep, frame, variant, report)
    tables_dir = sweep.path / "tables"
    written: list[Path] = []
    main = frame[frame["variant"] == variant]
    short = {(c["network"], c["policy"], c["task"]) for c in report["cells_fewer_seeds"]}
    t1 = t3 = None
    if len(main):
        t3 = table3(main)
        t1 = table1(main)
        short1 = {(p, t) for _, p, t in short}
        header, rows = _wide_cells(t1, ["policy"], short1)
        written += _write_table(tables_dir, "table1", t1, header, rows,
                                f"Table 1: RoHE and cumulative success, mean over networks "
                                f"({sweep.name})", notes, 1)
        header, rows = _wide_cells(t3, ["network", "policy"], short)
        written += _write_table(tables_dir, "table3", t3, header, rows,
                                f"Table 3: RoHE and cumulative success per network "
                                f"({sweep.name})", notes, 2)
        comp = paper_comparison(t1, t3)
        header, rows = _comparison_rows(comp)
        written += _write_table(tables_dir, "paper_comparison", comp, header, rows,
                                f"Our numbers beside the paper's ({sweep.name})", notes, 3)
        ratios = ratio_comparison(t1, t3)
        header, rows = _ratio_rows(ratios)
        written += _write_table(tables_dir, "asa_vs_best_baseline", ratios, header, rows,
                                f"ASA and n-ASA over the best baseline, ours and the paper's "
                                f"({sweep.name})", notes, 3)
        written.append(_write_csv(tables_dir / "gain_over_best_baseline.csv",
                                  gain_over_best_baseline(t1, t3)))
    groups = ablation_groups(sweep.jobs, variant)
    if groups:
        ablation = ablation_table(groups)
        header = ["Field", "Policy", "Network", "Task", "Value", "Seeds", "RoHE",
                  "Cum. success", "Cum. hard resets", "Cum. idle time"]
        rows = [[r.field, _label(r.policy), _label(r.network), _label(r.task), str(r.value),
                 str(int(r.n_seeds)), _fmt(r.rohe_mean, r.rohe_std),
                 _fmt(r.cumulative_success_mean, r.cumulative_success_std),
                 _fmt(r.cumulative_hard_resets_mean, r.cumulative_hard_resets_std),
                 _fmt(r.cumulative_idle_mean, r.cumulative_idle_std)]
                for r in ablation.itertuples()]
        written += _write_table(tables_dir, "ablations", ablation, header, rows,
                                f"Ablations: final values per varied setting ({sweep.name})",
                                notes, 5)
    figure_paths: list[Path] = []
    if figures:
        from pipeline.figures import write_figures

        figure_paths, figure_notes = write_figures(sweep, frame, variant, t1, t3,
                                                   sweep.path / "figures")
        notes += figure_notes
    written.append(_write_text(tables_dir / "NOTES.md", f"# Notes on {sweep.name}\n\n" + "\n".join(
        n if n.startswith("  - ") else f"- {n}" for n in notes) + "\n"))
    result = {"tables": [str(p) for p in written], "figures": [str(p) for p in figure_paths],
              "notes": notes, "missing": report, "failed": report["failed"],
              "n_jobs": len(sweep.jobs), "variant": variant}
    report_path = tables_dir / "report.json"
    _write_text(report_path, json.dumps(_json_safe({k: v for k, v in result.items()
                                                    if k not in ("tables", "figures")}),
                                        indent=2, sort_keys=True) + "\n")
    result["tables"].append(str(report_path))
    return result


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
