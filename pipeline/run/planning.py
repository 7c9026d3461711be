"""Planning a sweep: the config's jobs (`plan_sweep`, nothing on disk), the part of them a
run is about (`--stage`, `--only`: `parse_only`), which of their tasks cannot run on this
machine, and the units the scheduler submits: one job, or a pack of jobs cut by
pipeline/run/packing.py with its Ray resources (`plan_units`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray

from pipeline.config import ConfigError, Job, LoadedConfig, expand, load_config
from pipeline.run.manifest import SweepFolder
from tasks.paths import ARTIFACTS


@dataclass
class SweepPlan:
    loaded: LoadedConfig
    folder: SweepFolder
    all_jobs: list[Job]  # every job of the config (all stages)
    selected: list[Job]  # what this run is about (one stage, or all; then --only)
    stage: str | None
    only: tuple[str, ...] = ()  # the --only filters as given
    candidates: int = 0  # jobs of the stage (or all) before --only


def default_out_dir(name: str) -> Path:
    return ARTIFACTS / "sweeps" / name


def plan_sweep(config: str | Path | LoadedConfig, out: str | Path | None = None,
               stage: str | None = None, only: Sequence[str] | None = None) -> SweepPlan:
    """Validate the config (and the `--only` filters, `parse_only`) and list its jobs;
    touches nothing on disk."""
    loaded = config if isinstance(config, LoadedConfig) else load_config(config)
    all_jobs = expand(loaded)
    candidates = expand(loaded, stage) if stage is not None else all_jobs
    only = tuple(only or ())
    selected = candidates
    if only:
        clauses = parse_only(only, loaded, candidates)
        selected = [job for job in candidates if any(_matches(job, c) for c in clauses)]
    folder = SweepFolder(Path(out) if out is not None else default_out_dir(loaded.name))
    return SweepPlan(loaded, folder, all_jobs, selected, stage, only, len(candidates))


ONLY_SYNTAX = "FIELD=VALUE[|VALUE...][,FIELD=VALUE...]"
ONLY_AXES = ("task", "network", "policy", "seed")


def only_fields(loaded: LoadedConfig) -> dict[str, list[str]]:
    """Field -> its valid values for `--only`: the grid's axes, then each ablation stage
    of the config (its name, its values)."""
    g = loaded.config.grid
    fields = {"task": list(g.tasks), "network": list(g.networks), "policy": list(g.policies),
              "seed": [str(s) for s in g.seeds]}
    for name, values in loaded.config.stages.items():
        fields[name] = [str(v) for v in values]
    return fields


def _job_value(job: Job, field: str) -> str | None:
    if field in ONLY_AXES:
        return str(getattr(job, field))
    value = job.stages.get(field)
    return None if value is None else str(value)


def _matches(job: Job, clause: dict[str, frozenset[str]]) -> bool:
    return all(_job_value(job, f) in values for f, values in clause.items())


def parse_only(only: Sequence[str], loaded: LoadedConfig,
               jobs: Sequence[Job]) -> list[dict[str, frozenset[str]]]:
    """The `--only` filters as clauses {field: allowed values}. One filter is
    `FIELD=VALUE[|VALUE...][,FIELD=VALUE...]`: a job matches when, for every field named,
    its value is one of those given; a job runs when it matches any of the filters (a
    repeated `--only` adds jobs). Fields: task, network, policy, seed and the config's
    ablation stages (a job's value there is the stage's value). Raises ConfigError naming
    the filter, the field, what was wrong and the valid fields or values; also for a filter
    that matches no job."""
    from pipeline.config import NETWORKS, POLICIES, TASKS

    fields = only_fields(loaded)
    known = {"task": TASKS, "network": NETWORKS, "policy": POLICIES}
    clauses = []
    for text in only:
        where = f"--only {text!r}"
        clause: dict[str, frozenset[str]] = {}
        for part in (p.strip() for p in str(text).split(",")):
            field, eq, value = (x.strip() for x in part.partition("="))
            if not eq or not field:
                raise ConfigError(f"{where}: {part!r} is not FIELD=VALUE (the syntax is "
                                  f"{ONLY_SYNTAX}, e.g. task=humanoid,network=always|ookla)")
            if field not in fields:
                raise ConfigError(f"{where}: unknown field {field!r}; valid fields: "
                                  f"{', '.join(fields)}")
            if field in clause:
                raise ConfigError(f"{where}: field {field!r} is given twice; give its "
                                  f"values once, separated by '|' ({field}=A|B)")
            values = [v.strip() for v in value.split("|")]
            if not all(values):
                raise ConfigError(f"{where}: {field} has an empty value; valid values: "
                                  f"{', '.join(fields[field])}")
            for i, v in enumerate(values):
                if field not in known:  # seed or a stage: integers
                    try:
                        values[i] = v = str(int(v))
                    except ValueError:
                        raise ConfigError(f"{where}: {field} {v!r} is not an integer; valid "
                                          f"values: {', '.join(fields[field])}") from None
                if v not in fields[field]:
                    if field in known and v not in known[field]:
                        what = f"is not a known {field}"
                    elif field in ONLY_AXES:
                        what = "is not in this config's grid"
                    else:
                        what = f"is not one of stage {field}'s values"
                    raise ConfigError(f"{where}: {field} {v!r} {what}; valid values: "
                                      f"{', '.join(fields[field])}")
            clause[field] = frozenset(values)
        if not any(_matches(job, clause) for job in jobs):
            raise ConfigError(f"{where}: no job of this config matches (e.g. a policy the "
                              "config skips on that task, or a stage other than --stage)")
        clauses.append(clause)
    return clauses



def tasks_that_cannot_run(jobs: list[Job]) -> dict[str, tuple[str, str]]:
    """Task -> `tasks.base.why_task_cannot_run` for the tasks of `jobs` that cannot run here."""
    from tasks.base import why_task_cannot_run

    reasons = {task: why_task_cannot_run(task) for task in sorted({job.task for job in jobs})}
    return {task: why for task, why in reasons.items() if why}


@dataclass
class Unit:
    """What one Ray task runs: one job, or a pack of jobs (`pack_id` set) with its Ray
    resources."""

    jobs: list[Job]
    pack_id: str | None = None
    cpus: float = 0.0
    gpus: float = 0.0


def plan_units(to_run: list[Job], specs: dict[str, dict], pack: int | str,
                cpus_per_pack: float | None, gpus_per_pack: float | None,
                header: dict[str, Any], entries: dict[str, dict], console: Any,
                allocation_workers: int | str = "auto") -> list[Unit]:
    """Cut the jobs to run into packs (pipeline/run/packing.py) or leave them single, for the
    Ray cluster's CPUs and GPUs and the free memory of its first GPU (`pack_plan`); prints
    the plan in a line."""
    from pipeline.run.packing import gpu_free_bytes

    resources = ray.cluster_resources()
    plan = pack_plan(to_run, specs, pack, cpus_per_pack, gpus_per_pack, header, entries,
                     allocation_workers, resources.get("GPU", 0.0), resources.get("CPU", 1.0),
                     gpu_free_bytes)
    if plan.packs:
        console.print(f"{plan.packed} jobs in {plan.packs} packs of <= {plan.size} "
                      f"({plan.cpus:g} CPUs, {plan.gpus:g} GPUs each"
                      + (f", allocation on {plan.workers} worker processes" if plan.workers
                         else "") + ")", highlight=False)
    return plan.units


@dataclass
class PackPlan:
    """`pack_plan`'s result: the units to run and, where jobs were packed, the packs' shape
    (`groups`: per pack group, its task, jobs, pack sizes and rounds: packs / `slots`)."""

    units: list[Unit]
    packed: int = 0
    packs: int = 0
    size: int = 0
    cpus: float = 0.0
    gpus: float = 0.0
    workers: int = 0
    slots: int = 1
    groups: list[dict[str, Any]] = field(default_factory=list)


def pack_plan(to_run: list[Job], specs: dict[str, dict], pack: int | str,
              cpus_per_pack: float | None, gpus_per_pack: float | None,
              header: dict[str, Any], entries: dict[str, dict],
              allocation_workers: int | str, cluster_gpus: float, cluster_cpus: float,
              free_bytes: Callable[[], int | None]) -> PackPlan:
    """The packs of `to_run` on a cluster of `cluster_gpus` GPUs and `cluster_cpus` CPUs
    whose GPUs have `free_bytes()` bytes free (asked only where `auto` packs CUDA jobs);
    records each pack in the manifest (`header["packs"]`, each job's `pack`). A pack's jobs
    carry its threads and its allocation worker processes (`allocation_workers`: a count, or
    "auto", `packing.pack_allocation_workers`)."""
    from pipeline.run.packing import (
        auto_pack_size,
        auto_packs_per_gpu,
        pack_allocation_workers,
        split_packs,
        uses_cuda,
    )
    from workers.pack import pack_group

    singles = PackPlan([Unit([job]) for job in to_run])
    if pack in (None, "off", 0, 1, "0", "1"):
        return singles
    free = None
    if pack == "auto":
        packable = [j for j in to_run if uses_cuda(specs[j.job_id], cluster_gpus)]
        free = free_bytes() if packable and cluster_gpus >= 1 else None
        if free is None:
            return singles  # no GPU: independent jobs use the cores as well as a pack
    else:
        packable = list(to_run)
    if not packable:
        return singles
    if gpus_per_pack is not None:
        gpus_each = gpus_per_pack
    elif pack == "auto":  # packs that share a GPU, each sized for its share of the memory
        gpus_each = 1.0 / auto_packs_per_gpu([specs[j.job_id] for j in packable])
    else:
        gpus_each = 1.0 if uses_cuda(specs[packable[0].job_id], cluster_gpus) else 0.0
    # Default CPUs: the cluster's CPUs per GPU, shared by the packs that share a GPU.
    share = gpus_each if 0 < gpus_each < 1 else 1.0
    cpus = cpus_per_pack or max(1.0, float(int(cluster_cpus * share // max(cluster_gpus, 1.0))))
    workers = pack_allocation_workers(allocation_workers, cpus)
    run_settings = {"threads": max(1, int(cpus)), "allocation_workers": workers}
    # Under auto each pack group is sized for its own jobs' memory (a ball_balance job needs
    # a quarter of a humanoid job's: one size for all would shrink ball_balance's packs).
    by_id = {j.job_id: j for j in packable}
    groups = {job_id: pack_group({**specs[job_id], **run_settings}) for job_id in by_id}
    members: dict[str, list[dict]] = {}
    for job_id, group in groups.items():
        members.setdefault(group, []).append(specs[job_id])
    sizes = ({g: auto_pack_size(m, int(free * min(gpus_each, 1.0))) for g, m in members.items()}
             if pack == "auto" else dict.fromkeys(members, int(pack)))
    if max(sizes.values()) < 2:
        return singles
    size = max(sizes.values())
    for job_id in by_id:
        specs[job_id].update(run_settings)
    units = [Unit([job]) for job in to_run if job.job_id not in by_id]
    packs = header.setdefault("packs", {})
    first = len(packs)
    slots = int(cluster_gpus // gpus_each) if gpus_each > 0 else 1
    for i, ids in enumerate(split_packs(list(by_id), groups, sizes, max(slots, 1))):
        pack_id = f"pack-{first + i:03d}"
        jobs = [by_id[job_id] for job_id in ids]
        units.append(Unit(jobs, pack_id, cpus, gpus_each))
        packs[pack_id] = {"jobs": ids, "state": "pending", "allocation_workers": workers,
                          "node": None, "gpus": None,
                          "started_at": None, "finished_at": None, "pack_s": None}
        for job_id in ids:
            entries[job_id]["pack"] = pack_id
    packed_units = [u for u in units if u.pack_id]
    groups_out = []
    for group, job_specs in members.items():
        mine = [len(u.jobs) for u in packed_units if groups[u.jobs[0].job_id] == group]
        groups_out.append({"task": job_specs[0]["task"], "jobs": len(job_specs),
                           "packs": len(mine), "sizes": sorted(set(mine)),
                           "fits": sizes[group],
                           "rounds": math.ceil(len(mine) / max(slots, 1))})
    return PackPlan(units, packed=len(packable), packs=len(packed_units), size=size,
                    cpus=cpus, gpus=gpus_each, workers=workers, slots=max(slots, 1),
                    groups=groups_out)


def units_in_parallel(units: list[Unit], cpus_per_job: float, gpus_per_job: float) -> int:
    """Units in flight at once: what the cluster's CPUs (and GPUs) hold."""
    resources = ray.cluster_resources()
    slots = 0
    for unit in units:
        cpus = unit.cpus if unit.pack_id else cpus_per_job
        gpus = unit.gpus if unit.pack_id else gpus_per_job
        fit = int(resources.get("CPU", 1) // cpus) if cpus > 0 else 10**6
        if gpus > 0:
            fit = min(fit, int(resources.get("GPU", 0) // gpus))
        slots = max(slots, fit)
    return max(1, slots)

