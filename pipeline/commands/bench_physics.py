"""`fleetpipe bench physics`."""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("physics")
    def bench_physics(
        task: str = typer.Option("ball_balance", "--task"),
        robots: int = typer.Option(100, "--robots", help="N worlds."),
        steps: int = typer.Option(1000, "--steps", help="Env steps to time."),
        engine: str = typer.Option("batch", "--engine", help="CPU backend engine: batch | rollout."),
        threads: int | None = typer.Option(None, "--threads", help="MuJoCo threads (default: all cores)."),
        settings: list[str] = typer.Option([], "--set", metavar="KEY=VALUE",
                                           help="Task config override (repeatable)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ) -> None:
        """Robot-steps/s of the CPU backend: physics and task functions, random actions."""
        from pipeline.bench.physics import run
        from pipeline.commands.key_values import parse_key_values

        run(task, robots, steps, engine, threads, parse_key_values(settings), json_out)
