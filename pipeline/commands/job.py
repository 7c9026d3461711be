"""`fleetpipe job`: run one job in this process (no Ray), for debugging and for scripts."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from tasks.base import TASKS
from workers.allocation import POLICIES
from workers.job_spec import OVERRIDE_SETTINGS
from workers.job_spec import SETTING_DEFAULTS as D
from workers.networks import NETWORK_NAMES


def at_least(low: int):
    """A typer callback refusing values below `low`, naming the value given."""

    def check(value: int) -> int:
        if value < low:
            raise typer.BadParameter(f"got {value}; must be >= {low}")
        return value

    return check


def register(app: typer.Typer, bench_app: typer.Typer, expert_app: typer.Typer) -> None:
    @app.command("job")
    def job(
        task: str = typer.Option(..., "--task", help=" | ".join(TASKS), show_default=False),
        network: str = typer.Option(..., "--network", help=" | ".join(NETWORK_NAMES),
                                    show_default=False),
        policy: str = typer.Option(..., "--policy", help=" | ".join(POLICIES),
                                   show_default=False),
        seed: int = typer.Option(0, "--seed", callback=at_least(0)),
        out: Path = typer.Option(..., "--out", help="Folder for timeseries.parquet and "
                                 "summary.json.", show_default=False),
        robots: int = typer.Option(D["n_robots"], "--robots", callback=at_least(1),
                                   help="N robots."),
        humans: int = typer.Option(D["n_humans"], "--humans", callback=at_least(0),
                                   help="H humans (at most N)."),
        steps: int = typer.Option(D["steps"], "--steps", callback=at_least(1),
                                  help="T fleet steps."),
        t_T: int = typer.Option(D["t_T"], "--t-T", callback=at_least(0),
                                help="Minimum intervention time (steps)."),
        t_R: int = typer.Option(D["t_R"], "--t-R", callback=at_least(0),
                                help="Hard-reset time (steps)."),
        t_B: int = typer.Option(D["t_B"], "--t-B", callback=at_least(0),
                                help="Failed-connection penalty (steps)."),
        device: str = typer.Option(D["device"], "--device", help="Learner device: cpu | cuda | auto."),
        backend: str = typer.Option(D["backend"], "--backend", help="Physics backend: cpu | gpu."),
        threads: int = typer.Option(1, "--threads", callback=at_least(1),
                                    help="torch and MuJoCo threads (1 lets jobs share a "
                                    "machine's cores)."),
        data_dir: Path | None = typer.Option(None, "--data-dir", help="Network CSV folder."),
        overrides: str = typer.Option("{}", "--overrides", help="JSON object with the sweep "
                                      "file's keys: " + ", ".join(OVERRIDE_SETTINGS) + ", "
                                      'e.g. \'{"policy_params": {"threshold": 0.2}}\'.'),
        signals: bool = typer.Option(False, "--signals", help="Also write DIR/signals.json "
                                     "and print the quantiles of the robots' u, r (and g) "
                                     "next to the job's thresholds."),
        signals_at: str = typer.Option("", "--signals-at", help="With --signals: also the "
                                       "shares at these values, e.g. 'risk=0.21,0.5;"
                                       "uncertainty=0.0003' (other configs' thresholds)."),
    ) -> None:
        """Run one (task, network, policy, seed) job and print its final metrics."""
        from workers.fleet import run_job

        def refuse(message: str) -> None:  # bad input: say so before any work, no traceback
            typer.echo(f"error: {message}", err=True)
            raise typer.Exit(2)

        try:
            given = json.loads(overrides)
        except json.JSONDecodeError as e:
            refuse(f"--overrides is not valid JSON: {e}")
        if not isinstance(given, dict):
            refuse(f"--overrides must be a JSON object, got {type(given).__name__}")
        extra = {}
        for key, value in given.items():
            if key not in OVERRIDE_SETTINGS:
                refuse(f"--overrides: unknown key {key!r}; valid keys (as in sweep files' "
                       f"defaults): {', '.join(OVERRIDE_SETTINGS)}")
            extra[key] = value
        from tasks.base import why_task_cannot_run

        try:  # the humans' policy (the expert) is needed from the first step
            why = why_task_cannot_run(task)
        except ValueError as e:
            refuse(f"--task: {e}")
        if why:
            refuse(f"--task: {why[0]}")
        at: dict[str, list[float]] = {}
        try:
            for part in filter(None, (p.strip() for p in signals_at.split(";"))):
                name, _, values = part.partition("=")
                at[name.strip()] = [float(v) for v in values.split(",") if v.strip()]
        except ValueError as e:
            refuse(f"--signals-at: expected 'signal=v1,v2;...': {e}")
        unknown = sorted(set(at) - {"uncertainty", "risk", "goal_risk"})
        if unknown:
            refuse(f"--signals-at: unknown signal(s) {unknown}; valid: uncertainty, risk, "
                   "goal_risk")
        spec = {
            "task": task, "network": network, "policy": policy, "seed": seed,
            "out_dir": str(out), "n_robots": robots, "n_humans": humans, "steps": steps,
            "t_T": t_T, "t_R": t_R, "t_B": t_B, "device": device, "backend": backend,
            "threads": threads,
            "data_dir": str(data_dir) if data_dir else None, "overrides": extra,
            "signals": signals, "signals_at": at or None,
        }
        from pipeline.config import job_id_of_spec
        from workers.job_spec import resolve_spec

        try:
            spec = resolve_spec(spec)  # checked once: run_job takes the resolved spec as is
            spec["job_id"] = job_id_of_spec(spec)  # the id a sweep gives this job
        except ValueError as e:
            refuse(str(e))
        summary = run_job(spec)
        typer.echo(json.dumps({"job_id": summary["job_id"], **summary["final"],
                               "wall_time_s": round(summary["wall_time_s"], 2)}, indent=2))
        if signals:
            from workers.signal_log import format_summary

            typer.echo(format_summary(json.loads((out / "signals.json").read_text())))
