"""`fleetpipe bench sweep`."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("sweep")
    def bench_sweep(
        config: str = typer.Option("paper", "--config", help="Sweep config whose jobs are "
                                   "packed and projected."),
        task: str = typer.Option("ball_balance", "--task", help="The config's jobs of these "
                                 "tasks are packed, one task after another (comma-separated, "
                                 "or all: every task of the config)."),
        packs: str = typer.Option("1,8,32,64,128", "--packs", help="Pack sizes K to time, "
                                  "or auto: the packs `sweep --pack auto` would run on this "
                                  "GPU (each task's pack size for a whole run's memory, as "
                                  "many at once as it runs; --device cuda)."),
        steps: int = typer.Option(400, "--steps", min=2, help="Fleet steps per pack."),
        backend: str = typer.Option("cpu", "--backend", help="Physics of the packs: cpu "
                                    "(MuJoCo C on --threads) | gpu (MuJoCo Warp); both, "
                                    "comma-separated, are timed side by side and each task "
                                    "projected on its faster one."),
        device: str = typer.Option("cpu", "--device", help="Learner device of the packs: "
                                   "cpu | cuda."),
        threads: int | None = typer.Option(None, "--threads", min=1, help="Threads of a "
                                           "pack [default: all CPUs]."),
        processes: int = typer.Option(0, "--processes", min=0, help="Baseline: this many "
                                      "independent single-job processes at once (0: none)."),
        process_steps: int | None = typer.Option(None, "--process-steps", min=2,
                                                 help="Steps of each baseline job "
                                                 "[default: --steps]."),
        physics: str = typer.Option("", "--physics", help="Also time raw physics at these "
                                    "world counts (comma-separated)."),
        allocation_workers: str = typer.Option("0", "--allocation-workers", help="Each "
                                               "pack's allocation on this many forked "
                                               "processes (0: the pack's own); several, "
                                               "comma-separated, are timed side by side."),
        precision: str = typer.Option("", "--precision", help="The jobs' precision setting "
                                      "(auto, float32, tf32: CUDA only, bfloat16) [default: "
                                      "the config's]; several, comma-separated, are timed "
                                      "side by side and projected one by one."),
        fastest_precision: bool = typer.Option(False, "--fastest-precision", help="Project "
                                               "from each K's fastest precision, not per "
                                               "precision."),
        at_once: str = typer.Option("1", "--at-once", help="Packs of K run at the same time "
                                    "on the one GPU, each its own process with 1/M of the "
                                    "threads (as `sweep --pack auto` places them); several, "
                                    "comma-separated, are timed side by side."),
        graphs: str = typer.Option("", "--graphs", help="With --device cuda: on (each pack's "
                                   "forward and update each replayed as one CUDA graph, the "
                                   "default), off "
                                   "(kernel by kernel), or on,off side by side (each K's "
                                   "faster one projected)."),
        open_gate: bool = typer.Option(False, "--open-gate", help="Every job's learner trains "
                                       "from the first step (its gate counted as passed), "
                                       "so that a short bench steps at a whole run's "
                                       "training load: an upper estimate of a run's step."),
        gpu_sharing: str = typer.Option("auto", "--gpu-sharing", help="Packs at once on "
                                        "the GPU: 'turns' (time slices), 'mps' (CUDA's "
                                        "Multi-Process Service, started for the bench; "
                                        "turns, with a warning, where it cannot start) or "
                                        "'auto' (as `sweep`: mps for --device cuda on a GPU "
                                        "that runs no other process, else turns)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
        out_json: Path | None = typer.Option(None, "--out", help="Also write the results "
                                             "to this JSON file (rewritten as they come)."),
    ) -> None:
        """Robot-steps/s of K jobs packed in one process (K = 1, 8, 32, ...) against
        independent job processes, time per part, and the config's projected wall time."""
        from pipeline.bench.options import (
            OptionError,
            config_tasks,
            engine_list,
            graph_list,
            int_list,
            precision_list,
            process_counts,
        )
        from pipeline.bench.sweep import run
        from pipeline.run.gpu_sharing import GPU_SHARING

        try:
            tasks = config_tasks(config, task)
            workers = process_counts(allocation_workers, "--allocation-workers")
            if packs.strip() == "auto":
                if device != "cuda" or at_once.strip() != "1":
                    raise OptionError("auto plans the packs for the GPU's memory and runs as "
                                      "many at once as `sweep --pack auto`: give --device "
                                      "cuda and leave --at-once out", "--packs")
                # `run` checks the GPU, after starting MPS where it does: a process joins
                # MPS when it first initialises CUDA, so this one must not touch it before.
                sizes: list[int] | str = "auto"
            else:
                sizes = int_list(packs, "--packs")
            worlds = int_list(physics, "--physics")
            precisions = precision_list(precision, device)
            concurrent = int_list(at_once, "--at-once")
            engines = engine_list(backend)
            graph_modes = graph_list(graphs, device) if graphs else []
            if gpu_sharing not in GPU_SHARING:
                raise OptionError(f"{gpu_sharing!r} is not one of {', '.join(GPU_SHARING)}",
                                  "--gpu-sharing")
        except OptionError as e:
            raise typer.BadParameter(str(e), param_hint=e.option) from None
        try:
            run(config=config, tasks=tasks, packs=sizes, steps=steps,
                backend=",".join(engines), device=device, threads=threads, processes=processes,
                process_steps=process_steps, physics_worlds=worlds,
                json_out=json_out, out_json=out_json, allocation_workers=workers,
                precisions=precisions, fastest_precision=fastest_precision, at_once=concurrent,
                graphs=graph_modes, open_gate=open_gate, gpu_sharing=gpu_sharing)
        except OptionError as e:  # what only the GPU's own check can tell (before any work)
            raise typer.BadParameter(str(e), param_hint=e.option) from None
