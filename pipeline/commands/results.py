"""`fleetpipe aggregate SWEEP`, `fleetpipe sync SWEEP`, `fleetpipe ui`."""

from __future__ import annotations

from pathlib import Path

import typer

TRACKING_HELP = "MLflow tracking URI (default: sqlite:///<repo>/artifacts/mlflow.db)."


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @app.command("aggregate")
    def aggregate(
        sweep: Path = typer.Argument(..., help="Sweep folder (holds jobs/<job_id>/)."),
        no_figures: bool = typer.Option(False, "--no-figures", help="Tables only."),
    ) -> None:
        """Rebuild the tables and figures of a sweep folder from its finished jobs.

        Tables 1 and 3, the comparison with the paper, Figures 2-13; works on a partial sweep
        and says what is missing."""
        from pipeline.aggregate import aggregate_sweep

        if not sweep.is_dir():
            raise typer.BadParameter(f"sweep folder not found: {sweep}", param_hint="SWEEP")
        result = aggregate_sweep(sweep, figures=not no_figures)
        for line in result["notes"]:
            typer.echo(line)
        typer.echo(f"wrote {len(result['tables'])} table files to {sweep / 'tables'} and "
                   f"{len(result['figures'])} figure files to {sweep / 'figures'}")

    @app.command("sync")
    def sync(
        sweep: Path = typer.Argument(..., help="Sweep folder (holds jobs/<job_id>/)."),
        tracking_uri: str = typer.Option(None, "--tracking-uri", help=TRACKING_HELP),
    ) -> None:
        """Log to MLflow the finished jobs of SWEEP that have no run there yet.

        Idempotent: runs are matched by job id, nothing is logged twice."""
        from pipeline.tracking import pending_jobs, sync_sweep

        if not sweep.is_dir():
            raise typer.BadParameter(f"sweep folder not found: {sweep}", param_hint="SWEEP")
        try:
            report = sync_sweep(sweep, tracking_uri)
        except Exception as exc:  # noqa: BLE001 - report the store's error plainly
            typer.echo(f"sync failed: {type(exc).__name__}: {exc}", err=True)
            still = pending_jobs(sweep)
            if still:
                typer.echo(f"{len(still)} job(s) still waiting to be logged", err=True)
            raise typer.Exit(1) from exc
        typer.echo(f"{report['tracking_uri']}: logged {len(report['logged'])} job(s), "
                   f"{len(report['already'])} already there (sweep run "
                   f"{report['parent_run_id']})")

    @app.command("ui")
    def ui(
        tracking_uri: str = typer.Option(None, "--tracking-uri", help=TRACKING_HELP),
        port: int = typer.Option(5000, "--port", help="Port to serve on."),
        host: str = typer.Option("127.0.0.1", "--host",
                                 help="Interface to bind (loopback by default; 0.0.0.0 "
                                      "exposes the UI to the network)."),
    ) -> None:
        """Start the MLflow UI for the tracking store (Ctrl-C stops it)."""
        import os
        import sys

        from pipeline.tracking import redact, ui_command

        command = ui_command(tracking_uri, host=host, port=port)
        store = command[command.index("--backend-store-uri") + 1]
        typer.echo(f"MLflow UI for {redact(store)} on http://{host}:{port}")
        sys.stdout.flush()
        env = {**os.environ, "MLFLOW_DISABLE_TELEMETRY": os.environ.get(
            "MLFLOW_DISABLE_TELEMETRY", "true")}
        # Replace this process, so that signals (Ctrl-C, kill) reach the server directly
        # and no orphan is left behind.
        os.execve(command[0], command, env)
