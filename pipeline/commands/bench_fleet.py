"""`fleetpipe bench fleet`."""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("fleet")
    def bench_fleet(
        task: str = typer.Option("ball_balance", "--task"),
        robots: int = typer.Option(100, "--robots", help="N robots."),
        humans: int = typer.Option(5, "--humans", help="H humans."),
        steps: int = typer.Option(1000, "--steps", help="Fleet steps to time."),
        policy: str = typer.Option("asa", "--policy"),
        network: str = typer.Option("always", "--network"),
        device: str = typer.Option("cpu", "--device", help="Learner device: cpu | cuda | auto."),
        backend: str = typer.Option("cpu", "--backend", help="Physics: cpu (MuJoCo C) | gpu "
                                    "(MuJoCo Warp)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ) -> None:
        """Robot-steps/s of a full job next to raw physics, and each part's share of time."""
        from pipeline.bench.fleet import run

        run(task=task, robots=robots, humans=humans, steps=steps, policy=policy,
            network=network, device=device, json_out=json_out, backend=backend)
