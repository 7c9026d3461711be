"""Aggregation, the stage: the paper's tables and figures from a sweep folder.

Reading and statistics are in `pipeline.read.results`, table rendering in `pipeline.read.render`,
figures in `pipeline.read.figures`; this module runs them and writes the notes.

`aggregate_sweep(SWEEP)` reads every finished job (`SWEEP/jobs/<job_id>/summary.json` and
`timeseries.parquet`, docs/DESIGN.md "Job output") and writes

    SWEEP/tables/table1.{md,csv,tex}      per policy x task, averaged over networks
    SWEEP/tables/table3.{md,csv,tex}      per network x policy x task
    SWEEP/tables/paper_comparison.{md,csv,tex}   our numbers beside the paper's
    SWEEP/tables/asa_vs_best_baseline.{md,csv,tex}  ASA (and n-ASA) / best baseline, both
    SWEEP/tables/gain_over_best_baseline.csv     the numbers behind Figure 5
    SWEEP/tables/claims.{md,json}         the paper's four claims tested (pipeline.read.claims)
    SWEEP/tables/effort_matched.{md,csv}  success at equal human effort (pipeline.read.effort)
    SWEEP/tables/effort_vs_paper.{md,csv} effort per cell beside Table 3's (pipeline.read.paper_effort)
    SWEEP/tables/scale.{md,csv,tex}       the scale stage: final values per fleet size N
    SWEEP/tables/NOTES.md, report.json    what is missing, failed or left out
    SWEEP/figures/fig02 .. fig13, effort_matched, fleet_scale (.png and .pdf)

Definitions (rules.md#outputs):
- A job's final values are the last row of its Parquet (the source of truth); `rohe` is
  100 * cum_successes / (1 + cum_human_effort).
- Table 3 cell (network, policy, task): mean and sample standard deviation (ddof = 1; empty
  with one seed) over seeds of the final RoHE and the final cumulative success.
- Table 1 cell (policy, task): for each seed the mean over the networks that seed has,
  then mean and sample std over seeds (the paper's Table 1 is the network mean of Table 3).
- A sweep may mix variants (jobs that differ in n_humans, t_T, t_R, t_B, n_robots, steps,
  backend or overrides: the ablations). Tables 1 and 3 use the main variant: the one with
  the most jobs, ties going to the variant closest to the default values (rules.md#defaults);
  the others are counted in the notes and drawn in Figures 11-13 and, for the scale stage
  (n_robots and n_humans varied together, H = N / 20), the fleet-scale figure and table
  (`pipeline.read.claims.scale_rows`).
- Best baseline: the policy outside {asa, n_asa} with the highest mean in that cell.
Everything is sorted before it is written, so the output is a function of the finished jobs
alone: aggregating the same jobs twice gives byte-identical tables and figures.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.read.claims import claims_outputs, scale_rows, scale_table
from pipeline.read.effort import effort_outputs
from pipeline.read.labels import label as _label
from pipeline.read.paper_effort import effort_against_paper, effort_against_paper_markdown
from pipeline.read.render import (
    _comparison_rows,
    _fmt,
    _ratio_rows,
    _wide_cells,
    _write_csv,
    _write_table,
    _write_text,
)
from pipeline.read.results import (
    REFERENCE_DIR,
    SPEC_DEFAULTS,
    Sweep,
    ablation_groups,
    ablation_table,
    best_baseline_ratios,
    coverage_report,
    gain_over_best_baseline,
    load_sweep,
    main_variant,
    paper_comparison,
    ratio_comparison,
    reference_tables,
    results_frame,
    table1,
    table3,
)
from pipeline.read.scope import scope

__all__ = ["REFERENCE_DIR", "aggregate_sweep", "best_baseline_ratios", "load_sweep",
           "reference_tables"]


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
                     f"(see Figures 11-13 and the fleet-scale figure): {v}")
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
        # A task with no finished job (a grid run in parts, `--only task=...`) is one line.
        started = set(frame["task"])
        idle: dict[str, list[dict[str, Any]]] = {}
        for c in report["cells_missing"]:
            if c["task"] not in started:
                idle.setdefault(c["task"], []).append(c)
        notes.append(f"{len(report['cells_missing'])} cell(s) without any finished job:")
        notes += [f"  - every cell of {task} ({len(cells)} cells, "
                  f"{sum(c['expected'] for c in cells)} jobs): no {task} job has finished"
                  for task, cells in sorted(idle.items())]
        notes += [f"  - {c['network']} / {c['policy']} / {c['task']} ({c['expected']} seeds "
                  "expected)" for c in report["cells_missing"] if c["task"] not in idle]
    if not (report["failed"] or report["unfinished"] or report["unreadable"]
            or report["cells_fewer_seeds"] or report["cells_missing"]):
        notes.append("Complete: every expected cell has all its seeds.")
    if variant is not None and json.loads(variant)["steps"] != SPEC_DEFAULTS["steps"]:
        notes.append(f"Runs have T = {json.loads(variant)['steps']} steps; the paper's numbers "
                     f"are at T = {SPEC_DEFAULTS['steps']}, so absolute values differ in scale.")
    notes.append("Std is the sample standard deviation over seeds (ddof = 1), empty for one "
                 "seed; Table 1 averages each seed over its networks first.")
    return notes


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
        compared = scope(main)["line"]  # what the comparison with the paper compares
        comp = paper_comparison(t1, t3)
        header, rows = _comparison_rows(comp)
        written += _write_table(tables_dir, "paper_comparison", comp, header, rows,
                                f"Our numbers beside the paper's ({sweep.name}; {compared})",
                                [f"Compared: {compared}.", *notes], 3)
        ratios = ratio_comparison(t1, t3)
        header, rows = _ratio_rows(ratios)
        written += _write_table(tables_dir, "asa_vs_best_baseline", ratios, header, rows,
                                f"ASA and n-ASA over the best baseline, ours and the paper's "
                                f"({sweep.name}; {compared})", [f"Compared: {compared}.",
                                                                *notes], 3)
        written.append(_write_csv(tables_dir / "gain_over_best_baseline.csv",
                                  gain_over_best_baseline(t1, t3)))
        efforts = effort_against_paper(main)
        written.append(_write_csv(tables_dir / "effort_vs_paper.csv", efforts))
        written.append(_write_text(tables_dir / "effort_vs_paper.md", effort_against_paper_markdown(
            efforts, f"Human effort beside the paper's ({sweep.name}; {compared})")))
    groups = ablation_groups(sweep.jobs, variant, sweep.task_settings)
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
    scale = scale_table(scale_rows(frame, variant))
    if len(scale):
        header = ["Task", "Network", "Policy", "N robots", "N humans", "Seeds", "RoHE",
                  "Cum. success", "Cum. human effort"]
        rows = [[_label(r.task), _label(r.network), _label(r.policy), f"{r.n_robots:,}",
                 f"{r.n_humans:,}", str(int(r.n_seeds)), _fmt(r.rohe_mean, r.rohe_std),
                 _fmt(r.cumulative_success_mean, r.cumulative_success_std),
                 _fmt(r.cumulative_human_effort_mean, r.cumulative_human_effort_std)]
                for r in scale.itertuples()]
        written += _write_table(tables_dir, "scale", scale, header, rows,
                                f"Fleet scale: final values per fleet size N, H = N / 20 "
                                f"({sweep.name})", notes, 5)
    main_jobs = [j for j in sweep.jobs if variant is not None and sweep.variant(j.spec) == variant]
    reports = {**claims_outputs(frame, variant, sweep.name, main_jobs),
               **effort_outputs(main_jobs, sweep.name, scope(main)["line"] if len(main) else None)}
    written += [_write_text(tables_dir / name, text) for name, text in reports.items()]
    figure_paths: list[Path] = []
    if figures:
        from pipeline.read.figures import write_figures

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
