"""`fleetpipe expert train` and `fleetpipe expert eval`."""

from __future__ import annotations

import typer


def check_task(task: str) -> None:
    """Exit 2 with one line for an unknown or not-built task (before any work)."""
    from tasks.base import TaskNotBuiltError, task_class

    try:
        task_class(task)
    except (TaskNotBuiltError, ValueError) as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @expert_app.command("train")
    def expert_train(
        task: str = typer.Argument(..., help="Task name, e.g. ball_balance."),
        steps: int = typer.Option(20_000_000, "--steps", help="Total robot-steps of PPO."),
        envs: int = typer.Option(256, "--envs", help="Parallel worlds."),
        device: str = typer.Option("auto", "--device", help="cpu, cuda or auto."),
        seed: int = typer.Option(0, "--seed"),
        threads: int = typer.Option(None, "--threads", help="MuJoCo threads (default: all "
                                    "cores)."),
        out: str = typer.Option(None, "--out", help="Weights file (default "
                                "artifacts/experts/TASK.pt)."),
        log: str = typer.Option(None, "--log", help="JSON-lines training log (default "
                                "beside the weights, TASK.train.jsonl)."),
    ) -> None:
        """Train the expert supervisor of TASK with PPO on the batched CPU physics."""
        import json
        from pathlib import Path

        import torch

        from tasks.experts.policy import expert_path
        from tasks.experts.ppo import PPOConfig, train_ppo

        check_task(task)  # clear error for unknown or not-built tasks before any work
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        out_path = Path(out) if out else expert_path(task)
        log_path = Path(log) if log else out_path.with_suffix(".train.jsonl")
        cfg = PPOConfig(total_steps=steps, n_envs=envs, seed=seed, device=device,
                        physics_threads=threads)
        summary = train_ppo(task, cfg, out_path, log_path)
        typer.echo(json.dumps({"weights": str(out_path), **summary["last"][-1]}))

    @expert_app.command("eval")
    def expert_eval(
        task: str = typer.Argument(..., help="Task name, e.g. ball_balance."),
        episodes: int = typer.Option(100, "--episodes", help="Episodes per policy."),
        seed: int = typer.Option(0, "--seed"),
        device: str = typer.Option("auto", "--device", help="cpu, cuda or auto."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
        report: bool = typer.Option(False, "--report", help="Also write "
                                    "artifacts/experts/TASK.md and TASK.json."),
    ) -> None:
        """Success rate, mean return and violation rate of the expert, a random policy and
        the robot policy after behaviour-cloning pretraining on the expert's demos."""
        import json

        from tasks.experts.evaluate import evaluate_all, format_table, write_report

        check_task(task)
        results = evaluate_all(task, episodes=episodes, seed=seed, device=device)
        if report:
            write_report(task, results, episodes=episodes, seed=seed)
        if json_out:
            typer.echo(json.dumps({k: results[k] for k in ("expert", "random",
                                                            "pretrained")}))
        else:
            typer.echo(format_table(task, results))

    @expert_app.command("study")
    def expert_study(
        task: str = typer.Argument(..., help="Task name, e.g. ball_balance."),
        episodes: int = typer.Option(200, "--episodes", help="Episodes per row."),
        seeds: int = typer.Option(2, "--seeds", help="Learner seeds per design."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
        report: bool = typer.Option(False, "--report", help="Also write "
                                    "artifacts/experts/TASK.bc_study.md and .json."),
    ) -> None:
        """Behaviour cloning against the expert under several demonstration designs and
        learner settings: how close the pretrained robot policy gets to its supervisor."""
        import json

        from tasks.experts.bc_study import format_study, run_study, write_study
        from tasks.experts.policy import expert_path

        check_task(task)
        if episodes < 1 or seeds < 1:
            raise typer.BadParameter("--episodes and --seeds must be >= 1")
        result = run_study(task, episodes=episodes, seeds=tuple(range(seeds)))
        if report:
            write_study(result, expert_path(task).with_suffix(".bc_study.md"))
        typer.echo(json.dumps(result) if json_out else format_study(result))
