"""`fleetpipe bench faults`."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("faults")
    def bench_faults(
        trials: int = typer.Option(10, "--trials", min=1, help="Trials (fault kinds in turn: "
                                   "driver, worker, ray_head, mlflow_lock)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the fault moments."),
        workdir: Path | None = typer.Option(None, "--workdir", help="Where the sweeps go "
                                            "(default: a new temp folder, kept)."),
        policies: int = typer.Option(4, "--policies", min=1, max=7, help="Policies of the "
                                     "quick sweep to keep (from its end: asa, n_asa, ...)."),
        seeds: int = typer.Option(2, "--seeds", min=1, help="Seeds per policy."),
        steps: int = typer.Option(60, "--steps", min=1, help="Steps per job."),
        max_parallel: int = typer.Option(2, "--max-parallel", min=1, help="Jobs at once."),
        parallel: int = typer.Option(1, "--parallel", min=1, help="Trials at once (each "
                                     "its own sweep processes)."),
        delay_s: float = typer.Option(0.0, "--delay-s", min=0.0, hidden=True,
                                      help="Pad each job (tests)."),
        job_fn: str = typer.Option("workers.fleet:run_job", "--job-fn", hidden=True,
                                   help="The job function (tests)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
        markdown: bool = typer.Option(False, "--markdown", help="Print a Markdown table."),
    ) -> None:
        """Kill the driver, a worker, the Ray head or lock the MLflow store at random
        moments of a small sweep; resume; check tables, store, attempts, temp files."""
        from pipeline.bench.faults import run

        if not run(trials, seed, workdir, job_fn, policies, seeds, steps, delay_s,
                   max_parallel, json_out, markdown, parallel):
            raise typer.Exit(1)
