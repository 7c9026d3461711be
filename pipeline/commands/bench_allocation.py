"""`fleetpipe bench allocation`."""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("allocation")
    def bench_allocation(
        robots: int = typer.Option(100, "--robots", help="N robots."),
        humans: int = typer.Option(5, "--humans", help="H humans."),
        repeat: int = typer.Option(200, "--repeat", help="Timed fleet steps per policy."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object {policy: ms}."),
    ) -> None:
        """Milliseconds per fleet step of every allocation policy (median over repeats)."""
        from pipeline.bench.allocation import run

        run(robots=robots, humans=humans, repeat=repeat, json_out=json_out)
