"""The `fleetpipe` command line.

Commands live in `pipeline/commands/<name>.py`, each with `register(app, bench_app,
expert_app)`. They import heavy dependencies (ray, torch, mujoco, mlflow) inside the command
body so that `fleetpipe --help` stays fast.
"""

from __future__ import annotations

import typer

from pipeline.commands import (
    bench_allocation,
    bench_faults,
    bench_fleet,
    bench_learner,
    bench_physics,
    bench_sweep,
    calibrate,
    expert,
    job,
    networks,
    results,
    sweep,
)

app = typer.Typer(help="Fleet supervisor allocation experiments (ASA, n-ASA and baselines).",
                  no_args_is_help=True, pretty_exceptions_show_locals=False)
bench_app = typer.Typer(help="Benchmarks: allocation, learner, fleet, physics, sweep, faults.",
                        no_args_is_help=True)
expert_app = typer.Typer(help="Train and evaluate the expert supervisors.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
app.add_typer(expert_app, name="expert")

# One entry per module in pipeline/commands/.
COMMAND_MODULES = (bench_allocation, bench_faults, calibrate, expert, job, bench_fleet, networks,
                   bench_learner, bench_physics, bench_sweep, results, sweep)

for _module in COMMAND_MODULES:
    _module.register(app, bench_app, expert_app)


if __name__ == "__main__":
    app()
