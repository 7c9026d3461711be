"""`fleetpipe aggregate SWEEP`, `fleetpipe report SWEEP`, `fleetpipe sync SWEEP`,
`fleetpipe ui`."""

from __future__ import annotations

from pathlib import Path

import typer

TRACKING_HELP = "MLflow tracking URI (default: sqlite:///<repo>/artifacts/mlflow.db)."
SWEEP_HELP = "Sweep folder (what `fleetpipe sweep` wrote), or a sweep name (artifacts/sweeps/<name>)."


def _sweep_folder(sweep: Path) -> Path:
    """The sweep folder SWEEP names, or exit 2 with what was wrong (no traceback)."""
    from pipeline.run.manifest import NotASweepFolder, sweep_folder_of

    try:
        return sweep_folder_of(sweep)
    except NotASweepFolder as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None


def _print_outputs(sweep: Path, result: dict) -> None:
    from pipeline.read.report import report_path

    typer.echo(f"wrote {len(result['tables'])} table files to {sweep / 'tables'} and "
               f"{len(result['figures'])} figure files to {sweep / 'figures'}")
    typer.echo(f"report: {report_path(sweep).resolve()} "
               f"(`fleetpipe report {sweep} --open` opens it)")


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @app.command("aggregate")
    def aggregate(
        sweep: Path = typer.Argument(..., help=SWEEP_HELP, show_default=False),
        no_figures: bool = typer.Option(False, "--no-figures", help="Tables only."),
    ) -> None:
        """Rebuild the tables, figures and report page of a sweep folder from its finished
        jobs.

        Tables 1 and 3, the comparison with the paper, Figures 2-13, tables/report.html;
        works on a partial sweep and says what is missing."""
        from pipeline.read.report import aggregate_with_report

        sweep = _sweep_folder(sweep)
        result = aggregate_with_report(sweep, figures=not no_figures)
        for line in result["notes"]:
            typer.echo(line)
        _print_outputs(sweep, result)

    @app.command("report")
    def report(
        sweep: Path = typer.Argument(..., help=SWEEP_HELP, show_default=False),
        open_page: bool = typer.Option(False, "--open", help="Open the page in the "
                                       "default web browser."),
        rebuild: bool = typer.Option(False, "--rebuild", help="Aggregate the finished jobs "
                                     "first (as `fleetpipe aggregate`)."),
    ) -> None:
        """The sweep's report page (tables/report.html): tables, figures and the
        comparison with the paper on one self-contained page. Builds the tables first when
        the sweep has none yet."""
        from pipeline.read.report import aggregate_with_report, report_path, write_report

        sweep = _sweep_folder(sweep)
        if rebuild or not list((sweep / "tables").glob("*.md")):
            result = aggregate_with_report(sweep)
            for line in result["notes"]:
                typer.echo(line)
        else:
            write_report(sweep)
        page = report_path(sweep).resolve()
        typer.echo(f"report: {page}")
        if open_page:
            import webbrowser

            if not webbrowser.open(page.as_uri()):
                typer.echo(f"no web browser found here; open {page.as_uri()} yourself", err=True)

    @app.command("sync")
    def sync(
        sweep: Path = typer.Argument(..., help=SWEEP_HELP, show_default=False),
        tracking_uri: str = typer.Option(None, "--tracking-uri", help=TRACKING_HELP,
                                         show_default=False),
    ) -> None:
        """Log to MLflow the finished jobs of SWEEP that have no run there yet, and attach
        its tables, figures and report page to the sweep's run.

        Idempotent: runs are matched by job id, nothing is logged twice."""
        from pipeline.run.tracking import pending_jobs, sync_sweep

        sweep = _sweep_folder(sweep)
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
                   f"{report['parent_run_id']}, with {', '.join(report['outputs']) or 'no outputs'})")

    @app.command("ui")
    def ui(
        tracking_uri: str = typer.Option(None, "--tracking-uri", help=TRACKING_HELP,
                                         show_default=False),
        port: int = typer.Option(5000, "--port", help="Port to serve on."),
        host: str = typer.Option("127.0.0.1", "--host",
                                 help="Interface to bind (loopback by default; 0.0.0.0 "
                                      "exposes the UI to the network)."),
    ) -> None:
        """Start the MLflow UI for the tracking store (Ctrl-C stops it)."""
        import os
        import sys

        from pipeline.run.tracking import redact, ui_command, ui_url

        command = ui_command(tracking_uri, host=host, port=port)
        store = command[command.index("--backend-store-uri") + 1]
        typer.echo(f"MLflow UI for {redact(store)}: open {ui_url(tracking_uri, host, port)}")
        sys.stdout.flush()
        env = {**os.environ, "MLFLOW_DISABLE_TELEMETRY": os.environ.get(
            "MLFLOW_DISABLE_TELEMETRY", "true")}
        # Replace this process, so that signals (Ctrl-C, kill) reach the server directly
        # and no orphan is left behind.
        os.execve(command[0], command, env)
