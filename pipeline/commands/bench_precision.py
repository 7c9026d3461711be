"""`fleetpipe bench precision`."""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("precision")
    def bench_precision(
        task: str = typer.Option("ball_balance", "--task", help="A task, several "
                                 "(comma-separated) or all."),
        device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda, cuda:1."),
        precision: str = typer.Option("", "--precision", help="Precisions to compare with "
                                      "float32 (comma-separated; default: tf32,bfloat16 on "
                                      "CUDA, bfloat16 on the CPU)."),
        seeds: str = typer.Option("0,1", "--seeds", help="Learner (and job) seeds; the "
                                  "second one's float32 run is the seed spread."),
        updates: int = typer.Option(200, "--updates", min=0, help="Fleet steps of learning "
                                    "after pretraining (--labels labels and 100 noisy "
                                    "transitions each)."),
        labels: int = typer.Option(5, "--labels", min=1, help="Expert labels a fleet step "
                                   "of learning adds (the learner trains once more than "
                                   "its batch, 512, have come: after about 103 steps at 5)."),
        held_out: int = typer.Option(2000, "--held-out", min=10, help="Held-out expert "
                                     "pairs the learners are measured on."),
        pretrain_steps: int = typer.Option(0, "--pretrain-steps", min=0, help="BC "
                                           "pretraining steps (0: the task's learner's)."),
        pairs: int = typer.Option(0, "--pairs", min=0, help="Pretraining pairs (0: the "
                                  "task's learner's)."),
        job_steps: int = typer.Option(0, "--job-steps", min=0, help="Also one job per "
                                      "precision and seed of this many steps (0: none; "
                                      "paper scale: 10000)."),
        job_robots: int = typer.Option(100, "--job-robots", min=1),
        job_humans: int = typer.Option(5, "--job-humans", min=0),
        job_policy: str = typer.Option("asa", "--job-policy"),
        job_network: str = typer.Option("always", "--job-network"),
        backend: str = typer.Option("cpu", "--backend", help="The jobs' physics: cpu "
                                    "(MuJoCo C) or gpu (MuJoCo Warp)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object a task."),
    ) -> None:
        """Learning quality in each precision against float32: held-out BC loss,
        uncertainty and risk distributions, and (with --job-steps) a job's success and
        effort, beside float32's seed-to-seed spread."""
        from pipeline.bench.options import (
            OptionError,
            engine_list,
            int_list,
            precision_list,
            task_list,
        )
        from tasks.base import TASKS
        from workers.allocation import POLICIES
        from workers.networks import NETWORK_NAMES

        try:
            tasks = task_list(task, TASKS)
            cuda = device.startswith("cuda")
            values = precision_list(precision or ("tf32,bfloat16" if cuda else "bfloat16"),
                                    device)
            if "auto" in values:
                raise OptionError("auto is one of the others on each device: name it",
                                  "--precision")
            seed_list = int_list(seeds, "--seeds", low=0)
            if not seed_list or len(set(seed_list)) != len(seed_list):
                raise OptionError(f"{seeds!r}: give distinct seeds, comma-separated",
                                  "--seeds")
            if job_policy not in POLICIES:
                raise OptionError(f"{job_policy!r}: valid: {', '.join(POLICIES)}",
                                  "--job-policy")
            if job_network not in NETWORK_NAMES:
                raise OptionError(f"{job_network!r}: valid: {', '.join(NETWORK_NAMES)}",
                                  "--job-network")
            if job_steps and len(engine_list(backend)) != 1:
                raise OptionError(f"{backend!r}: give one backend, cpu or gpu", "--backend")
            if cuda:
                import torch

                if not torch.cuda.is_available():
                    raise OptionError(f"{device!r}: no CUDA GPU here", "--device")
        except OptionError as e:
            raise typer.BadParameter(str(e), param_hint=e.option) from None
        from pipeline.bench.precision import run

        run(tasks, device, values, seed_list, updates, held_out, job_steps, job_robots,
            job_humans, job_policy, job_network, backend, json_out,
            overrides={**({"pretrain_steps": pretrain_steps} if pretrain_steps else {}),
                     **({"pretrain_pairs": pairs} if pairs else {})}, labels=labels)
