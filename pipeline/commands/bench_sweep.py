"""`fleetpipe bench sweep`."""

from __future__ import annotations

from pathlib import Path

import typer


def _ints(text: str, option: str, low: int = 1) -> list[int]:
    """Comma-separated integers, each >= `low`."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not a comma-separated list of integers",
                                 param_hint=option) from None
    if any(v < low for v in values):
        raise typer.BadParameter(f"values must be >= {low}", param_hint=option)
    return values


def _counts(text: str, option: str) -> list[int]:
    """Comma-separated process counts: 0 (none) or at least 2 (one worker would only add
    its round trip)."""
    values = _ints(text, option, low=0)
    if not values or 1 in values:
        raise typer.BadParameter(f"{text!r}: give 0 or counts >= 2, comma-separated",
                                 param_hint=option)
    return list(dict.fromkeys(values))


def _tasks(config: str, text: str) -> list[str]:
    """The tasks of `--task` (a comma-separated list, or all), each one with jobs in the
    config; a clear error before any work otherwise."""
    from pipeline.config import ConfigError, expand, load_config

    try:
        in_config = list(dict.fromkeys(j.task for j in expand(load_config(config))))
    except ConfigError as e:
        raise typer.BadParameter(str(e), param_hint="--config") from None
    names = in_config if text.strip() == "all" else [t.strip() for t in text.split(",")
                                                      if t.strip()]
    wrong = [t for t in names if t not in in_config]
    if wrong or not names:
        raise typer.BadParameter(f"{', '.join(map(repr, wrong)) or 'no task'}: not a task with "
                                 f"jobs in {config!r}; valid: {', '.join(in_config)} or all",
                                 param_hint="--task")
    return list(dict.fromkeys(names))


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @bench_app.command("sweep")
    def bench_sweep(
        config: str = typer.Option("paper", "--config", help="Sweep config whose jobs are "
                                   "packed and projected."),
        task: str = typer.Option("ball_balance", "--task", help="The config's jobs of these "
                                 "tasks are packed, one task after another (comma-separated, "
                                 "or all: every task of the config)."),
        packs: str = typer.Option("1,8,32,64,128", "--packs", help="Pack sizes K to time."),
        steps: int = typer.Option(400, "--steps", min=2, help="Fleet steps per pack."),
        backend: str = typer.Option("cpu", "--backend", help="Physics of the packs: cpu "
                                    "(MuJoCo C on --threads) | gpu (MuJoCo Warp)."),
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
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
        out_json: Path | None = typer.Option(None, "--out", help="Also write the results "
                                             "to this JSON file (rewritten as they come)."),
    ) -> None:
        """Robot-steps/s of K jobs packed in one process (K = 1, 8, 32, ...) against
        independent job processes, time per part, and the config's projected wall time."""
        from pipeline.bench.sweep import run

        if backend not in ("cpu", "gpu"):
            raise typer.BadParameter(f"{backend!r} is not cpu or gpu", param_hint="--backend")
        tasks = _tasks(config, task)
        workers = _counts(allocation_workers, "--allocation-workers")
        run(config=config, tasks=tasks, packs=_ints(packs, "--packs"), steps=steps,
            backend=backend, device=device, threads=threads, processes=processes,
            process_steps=process_steps, physics_worlds=_ints(physics, "--physics"),
            json_out=json_out, out_json=out_json, allocation_workers=workers)
