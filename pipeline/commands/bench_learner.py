"""`fleetpipe bench learner`."""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("learner")
    def bench_learner(
        obs: int = typer.Option(24, "--obs", help="Observation size D (ball_balance: 24)."),
        act: int = typer.Option(3, "--act", help="Action size A (ball_balance: 3)."),
        device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda, cuda:1."),
        robots: int = typer.Option(100, "--robots", help="N robots for act()/risk()."),
        repeat: int = typer.Option(50, "--repeat", help="Timed calls per measurement."),
        steps: int = typer.Option(10_000, "--steps", help="T fleet steps to project a job."),
        precision: str = typer.Option("auto", "--precision",
                                      help="auto (tf32 on CUDA, float32 on the CPU), "
                                      "float32, tf32 (CUDA only) or bfloat16 (LearnerConfig)."),
        goal_critic: bool = typer.Option(False, "--goal-critic",
                                         help="Also time the goal critic (policy ft)."),
        threads: int = typer.Option(0, "--threads", help="torch threads (0: leave as is)."),
        jobs: str = typer.Option("", "--jobs", help="Instead: the packed learner's update "
                                 "at these pack sizes K (comma-separated), each precision "
                                 "of --precision (comma-separated) side by side."),
        goal_every: int = typer.Option(0, "--goal-every", min=0, help="With --jobs: every "
                                       "n-th job has a goal critic (0: none)."),
        profile: bool = typer.Option(False, "--profile", help="With --jobs: the update's "
                                     "top operators (torch.profiler), kernel launches and "
                                     "kernel operators (one launch each on a GPU)."),
        hidden: int = typer.Option(0, "--hidden", min=0, help="With --jobs: hidden width of "
                                   "the members and critics (0: the learner's, 256); tiny "
                                   "widths time the per-job host work alone."),
        batch: int = typer.Option(0, "--batch", min=0, help="With --jobs: minibatch (0: the "
                                  "learner's, 512)."),
        cuda_path: bool = typer.Option(False, "--cuda-path", help="With --jobs on the CPU: "
                                       "elementwise functions in one call per tensor, as on "
                                       "CUDA, not job by job (the CPU's exactness split), to "
                                       "count and time the CUDA path's operators."),
        graphs: str = typer.Option("", "--graphs", help="With --jobs: on (CUDA: the update "
                                   "and the policy and signals each replayed as one CUDA "
                                   "graph), off (kernel by kernel), or "
                                   "on,off side by side (default: on on CUDA, off on the CPU)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ) -> None:
        """Milliseconds per learner update, per act()/risk() for N robots, the per-step
        learner cost, and the batched-vs-looped ensemble speed-up."""
        from pipeline.bench.options import OptionError, graph_list, int_list, precision_list

        try:
            values = precision_list(precision, device)
            sizes = int_list(jobs, "--jobs")
            graph_modes = graph_list(graphs or ("on" if device.startswith("cuda") else "off"),
                                     device)
        except OptionError as e:
            raise typer.BadParameter(str(e), param_hint=e.option) from None
        if sizes:
            from pipeline.bench.learner import run_packed

            shape = {**({"hidden": hidden, "critic_hidden": hidden} if hidden else {}),
                     **({"batch": batch} if batch else {})}
            run_packed(sizes, obs, act, device, values, repeat, goal_every, profile, json_out,
                       sizes=shape, cuda_path=cuda_path, graphs=graph_modes)
            return
        if len(values) != 1:
            raise typer.BadParameter(f"give one precision, got {precision!r}",
                                     param_hint="--precision")
        from pipeline.bench.learner import run

        run(obs_dim=obs, act_dim=act, device=device, robots=robots, repeat=repeat,
            steps=steps, precision=precision, goal_critic=goal_critic,
            threads=threads or None, json_out=json_out)
