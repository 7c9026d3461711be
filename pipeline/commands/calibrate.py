"""`fleetpipe calibrate CONFIG`: thresholds set to a declared human-effort budget."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @app.command("calibrate")
    def calibrate(
        config: str = typer.Argument(..., help="Sweep file, or a name in configs/."),
        steps: int | None = typer.Option(None, "--steps", min=1, help="Steps per "
                                         "calibration run [default: per task, its longest "
                                         "warm-up t_W + 1,000]."),
        seeds: str = typer.Option("0", "--seeds", help="Calibration seeds, comma-separated."),
        network: str = typer.Option("always", "--network", help="Network of the runs."),
        budget: str = typer.Option("table3", "--budget", help="Effort per 10,000 steps and "
                                   "5 humans: table3 (per task and policy, what the paper's "
                                   "Table 3 implies on --network), spec (the tasks' random "
                                   "budgets), paper (the paper's ASA, Table 1) or "
                                   "task=effort,..."),
        tolerance: float = typer.Option(0.1, "--tolerance", min=0.0, help="Relative effort "
                                        "error that ends a search."),
        max_rounds: int = typer.Option(8, "--max-rounds", min=0, help="Search rounds "
                                       "after the first."),
        points: int = typer.Option(1, "--points", min=1, help="Thresholds tried per policy "
                                   "and round (1: bisection; P: the bracket shrinks "
                                   "(P + 1)-fold a round, in fewer, larger rounds: for a GPU, "
                                   "whose packs run a round's jobs at once)."),
        policies: str | None = typer.Option(None, "--policies", help="Only these policies, "
                                            "comma-separated [default: the sweep's]."),
        only: list[str] | None = typer.Option(
            None, "--only", metavar="FIELD=VALUE,...", help="Only the tasks and policies of "
            "the jobs these filters select (as `fleetpipe sweep --only`), e.g. --only "
            "task=humanoid."),
        out: Path | None = typer.Option(None, "--out", help="Folder of the calibration runs "
                                        "[default: artifacts/calibration/<config name>]."),
        write_to: Path | None = typer.Option(None, "--write-to", help="Calibrated sweep file "
                                             "[default: <config>_effort.yaml beside it]."),
        job_fn: str | None = typer.Option(None, "--job-fn", hidden=True, help="Job function "
                                          "(tests)."),
    ) -> None:
        """Set each policy's thresholds so that its mean human effort over calibration runs
        matches a budget per task and policy; writes a sweep file that extends CONFIG with them.
        Rerun to resume: finished calibration runs are reused."""
        from pipeline.run.calibrate import calibrate_command

        calibrate_command(config, steps=steps, seeds=seeds, network=network, budget=budget,
                          tolerance=tolerance, max_rounds=max_rounds, points=points,
                          policies=policies,
                          out=out, only=only,
                          write_to=write_to, job_fn=job_fn,
                          command=shlex.join(["fleetpipe", *sys.argv[1:]]))
