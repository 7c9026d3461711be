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


# The sweep config whose pretraining `fleetpipe expert eval` reports by default.
GRID_CONFIG = "paper"


def grid_pretrain_pairs(task: str, config: str = GRID_CONFIG) -> int:
    """The `pretrain_pairs` the sweep config `config` gives TASK's jobs (the learner's
    default where it sets none); ValueError where its jobs of TASK disagree or it has none."""
    from pipeline.config import expand, load_config
    from workers.learner_config import LearnerConfig

    pairs = {LearnerConfig.for_task(task, **job.settings["learner"]).pretrain_pairs
             for job in expand(load_config(config)) if job.task == task}
    if len(pairs) != 1:
        raise ValueError(f"configs/{config}.yaml gives {task}'s jobs "
                         f"{sorted(pairs) or 'no'} pretraining pair counts, not one")
    return pairs.pop()


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @expert_app.command("train")
    def expert_train(
        task: str = typer.Argument(..., help="Task name, e.g. ball_balance."),
        steps: int = typer.Option(None, "--steps", help="Total robot-steps of PPO "
                                  "(default: the task's, tasks/experts/ppo.py TASK_PPO)."),
        envs: int = typer.Option(None, "--envs", help="Parallel worlds (default: the "
                                 "task's)."),
        device: str = typer.Option("auto", "--device", help="Device of the nets: cpu, "
                                   "cuda or auto."),
        physics: str = typer.Option(None, "--physics", help="Physics of the training "
                                    "worlds: cpu (MuJoCo C, the default) or gpu (MuJoCo "
                                    "Warp); a resumed run may switch."),
        seed: int = typer.Option(None, "--seed", help="Seed (default 0)."),
        threads: int = typer.Option(None, "--threads", help="MuJoCo threads (default: all "
                                    "cores)."),
        torch_threads: int = typer.Option(None, "--torch-threads", help="CPU threads of "
                                          "the nets (default 1; physics takes the cores)."),
        time_limit: float = typer.Option(None, "--time-limit", help="Seconds: stop after "
                                         "the iteration that passes it, with weights and "
                                         "checkpoint written (continue with --resume)."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in the "
                                    "checkpoint beside the weights (TASK.ckpt.pt)."),
        settings: list[str] = typer.Option([], "--set", metavar="KEY=VALUE", help="A "
                                           "PPO hyperparameter (a PPOConfig field, "
                                           "repeatable), e.g. --set horizon=8."),
        out: str = typer.Option(None, "--out", help="Weights file (default "
                                "artifacts/experts/TASK.pt)."),
        log: str = typer.Option(None, "--log", help="JSON-lines training log (default "
                                "beside the weights, TASK.train.jsonl)."),
    ) -> None:
        """Train the expert supervisor of TASK with PPO on batched physics (MuJoCo C
        over the cores, or MuJoCo Warp with --physics gpu)."""
        import json
        from dataclasses import asdict
        from pathlib import Path

        import torch

        from pipeline.commands.key_values import parse_key_values
        from tasks.env import BACKENDS
        from tasks.experts.policy import expert_path
        from tasks.experts.ppo import (
            PPOConfig,
            checkpoint_path,
            ppo_config,
            ppo_fields,
            read_checkpoint,
            train_ppo,
        )

        check_task(task)  # clear error for unknown or not-built tasks before any work
        for name, value in (("--steps", steps), ("--envs", envs), ("--threads", threads),
                            ("--torch-threads", torch_threads)):
            if value is not None and value < 1:
                raise typer.BadParameter(f"{name} must be >= 1, got {value}")
        if physics is not None and physics not in BACKENDS:
            raise typer.BadParameter(f"--physics must be {' or '.join(BACKENDS)}, got "
                                     f"{physics!r}")
        if physics == "gpu":
            from tasks.backend_gpu import warp_available

            if not warp_available():
                raise typer.BadParameter("--physics gpu needs MuJoCo Warp: pip install "
                                         "-e '.[gpu]'")
        if time_limit is not None and time_limit <= 0:
            raise typer.BadParameter(f"--time-limit must be > 0 s, got {time_limit}")
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        try:
            hyper = ppo_fields(parse_key_values(settings))
        except ValueError as err:
            raise typer.BadParameter(str(err), param_hint="--set") from None
        out_path = Path(out) if out else expert_path(task)
        log_path = Path(log) if log else out_path.with_suffix(".train.jsonl")
        given = {"total_steps": steps, "n_envs": envs, "seed": seed, "device": device,
                 "physics": physics, "physics_threads": threads,
                 "torch_threads": torch_threads, "time_limit_s": time_limit, **hyper}
        if resume:  # the checkpoint's settings, then what was given on this command line
            ckpt = checkpoint_path(out_path)
            try:
                saved = read_checkpoint(ckpt)["config"]
            except (FileNotFoundError, ValueError) as err:
                raise typer.BadParameter(str(err), param_hint="--resume") from None
            saved["time_limit_s"] = None
            cfg = PPOConfig(**{**saved, **{k: v for k, v in given.items() if v is not None}})
        else:
            cfg = ppo_config(task, **given)
        try:
            summary = train_ppo(task, cfg, out_path, log_path, resume=resume)
        except ValueError as err:
            raise typer.BadParameter(str(err)) from None
        last = summary["last"][-1] if summary["last"] else {}
        typer.echo(json.dumps({"weights": str(out_path), "finished": summary["finished"],
                               "checkpoint": str(checkpoint_path(out_path)),
                               "config": {k: v for k, v in asdict(cfg).items()
                                          if k in ("total_steps", "n_envs", "device",
                                                   "physics")},
                               **last}))

    @expert_app.command("eval")
    def expert_eval(
        task: str = typer.Argument(..., help="Task name, e.g. ball_balance."),
        episodes: int = typer.Option(100, "--episodes", help="Episodes per policy."),
        seed: int = typer.Option(0, "--seed"),
        device: str = typer.Option("auto", "--device", help="cpu, cuda or auto."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
        report: bool = typer.Option(False, "--report", help="Also write "
                                    "artifacts/experts/TASK.md and TASK.json."),
        pretrain_pairs: int = typer.Option(None, "--pretrain-pairs", help="Expert pairs of "
                                           "the robot policy's BC pretraining (default: "
                                           "what configs/paper.yaml gives TASK's jobs)."),
    ) -> None:
        """Success rate, mean return and violation rate of the expert, a random policy and
        the robot policy after behaviour-cloning pretraining on the expert's demos (as
        many pairs as the paper grid's jobs of TASK pretrain on)."""
        import json

        from tasks.demos import DEMO_STEPS
        from workers.expert_eval import evaluate_all, format_table, write_report

        check_task(task)
        source = None
        if pretrain_pairs is None:
            pretrain_pairs = grid_pretrain_pairs(task)
            source = f"the setting configs/{GRID_CONFIG}.yaml gives {task}'s jobs"
        elif pretrain_pairs < DEMO_STEPS:
            raise typer.BadParameter(f"--pretrain-pairs must be >= {DEMO_STEPS}, got "
                                     f"{pretrain_pairs}")
        results = evaluate_all(task, episodes=episodes, seed=seed, device=device,
                               pretrain_pairs=pretrain_pairs)
        if report:
            write_report(task, results, episodes=episodes, seed=seed, pairs_source=source)
        if json_out:
            typer.echo(json.dumps({k: results[k] for k in ("expert", "random", "pretrained",
                                                            "pretrain_pairs")}))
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

        from tasks.experts.policy import expert_path
        from workers.bc_study import format_study, run_study, write_study

        check_task(task)
        if episodes < 1 or seeds < 1:
            raise typer.BadParameter("--episodes and --seeds must be >= 1")
        result = run_study(task, episodes=episodes, seeds=tuple(range(seeds)))
        if report:
            write_study(result, expert_path(task).with_suffix(".bc_study.md"))
        typer.echo(json.dumps(result) if json_out else format_study(result))
