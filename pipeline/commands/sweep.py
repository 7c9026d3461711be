"""`fleetpipe sweep CONFIG` and `fleetpipe status SWEEP`."""

from __future__ import annotations

from pathlib import Path

import typer


def _learner_memory_note(job) -> str | None:
    """For a job of the scale stage, the learner sizes the stage sets and its learner
    memory (rules.md#learner-fleet-scale): `learner batch=51200 replay_capacity=... :
    replay 4.32 GB, ..., total 5.35 GB (peak ~8.22 GB)`, the sizes and capacities as the job
    resolves them; None for other jobs."""
    if "scale" not in job.stages:
        return None
    from workers.learner_config import LearnerConfig
    from workers.learner_sizing import format_bytes, job_learner_memory

    memory = job_learner_memory(job.task, job.policy, job.settings)
    cfg = LearnerConfig.for_task(job.task, **(job.settings["learner"] or {}))
    sized = " ".join(f"{k}={getattr(cfg, k)}" for k in ("batch", "replay_capacity",
                                                          "event_capacity"))
    parts = ", ".join(f"{name} {format_bytes(n)}" for name, n in memory.parts().items())
    return f"learner {sized}: {parts} (peak ~{format_bytes(memory.peak)})"


def _dry_run_details(job, blocked: str | None, memory: str | None = None) -> str:
    """What tells a job apart beyond its id: the value each ablation stage gives it,
    the learner memory of a scale-stage job (`memory`, `_learner_memory_note`) and whether
    it cannot run (`blocked`: why, in a few words)."""
    from pipeline.config import STAGE_FIELDS

    parts = [f"{STAGE_FIELDS[stage]}={value}" for stage, value in sorted(job.stages.items())]
    if memory:
        parts.append(memory)
    if blocked:
        parts.append(f"cannot run: {blocked}")
    return ("  " + ", ".join(parts)) if parts else ""


def _print_pack_plan(plan, pack: str, cpus_per_pack: float | None,
                     gpus_per_pack: float | None, allocation_workers: str, gpus: int,
                     cpus: int | None, gpu_memory_gib: float) -> None:
    """The packs `--pack` makes of the selected jobs on `gpus` GPUs with `gpu_memory_gib`
    GiB free each and `cpus` CPUs, per task: packs, their sizes, and the rounds they take
    (each round as long as one pack's run)."""
    import os
    from collections import defaultdict

    from pipeline.run.planning import pack_plan
    from tasks.paths import data_dir

    specs = {j.job_id: j.spec(plan.folder.job_dir(j.job_id), str(data_dir()), 1)
             for j in plan.selected}
    cpus = cpus or os.cpu_count() or 1
    result = pack_plan(plan.selected, specs, pack if pack in ("auto", "off") else int(pack),
                       cpus_per_pack, gpus_per_pack, {}, defaultdict(dict),
                       allocation_workers if allocation_workers == "auto"
                       else int(allocation_workers),
                       float(gpus), float(cpus), lambda: int(gpu_memory_gib * 2**30))
    where = f"{gpus} GPU(s) with {gpu_memory_gib:g} GiB free each and {cpus} CPUs"
    if not result.packs:
        typer.echo(f"on {where}: no packs (jobs run one to a process)")
        return
    typer.echo(f"on {where}: {result.packed} jobs in {result.packs} packs, {result.slots} at "
               f"once ({result.cpus:g} CPUs, {result.gpus:g} GPUs each):")
    for g in result.groups:
        low, high = g["sizes"][0], g["sizes"][-1]
        sizes = f"{low}-{high}" if low != high else str(low)
        typer.echo(f"  {g['task']}: {g['jobs']} jobs in {g['packs']} packs of {sizes} "
                   f"(at most {g['fits']} fit a pack's share over a whole run): "
                   f"{g['rounds']} round(s)")


