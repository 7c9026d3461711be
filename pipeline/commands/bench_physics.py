"""`fleetpipe bench physics`."""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("physics")
    def bench_physics(
        task: str = typer.Option("ball_balance", "--task"),
        robots: int = typer.Option(100, "--robots", help="N worlds."),
        steps: int = typer.Option(1000, "--steps", help="Env steps to time."),
        backend: str = typer.Option("cpu", "--backend", help="Physics: cpu (MuJoCo C) | gpu "
                                    "(MuJoCo Warp)."),
        engine: str = typer.Option("batch", "--engine", help="CPU backend engine: batch | rollout."),
        threads: int | None = typer.Option(None, "--threads", help="MuJoCo threads (default: all cores)."),
        settings: list[str] = typer.Option([], "--set", metavar="KEY=VALUE",
                                           help="Task config override (repeatable)."),
        warmup: int = typer.Option(0, "--warmup", help="Untimed steps first (MuJoCo Warp "
                                   "compiles and captures on the first)."),
        reset_worlds: int | None = typer.Option(None, "--reset-worlds", min=0, help="MuJoCo "
                                                "Warp: resets of up to this many worlds "
                                                "run their forward on a spare Data (0: on "
                                                "all worlds) [default: the backend's]."),
        kernels: int = typer.Option(0, "--kernels", min=0, help="MuJoCo Warp on CUDA: "
                                    "then this many steps more with the CUDA graphs off, "
                                    "each kernel's device time recorded (the top 20 and "
                                    "the sum a step)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ) -> None:
        """Robot-steps/s of a backend (physics and task functions, random actions) and ms a
        step by part: the backend's step, its host copies, resets, task functions; with
        --kernels, where MuJoCo Warp's device time goes."""
        from pipeline.bench.options import OptionError, engine_list
        from pipeline.bench.physics import run
        from pipeline.commands.key_values import parse_key_values

        try:
            engines = engine_list(backend)
            if len(engines) != 1:
                raise OptionError(f"{backend!r}: one engine, cpu or gpu", "--backend")
            if reset_worlds is not None and engines != ["gpu"]:
                raise OptionError("--reset-worlds is MuJoCo Warp's: give --backend gpu",
                                  "--reset-worlds")
            if kernels:
                if engines != ["gpu"]:
                    raise OptionError("--kernels times MuJoCo Warp's kernels: give "
                                      "--backend gpu", "--kernels")
                import warp as wp

                wp.config.quiet = True
                if not wp.is_cuda_available():
                    raise OptionError("--kernels times CUDA kernels, and this machine has "
                                      "no CUDA device", "--kernels")
        except OptionError as e:
            raise typer.BadParameter(str(e), param_hint=e.option) from None
        run(task, robots, steps, engine, threads, parse_key_values(settings), json_out,
            backend=backend, warmup=warmup, reset_worlds=reset_worlds, kernels=kernels)
