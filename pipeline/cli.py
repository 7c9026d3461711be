"""The `fleetpipe` command line.

Commands live in `pipeline/commands/<name>.py`, each with `register(app, bench_app,
expert_app)`. They import heavy dependencies (ray, torch, mujoco, mlflow) inside the command
body so that `fleetpipe --help` stays fast.
"""

from __future__ import annotations

import typer
import typer.core


def _flag_type_hidden() -> None:
    """typer 0.29's rich help prints `<bool>` beside every on/off flag, which takes no
    value; show no type for flags (options with values keep theirs)."""
    option = getattr(typer.core, "TyperOption", None)
    display = getattr(option, "display_type_rich", None)
    if display is None or getattr(display, "_fleetpipe", False):
        return

    def display_type_rich(self, ctx):  # noqa: ANN001, ANN202 - typer's signature
        if getattr(self, "is_flag", False) and self.metavar is None:
            return None
        return display(self, ctx)

    display_type_rich._fleetpipe = True
    option.display_type_rich = display_type_rich


_flag_type_hidden()

from pipeline.commands import (  # noqa: E402 - after the help patch above
    bench_allocation,
    bench_faults,
    bench_fleet,
    bench_learner,
    bench_physics,
    bench_precision,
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
bench_app = typer.Typer(help="Benchmarks: allocation, learner, fleet, physics, precision, sweep, "
                        "faults.",
                        no_args_is_help=True)
expert_app = typer.Typer(help="Train and evaluate the expert supervisors.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
app.add_typer(expert_app, name="expert")

# One entry per module in pipeline/commands/.
COMMAND_MODULES = (bench_allocation, bench_faults, calibrate, expert, job, bench_fleet, networks,
                   bench_learner, bench_physics, bench_precision, bench_sweep, results, sweep)

for _module in COMMAND_MODULES:
    _module.register(app, bench_app, expert_app)


if __name__ == "__main__":
    app()