def _print_where(err, report, tracking_uri: str | None, tracking: bool) -> None:
    """Where the sweep's tables, figures, report page and MLflow runs are."""
    root = report.sweep_dir.resolve()
    result = report.aggregate or {}
    if result.get("report"):
        err.print(f"tables   {root / 'tables'}\nfigures  {root / 'figures'}\nreport   "
                  f"{result['report']}  (`fleetpipe report {report.sweep_dir} --open`)",
                  highlight=False, soft_wrap=True)
    else:
        err.print(f"no tables or figures written; `fleetpipe aggregate {report.sweep_dir}` "
                  "builds them", highlight=False, soft_wrap=True)
    if tracking and report.tracking_run_id:
        from pipeline.run.tracking import redact, resolve_tracking_uri

        err.print(f"MLflow   sweep run {report.tracking_run_id} in "
                  f"{redact(resolve_tracking_uri(tracking_uri))}  (`fleetpipe ui"
                  + (f" --tracking-uri {redact(tracking_uri)}" if tracking_uri else "")
                  + "` to browse)",
                  highlight=False, soft_wrap=True)


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @app.command("sweep")
    def sweep(
        config: str = typer.Argument("quick", help="Sweep file, or a name in configs/ "
                                     "(quick, paper, paper_gpu, ablations, scale)."),
        out: Path | None = typer.Option(None, "--out", help="Sweep folder "
                                        "(default: artifacts/sweeps/<config name>)."),
        address: str | None = typer.Option(None, "--address", help="Ray cluster address "
                                           "(host:port); default: a local Ray on 127.0.0.1."),
        stage: str | None = typer.Option(None, "--stage", help="Run one ablation stage: "
                                         "n_human | t_T | t_R | pretrain_pairs."),
        only: list[str] | None = typer.Option(
            None, "--only", metavar="FIELD=VALUE,...",
            help="Run only the jobs that match, into the same sweep folder (run a grid in "
            "parts; copied job folders of the same config count as done). FIELD=VALUE "
            "pairs joined by ',' (all must match), several values of one field joined by "
            "'|' (any may match; quote it in a shell); a repeated --only adds its jobs. "
            "Fields: task, network, policy, seed and the config's stages (n_human, t_T, "
            "t_R, pretrain_pairs). E.g. --only 'task=humanoid,network=always|ookla'."),
        max_parallel: int | None = typer.Option(None, "--max-parallel", min=1, help="Jobs in "
                                                "flight at once (default: the cluster's CPUs / --cpus-per-job)."),
        cpus_per_job: float = typer.Option(1.0, "--cpus-per-job", min=0.0, help="Ray CPUs per job."),
        gpus_per_job: float = typer.Option(0.0, "--gpus-per-job", min=0.0, help="Ray GPUs per job."),
        dry_run: bool = typer.Option(False, "--dry-run", help="Validate, print the job count "
                                     "and ids, run nothing."),
        gpu_memory: float | None = typer.Option(
            None, "--gpu-memory", min=0.0, metavar="GIB",
            help="With --dry-run: also the packs --pack would make on a machine with "
            "--gpus GPUs of GIB GiB free each and --cpus CPUs, and the rounds each task's "
            "packs take (packs at once on a GPU: pipeline/run/packing.py)."),
        gpus: int = typer.Option(1, "--gpus", min=1, help="With --gpu-memory: the GPUs."),
        cpus: int | None = typer.Option(None, "--cpus", min=1, help="With --gpu-memory: the "
                                        "CPUs [default: this machine's]."),
        force: bool = typer.Option(False, "--force", help="Rerun every job, finished or not."),
        tracking_uri: str | None = typer.Option(None, "--tracking-uri", help="MLflow store "
                                                "(default: sqlite:///<repo>/artifacts/mlflow.db)."),
        no_tracking: bool = typer.Option(False, "--no-tracking", help="Do not log to MLflow "
                                         "(`fleetpipe sync` can log later)."),
        no_aggregate: bool = typer.Option(False, "--no-aggregate", help="Skip the tables and "
                                          "figures at the end."),
        max_retries: int = typer.Option(3, "--max-retries", min=0, help="Ray retries of a job "
                                        "whose worker process or node died."),
        job_fn: str | None = typer.Option(None, "--job-fn", hidden=True,
                                          help="A one-job function for the unpacked jobs "
                                          "(tests); default: the pack engine."),
        pack: str = typer.Option("auto", "--pack", help="Jobs per pack (one process, one "
                                 "GPU: batched physics and learners): K, 'auto' (CUDA jobs "
                                 "as many as fit the GPU's memory; CPU jobs unpacked) or "
                                 "'off'."),
        cpus_per_pack: float | None = typer.Option(None, "--cpus-per-pack", min=1.0,
                                                   help="Ray CPUs (and threads) per pack "
                                                   "[default: the cluster's CPUs per GPU]."),
        gpus_per_pack: float | None = typer.Option(None, "--gpus-per-pack", min=0.0,
                                                   help="Ray GPUs per pack [default: 1 for "
                                                   "CUDA jobs, else 0]."),
        allocation_workers: str = typer.Option("auto", "--allocation-workers",
                                               help="Forked processes for each pack's "
                                               "allocation: a count (0: the pack's own "
                                               "process) or 'auto' (what the measurements "
                                               "chose, pipeline/run/packing.py)."),
        gpu_sharing: str = typer.Option("auto", "--gpu-sharing", help="How packs on one "
                                        "GPU share it: 'turns' (time slices), 'mps' (CUDA's "
                                        "Multi-Process Service, started for the local Ray's "
                                        "workers and stopped at the end; turns, with a "
                                        "warning, where it cannot start) or 'auto' (mps for "
                                        "CUDA jobs on GPUs that run no other process, else "
                                        "turns)."),
        pack_fn: str | None = typer.Option(None, "--pack-fn", hidden=True,
                                           help="The pack function (tests)."),
        calibrate: bool = typer.Option(False, "--calibrate", help="First set each policy's "
                                       "thresholds to the tasks' effort budgets (`fleetpipe "
                                       "calibrate` with its defaults), then run the "
                                       "calibrated sweep it writes (<config>_effort.yaml); with "
                                       "--out, its runs go to OUT/calibration."),
    ) -> None:
        """Run every job of a sweep config on Ray; rerun to resume (finished jobs are kept)."""
        from rich.console import Console

        from pipeline.config import STAGE_FIELDS, ConfigError
        from pipeline.run.gpu_sharing import GPU_SHARING
        from pipeline.run.manifest import SweepBusyError, SweepFolderUnwritable, state_on_disk
        from pipeline.run.ray_cluster import RayConnectError
        from pipeline.run.sweep import run_sweep

        err = Console(stderr=True)
        if pack not in ("auto", "off") and not (pack.isdigit() and int(pack) >= 1):
            raise typer.BadParameter(f"{pack!r} is not a pack size >= 1, 'auto' or 'off'",
                                     param_hint="--pack")
        if allocation_workers != "auto" and not allocation_workers.isdigit():
            raise typer.BadParameter(f"{allocation_workers!r} is not a process count >= 0 or "
                                     "'auto'", param_hint="--allocation-workers")
        if gpu_sharing not in GPU_SHARING:
            raise typer.BadParameter(f"{gpu_sharing!r} is not one of {', '.join(GPU_SHARING)}",
                                     param_hint="--gpu-sharing")
        if calibrate:
            import shlex
            import sys

            from pipeline.run.calibrate import calibrate_command

            config = str(calibrate_command(
                config, out=out / "calibration" if out is not None else None,
                job_fn=job_fn, only=only, stage=stage,
                command=shlex.join(["fleetpipe", *sys.argv[1:]])))
        if stage is not None and stage not in STAGE_FIELDS:
            raise typer.BadParameter(f"{stage!r} is not one of {', '.join(STAGE_FIELDS)}",
                                     param_hint="--stage")
        try:
            if dry_run:
                from pipeline.run.planning import plan_sweep, tasks_that_cannot_run

                plan = plan_sweep(config, out, stage, only)
                done = sum(state_on_disk(plan.folder.job_dir(j.job_id), j.job_id,
                                         j.settings["steps"]) == "done" for j in plan.selected)
                typer.echo(f"{len(plan.selected)} jobs in {plan.loaded.name}"
                           + (f" stage {stage}" if stage else "")
                           + (f" matching --only {' --only '.join(plan.only)} (of "
                              f"{plan.candidates})" if plan.only else "")
                           + f" ({done} already done in {plan.folder.root})")
                blocked = tasks_that_cannot_run(plan.selected)
                for job in plan.selected:
                    short = blocked[job.task][1] if job.task in blocked else None
                    typer.echo(job.job_id + _dry_run_details(job, short,
                                                             _learner_memory_note(job)))
                for task, (reason, _) in blocked.items():
                    n = sum(job.task == task for job in plan.selected)
                    err.print(f"[yellow]note:[/] {n} of {len(plan.selected)} jobs cannot run "
                              f"here: {reason}; they fail at once and the others go on",
                              highlight=False, soft_wrap=True)
                if gpu_memory is not None:
                    _print_pack_plan(plan, pack, cpus_per_pack, gpus_per_pack,
                                     allocation_workers, gpus, cpus, gpu_memory)
                return
            report = run_sweep(config, out=out, address=address, stage=stage,
                               max_parallel=max_parallel, cpus_per_job=cpus_per_job,
                               gpus_per_job=gpus_per_job, force=force,
                               tracking_uri=tracking_uri, tracking=not no_tracking,
                               aggregate=not no_aggregate, max_retries=max_retries,
                               job_fn=job_fn, console=err,
                               pack=pack if pack in ("auto", "off") else int(pack),
                               cpus_per_pack=cpus_per_pack, gpus_per_pack=gpus_per_pack,
                               pack_fn=pack_fn, only=only,
                               allocation_workers=(allocation_workers if allocation_workers
                                                   == "auto" else int(allocation_workers)),
                               gpu_sharing=gpu_sharing)
        except KeyboardInterrupt:  # before the jobs started (e.g. while joining Ray)
            err.print("interrupted before any job ran", highlight=False)
            raise typer.Exit(130) from None
        except (ConfigError, SweepBusyError) as e:
            err.print(f"[red]error:[/] {e}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None
        except SweepFolderUnwritable as e:
            from pipeline.run.planning import plan_sweep

            plan = plan_sweep(config, out, stage, only)
            done = sum(state_on_disk(plan.folder.job_dir(j.job_id), j.job_id,
                                     j.settings["steps"]) == "done" for j in plan.selected)
            err.print(f"[red]error:[/] {e}\nThe sweep stopped; {done} of {len(plan.selected)} "
                      f"jobs are finished and kept in {e.folder}. Free space there (or make "
                      "it writable), then rerun the same command to resume.",
                      highlight=False, soft_wrap=True)
            raise typer.Exit(3) from None
        except RayConnectError as e:
            err.print(f"[red]error:[/] {e}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None
        ran = len(report.done) + len(report.failed)
        line = (f"{report.sweep_dir}: {len(report.done)} done, {len(report.failed)} failed, "
                f"{report.skipped} skipped (already done) of {report.selected} in "
                f"{report.wall_s:.1f} s")
        if report.job_s:
            import statistics

            line += (f"; scheduling overhead {statistics.median(report.overhead_s):.3f} s per "
                     f"job (median), {100 * report.overhead_fraction:.2f}% of job time")
        err.print(line, highlight=False, soft_wrap=True)
        for job_id, error in report.failed.items():
            err.print(f"[red]failed[/] {job_id}: {error.strip().splitlines()[-1]}",
                      highlight=False, soft_wrap=True)
        _print_where(err, report, tracking_uri, not no_tracking)
        if report.interrupted:
            raise typer.Exit(130)
        if report.failed or ran < report.selected - report.skipped:
            raise typer.Exit(1)

    @app.command("status")
    def status(
        sweep_dir: Path = typer.Argument(..., help="Sweep folder (or a config name: "
                                         "artifacts/sweeps/<name>)."),
        lines: int = typer.Option(6, "--lines", min=0, help="Traceback lines shown per "
                                  "failed job (its last lines; the whole one is in error.txt)."),
    ) -> None:
        """Counts of done/failed/running/interrupted/pending jobs and the failed jobs with
        their errors (exit code 1 if any job failed)."""
        from rich.console import Console

        from pipeline.run.manifest import NotASweepFolder, sweep_folder_of, sweep_status

        console = Console()
        try:
            folder = sweep_folder_of(sweep_dir)
            info = sweep_status(folder)
        except (NotASweepFolder, FileNotFoundError) as e:
            console.print(f"[red]error:[/] {e}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None
        counts = info["counts"]
        total = sum(counts.values())
        driver = "a driver is running" if info["driver_alive"] else "no driver running"
        console.print(f"[bold]{info['name']}[/] {folder}: {total} jobs, {driver}", highlight=False)
        console.print("  " + ", ".join(f"{state} {n}" for state, n in counts.items()),
                      highlight=False)
        selection = info["manifest"].get("selection") or {}
        if selection.get("only"):
            picked = selection.get("job_ids") or []
            done = sum(info["jobs"].get(i) == "done" for i in picked)
            console.print(f"  last run: --only {' --only '.join(selection['only'])}, "
                          f"{done}/{len(picked)} of its jobs done", highlight=False,
                          markup=False, soft_wrap=True)
        stages = info["manifest"].get("stages") or {}
        for stage in stages:
            ids = [i for i, e in info["manifest"]["jobs"].items() if stage in e.get("stages", {})]
            done = sum(info["jobs"][i] == "done" for i in ids)
            console.print(f"  stage {stage}: {done}/{len(ids)} done", highlight=False)
        _print_progress(console, info["progress"], counts["running"])
        timing = info["timing"]
        if timing:
            console.print(f"  last run: {timing['jobs']} jobs, median job {timing['job_s_median']:.1f} s, "
                          f"scheduling overhead {timing['overhead_s_median']:.3f} s per job "
                          f"({100 * timing['overhead_fraction']:.2f}% of job time)", highlight=False)
        _print_packs(console, info, folder)
        for job_id, reason in info["unreadable"].items():
            console.print(f"[yellow]outputs unreadable, will rerun[/] {job_id}: {reason} "
                          f"({folder / 'jobs' / job_id})", highlight=False, soft_wrap=True)
        for job_id, error in info["failed"].items():
            tail = error.rstrip().splitlines()[-lines:] if lines else []
            console.print(f"[red]failed[/] {job_id}  ({folder / 'jobs' / job_id / 'error.txt'})",
                          highlight=False)
            for text in tail:
                console.print(f"    {text}", highlight=False, markup=False, soft_wrap=True)
        if counts["failed"]:
            raise typer.Exit(1)


def _print_progress(console, progress: dict, running: int) -> None:
    """The running jobs' steps, the robot-steps/s they make now and the time left at it."""
    from workers.timing import PROGRESS_FILE

    jobs = progress["jobs"]
    if running and not jobs:
        console.print(f"  running jobs have no {PROGRESS_FILE} yet (setting up)", highlight=False)
        return
    if not jobs:
        return
    steps = sum(j["step"] for j in jobs.values())
    total = sum(j["steps"] for j in jobs.values())
    line = f"  running: {steps:,}/{total:,} steps of {len(jobs)} jobs ({100 * steps / total:.0f}%)"
    if progress["robot_steps_per_s"]:
        eta = progress["eta_s"]
        line += (f", {progress['robot_steps_per_s']:,.0f} robot-steps/s (each job's mean since its start); "
                 f"{progress['robot_steps_left']:,.0f} robot-steps left, about "
                 f"{eta / 60:.1f} min at this rate (setup of pending jobs not counted"
                 + (f"; {progress['pending_outside_run']} pending jobs outside the last run's "
                    "selection not counted" if progress["pending_outside_run"] else "") + ")")
    else:
        line += "; no job reported in the last 2 min"
    console.print(line, highlight=False, soft_wrap=True)


def _print_packs(console, info: dict, folder: Path) -> None:
    """The last run's packs: where each ran (node, GPU) and its jobs' states; the jobs that
    failed, were interrupted or cannot be read are listed by name."""
    packs = info["manifest"].get("packs") or {}
    if not packs:
        return
    states = info["jobs"]
    console.print(f"  packs (last run): {len(packs)}", highlight=False)
    for pack_id, pack in packs.items():
        found: dict[str, int] = {}
        for job_id in pack["jobs"]:
            state = states.get(job_id, "pending")
            found[state] = found.get(state, 0) + 1
        if pack.get("node"):  # the worker reports where it ran when the pack ends
            where = f"node {pack['node']}" + (f", GPU {','.join(pack['gpus'])}"
                                              if pack.get("gpus") else "")
        elif pack.get("state") == "running":
            where = f"running since {str(pack.get('started_at') or '?')[:19]}"
        else:
            where = "not started"
        took = f", {pack['pack_s']:.0f} s" if pack.get("pack_s") else ""
        split = (f", out of memory: split into {' + '.join(pack['split_into'])}"
                 if pack.get("split_into") else "")
        console.print(f"  {pack_id}: {len(pack['jobs'])} jobs ({where}{took}{split}): "
                      + ", ".join(f"{s} {n}" for s, n in sorted(found.items())),
                      highlight=False)
        # A pack's jobs by name where some need a look (failed, interrupted, unreadable);
        # running, pending and done ones are in the counts above.
        if not split:
            for job_id in pack["jobs"]:
                state = states.get(job_id, "pending")
                if state not in ("done", "running", "pending"):
                    console.print(f"    {job_id}  {state}", highlight=False)
