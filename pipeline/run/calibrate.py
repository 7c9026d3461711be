"""Threshold calibration: set each policy's thresholds so that its mean human effort over
short runs matches a declared budget per task (`fleetpipe calibrate CONFIG`, or
`fleetpipe sweep CONFIG --calibrate`, which then runs the calibrated sweep).

Why: RoHE = 100 S / (1 + E) and a policy's effort E is set by its hand-chosen thresholds,
so rankings can follow the thresholds. Calibrated thresholds compare policies at one
effort level.

The declared budget B is human effort per T = 10,000 steps with H = 5 humans (the scale of
rules.md#human-effort), per task: `spec` (default) = the task's random budget in
configs/policies/<task>.yaml (rules.md#policy-random: allegro 3000, anymal 4000, humanoid
20000, ball_balance 50000); `paper` = the effort the paper's ASA implies in Table 1
(100 S / RoHE - 1); or numbers (`task=effort`). A run of T steps with H humans targets
B * (T / 10,000) * (H / 5).

The knob. One scalar x per (task, policy) moves the policy's thresholds, effort falling as
x rises (KNOBS): `scale` multiplies each listed threshold by 2**x (a threshold of 0 starts
from its floor; risk thresholds are capped at 1, the critic's range), `shift` adds x (FT's
z-score threshold). x = 0 is the sweep's own value (its overrides over configs/policies).
`random` needs no search: its `budget` is the effort itself (busy humans = budget / T), so
it is set to the target for the sweep's T and H (on unreachable links failed attempts add
effort on top).

The search. Round 0 runs x in {-X, 0, +X}; if the target lies outside the efforts of the
ends, the nearest end is kept and flagged (e.g. n-FD sends every free human whatever its
thresholds; it keeps the sweep's values). Otherwise bisection on x, one round per step, all (task, policy) pairs of a
round in one sweep, until the mean effort over the calibration seeds is within
`tolerance` of the target or `max_rounds` is reached; the evaluated x closest to the
target wins (ties: the one nearest the sweep's own value, x = 0). Calibration jobs are the sweep's own jobs on the calibration network with
`steps` shortened and the knob's thresholds set, run by `pipeline.run.sweep.run_sweep` into
one folder: a rerun finds every finished job there and replays the same search without
running anything again (resumable, cached).

Output: a sweep file `<config>_effort.yaml` beside the config that `extends` it with one
override per (task, policy), headed by the command, date, commit and a table of the
sweep's, the paper's and the calibrated values with the effort each reached; and
`calibration.json` in the calibration folder.
"""

from __future__ import annotations

import copy
import datetime as _dt
import json
import math
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from pipeline.config import POLICY_DIR, ConfigError, LoadedConfig, expand, load_config, parse_config
from tasks.paths import ARTIFACTS

REFERENCE_STEPS, REFERENCE_HUMANS = 10_000, 5  # the scale budgets are declared at
SCALE_RANGE, SHIFT_RANGE = 10.0, 6.0  # x in [-10, 10] (x 1/1024 .. x 1024); shift +-6


@dataclass(frozen=True)
class Knob:
    """How x moves a policy's thresholds: `mode` scale (value * 2**x) or shift (value + x);
    `params` (name, floor, cap): floor replaces a 0 before scaling, cap bounds the result."""

    mode: str
    params: tuple[tuple[str, float, float | None], ...]

    @property
    def span(self) -> float:
        return SCALE_RANGE if self.mode == "scale" else SHIFT_RANGE

    def values(self, base: dict[str, float], x: float) -> dict[str, float]:
        out = {}
        for name, floor, cap in self.params:
            b = float(base[name])
            v = max(b, floor) * 2.0 ** x if self.mode == "scale" else b + x
            out[name] = float(f"{(min(v, cap) if cap is not None else v):.6g}")
        return out


KNOBS: dict[str, Knob] = {
    "fd": Knob("scale", (("u_thresh", 1e-6, None), ("r_thresh", 1e-3, 1.0))),
    "n_fd": Knob("scale", (("u_thresh", 1e-6, None), ("r_thresh", 1e-3, 1.0))),
    "fe": Knob("scale", (("u_thresh", 1e-6, None),)),
    "ft": Knob("shift", (("thresh", 0.0, None),)),
    "n_asa": Knob("scale", (("u_thresh", 1e-6, None), ("r_thresh", 1e-3, 1.0),
                            ("threshold", 1e-4, None))),
    "asa": Knob("scale", (("u_thresh", 1e-6, None), ("r_thresh", 1e-3, 1.0),
                          ("threshold", 1e-4, None))),
}


@dataclass
class Search:
    """One (task, policy) bisection; efforts[x] = mean effort over the seeds at x."""

    task: str
    policy: str
    target: float
    base: dict[str, float]
    knob: Knob
    paper: dict[str, Any] = field(default_factory=dict)
    efforts: dict[float, float] = field(default_factory=dict)
    bracket: tuple[float, float] | None = None
    done: bool = False
    note: str = ""

    def error(self, x: float) -> float:
        return abs(self.efforts[x] - self.target) / max(self.target, 1.0)

    @property
    def best(self) -> float:
        return min(self.efforts, key=lambda x: (self.error(x), abs(x)))


def search(searches: list[Search], evaluate: Callable[[list[tuple[Search, float]]], None],
           tolerance: float = 0.1, max_rounds: int = 8) -> list[Search]:
    """Run the bisections in lockstep. `evaluate(pairs)` fills `s.efforts[x]` for each
    (search, x) it is given (one round: one batch of runs)."""
    evaluate([(s, x) for s in searches for x in (-s.knob.span, 0.0, s.knob.span)])
    for s in searches:
        lo, hi = -s.knob.span, s.knob.span
        if s.error(s.best) <= tolerance:
            s.done = True
        elif s.target >= s.efforts[lo]:
            s.done, s.note = True, (f"budget above the most effort reached ({s.efforts[lo]:.0f} "
                                    f"at the lowest thresholds)")
        elif s.target <= s.efforts[hi]:
            s.done, s.note = True, (f"budget below the least effort reached "
                                    f"({s.efforts[hi]:.0f} at the highest thresholds)")
        else:
            s.bracket = (0.0, hi) if s.efforts[0.0] > s.target else (lo, 0.0)
    for _ in range(max_rounds):
        active = [s for s in searches if not s.done]
        if not active:
            break
        mids = [(s, round((s.bracket[0] + s.bracket[1]) / 2.0, 6)) for s in active]
        evaluate(mids)
        for s, mid in mids:
            a, b = s.bracket
            s.bracket = (mid, b) if s.efforts[mid] > s.target else (a, mid)
            if s.error(mid) <= tolerance:
                s.done = True
    for s in searches:
        if not s.done:
            s.note = f"not within {100 * tolerance:.0f}% after {max_rounds} rounds"
    return searches


# --- budgets ---------------------------------------------------------------------------------

def declared_budgets(kind: str, tasks: list[str]) -> dict[str, float]:
    """Effort per 10,000 steps with 5 humans for each task: 'spec', 'paper' or
    'task=effort,...' (module docstring)."""
    from workers.allocation import load_task_hyperparams

    if kind == "spec":
        return {t: float(load_task_hyperparams(t, POLICY_DIR)["random"]["budget"]) for t in tasks}
    if kind == "paper":
        from pipeline.read.results import reference_tables

        t1 = reference_tables()[0].set_index(["policy", "task"])
        out = {}
        for t in tasks:
            row = t1.loc[("asa", t)]
            out[t] = float(100.0 * row["cumulative_success_mean"] / row["rohe_mean"] - 1.0)
        return out
    out = {}
    for item in kind.split(","):
        task, sep, value = item.partition("=")
        try:
            out[task.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or out.get(task.strip(), -1) < 0:
            raise ConfigError(f"--budget: {item!r} is not 'task=effort' (effort >= 0); use "
                              f"'spec', 'paper' or e.g. 'ball_balance=20000,anymal=4000'")
    missing = [t for t in tasks if t not in out]
    if missing:
        raise ConfigError(f"--budget: no budget for task(s) {', '.join(missing)} of the sweep")
    return out


def target_effort(budget: float, steps: int, n_humans: int) -> float:
    """A budget declared per 10,000 steps and 5 humans, scaled to a run's steps and humans."""
    return budget * steps / REFERENCE_STEPS * n_humans / REFERENCE_HUMANS


# --- runs ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Settings:
    """What the calibration runs are: `steps` per run, `seeds`, the `network`, the
    `budget` kind, `tolerance` (relative effort error) and `max_rounds` of bisection."""

    steps: int = 500
    seeds: tuple[int, ...] = (0,)
    network: str = "always"
    budget: str = "spec"
    tolerance: float = 0.1
    max_rounds: int = 8
    policies: tuple[str, ...] | None = None  # None: every policy of the grid


def _base_params(loaded: LoadedConfig, task: str, policy: str, network: str) -> dict[str, Any]:
    """The policy's hyperparameters in the sweep for (task, policy) on `network`: the
    per-task file's section with the sweep's `policy_params` on top, and the job settings."""
    from workers.allocation import load_task_hyperparams

    jobs = [j for j in expand(loaded) if j.task == task and j.policy == policy and not j.stages]
    if not jobs:
        jobs = [j for j in expand(loaded) if j.task == task and j.policy == policy]
    job = next((j for j in jobs if j.network == network), jobs[0])
    table = load_task_hyperparams(task, POLICY_DIR).get(policy, {})
    return {"params": {**table, **job.settings["policy_params"]}, "paper": dict(table),
            "settings": job.settings}


def _round_configs(loaded: LoadedConfig, settings: Settings,
                   pairs: list[tuple[Search, float]]) -> list[tuple[LoadedConfig, list]]:
    """The sweeps that run `pairs`: the sweep's config on the calibration network and
    seeds, `steps` shortened, no stages, one override per (task, policy) setting its x.
    A sweep holds at most one x per (task, policy) and one task (its grid is a product),
    so a round is as few sweeps as its pairs allow. Returns [(config, its pairs)]."""
    raw = copy.deepcopy(loaded.raw)
    raw.pop("stages", None)
    raw["name"] = f"{loaded.name}_calibration"
    raw["skip_ft_without_goals"] = True
    raw["overrides"] = [*raw.get("overrides", []), {"set": {"steps": settings.steps}}]
    groups: list[list[tuple[Search, float]]] = []
    for pair in pairs:
        for group in groups:
            if group[0][0].task == pair[0].task and all(s is not pair[0] for s, _ in group):
                group.append(pair)
                break
        else:
            groups.append([pair])
    out = []
    for group in groups:
        cfg = copy.deepcopy(raw)
        cfg["grid"] = {"tasks": [group[0][0].task], "networks": [settings.network],
                       "policies": [s.policy for s, _ in group], "seeds": list(settings.seeds)}
        cfg["overrides"] += [{"match": {"task": s.task, "policy": s.policy},
                              "set": {"policy_params": s.knob.values(s.base, x)}}
                             for s, x in group]
        out.append((parse_config(cfg, source=f"calibration of {loaded.name}",
                                 name=raw["name"]), group))
    return out


def run_calibration(config: str | Path, settings: Settings = Settings(), *,
                    out: str | Path | None = None, write_to: str | Path | None = None,
                    job_fn: str | None = None, console: Any = None,
                    command: str = "") -> dict[str, Any]:
    """Calibrate every (task, policy) of the sweep (module docstring); writes the
    calibrated sweep file and calibration.json and returns {results, path, folder}."""
    from rich.console import Console

    from pipeline.run.manifest import read_jobs
    from pipeline.run.ray_cluster import connect_ray
    from pipeline.run.sweep import run_sweep

    console = console or Console(stderr=True)

    def warn(message: str) -> None:
        console.print(f"[yellow]warning:[/] {message}", highlight=False)

    loaded = load_config(config)
    folder = Path(out) if out is not None else ARTIFACTS / "calibration" / loaded.name
    g = loaded.config.grid
    budgets = declared_budgets(settings.budget, list(g.tasks))
    searches, fixed = [], []
    for task in g.tasks:
        for policy in g.policies:
            if settings.policies is not None and policy not in settings.policies:
                continue
            if not any(j.task == task and j.policy == policy for j in expand(loaded)):
                continue  # e.g. ft on a task without goals, skipped by the sweep
            base = _base_params(loaded, task, policy, settings.network)
            humans = int(base["settings"]["n_humans"])
            if policy == "random":
                steps = int(base["settings"]["steps"])
                fixed.append({"task": task, "policy": policy, "paper": base["paper"],
                              "sweep": {"budget": base["params"]["budget"]},
                              "calibrated": {"budget": round(target_effort(
                                  budgets[task], steps, humans), 3)},
                              "target": target_effort(budgets[task], steps, humans),
                              "effort": None, "note": "set from the budget (no search)"})
                continue
            knob = KNOBS[policy]
            warmup = base["params"].get("t_W")
            if warmup is not None and warmup >= settings.steps:
                warn(f"{task}/{policy}: warm-up t_W {warmup} >= {settings.steps} calibration "
                     "steps: the runs measure the warm-up's effort only")
            searches.append(Search(
                task, policy, target_effort(budgets[task], settings.steps, humans),
                {n: base["params"][n] for n, _, _ in knob.params}, knob,
                paper={n: base["paper"].get(n) for n, _, _ in knob.params}))
    started_ray = False

    def evaluate(pairs: list[tuple[Search, float]]) -> None:
        nonlocal started_ray
        todo = [(s, x) for s, x in pairs if x not in s.efforts]
        if not todo:
            return
        if not started_ray:
            started_ray = connect_ray(None)
        for cfg, group in _round_configs(loaded, settings, todo):
            report = run_sweep(cfg, out=folder, tracking=False, aggregate=False,
                               job_fn=job_fn, console=console, live=False)
            if report.failed:
                raise RuntimeError(f"calibration job(s) failed in {folder}: "
                                   + "; ".join(sorted(report.failed)))
            records = {r.job_id: r for r in read_jobs(folder)}
            for s, x in group:
                efforts = []
                for job in expand(cfg):
                    if job.policy == s.policy:
                        record = records[job.job_id]
                        if record.state != "done":
                            raise RuntimeError(f"calibration job {job.job_id} is "
                                               f"{record.state} in {folder}")
                        efforts.append(float(record.summary["final"]["cumulative_human_effort"]))
                s.efforts[x] = sum(efforts) / len(efforts)

    try:
        search(searches, evaluate, settings.tolerance, settings.max_rounds)
    finally:
        if started_ray:
            import ray

            ray.shutdown()
    results = fixed + [{
        "task": s.task, "policy": s.policy, "paper": s.paper, "sweep": s.base,
        "calibrated": s.knob.values(s.base, s.best), "x": s.best, "target": s.target,
        "effort": s.efforts[s.best], "relative_error": s.error(s.best),
        "within_tolerance": s.error(s.best) <= settings.tolerance, "note": s.note,
        "evaluated": {str(x): e for x, e in sorted(s.efforts.items())}} for s in searches]
    results.sort(key=lambda r: (list(g.tasks).index(r["task"]), list(g.policies).index(r["policy"])))
    path = Path(write_to) if write_to is not None else _default_output(loaded)
    info = {"config": loaded.name, "command": command, "date": _dt.date.today().isoformat(),
            "commit": _commit(), "settings": {**settings.__dict__, "seeds": list(settings.seeds)},
            "budgets": budgets, "results": results}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "calibration.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    path.write_text(calibrated_yaml(loaded, info))
    return {"results": results, "path": path, "folder": folder}


def _default_output(loaded: LoadedConfig) -> Path:
    if loaded.path is None:
        raise ConfigError("a calibrated config needs an output path (write_to)")
    return loaded.path.with_name(f"{loaded.path.stem}_effort.yaml")


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def calibrated_yaml(loaded: LoadedConfig, info: dict[str, Any]) -> str:
    """The calibrated sweep file: comments (command, date, commit, the table), then
    `extends` the calibrated config with one override per (task, policy)."""
    s = info["settings"]
    lines = [f"# {loaded.name} with thresholds calibrated to a declared human-effort budget "
             "(pipeline/run/calibrate.py).",
             f"# Generated {info['date']} at commit {info['commit']} by: {info['command']}",
             f"# Budget '{s['budget']}' per 10,000 steps and 5 humans: " + ", ".join(
                 f"{t} {b:,.0f}" for t, b in info["budgets"].items()) + ".",
             f"# Calibration runs: {s['steps']} steps, seeds {s['seeds']}, network "
             f"{s['network']}, tolerance {100 * s['tolerance']:.0f}%, at most "
             f"{s['max_rounds']} bisection rounds.",
             "# task / policy: parameter paper -> sweep -> calibrated; effort reached / target",
             ]
    for r in info["results"]:
        params = "; ".join(f"{k} {_fmt(r['paper'].get(k))} -> {_fmt(r['sweep'].get(k))} -> "
                           f"{_fmt(v)}" for k, v in r["calibrated"].items())
        reached = ("" if r["effort"] is None else
                   f"; effort {r['effort']:,.0f} / {r['target']:,.0f}")
        note = f" ({r['note']})" if r["note"] else ""
        lines.append(f"#   {r['task']} / {r['policy']}: {params}{reached}{note}")
    stem = loaded.path.stem if loaded.path is not None else loaded.name
    body = {"extends": stem, "name": f"{loaded.name}_effort",
            "description": f"{loaded.name}, thresholds calibrated to the '{s['budget']}' "
                           "effort budget",
            "overrides": [{"match": {"task": r["task"], "policy": r["policy"]},
                           "set": {"policy_params": r["calibrated"]}} for r in info["results"]]}
    return "\n".join(lines) + "\n" + yaml.safe_dump(body, sort_keys=False, width=100)


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and math.isfinite(value):
        return f"{value:.6g}"
    return str(value)


def calibrate_command(config: str, *, steps: int = 500, seeds: str = "0",
                      network: str = "always", budget: str = "spec", tolerance: float = 0.1,
                      max_rounds: int = 8, policies: str | None = None,
                      out: Path | None = None,
                      write_to: Path | None = None, job_fn: str | None = None,
                      command: str = "") -> Path:
    """The `fleetpipe calibrate` command body: validate, calibrate, print the table;
    returns the calibrated sweep file. Bad input exits with code 2 and one line."""
    import typer
    from rich.console import Console

    from workers.networks import OPTIONS as NETWORKS

    err = Console(stderr=True)
    try:
        try:
            seed_list = tuple(int(s) for s in seeds.split(",") if s.strip())
        except ValueError:
            raise ConfigError(f"--seeds: {seeds!r} is not a comma-separated list of "
                              "integers") from None
        if not seed_list or min(seed_list) < 0:
            raise ConfigError(f"--seeds: {seeds!r}: give at least one seed >= 0")
        if network not in NETWORKS:
            raise ConfigError(f"--network: {network!r} is not one of {', '.join(NETWORKS)}")
        grid = load_config(config).config.grid
        chosen = None
        if policies is not None:
            chosen = tuple(p.strip() for p in policies.split(",") if p.strip())
            unknown = [p for p in chosen if p not in grid.policies]
            if unknown or not chosen:
                raise ConfigError(f"--policies: {', '.join(unknown) or repr(policies)} not in "
                                  f"the sweep's policies ({', '.join(grid.policies)})")
        settings = Settings(steps=steps, seeds=seed_list, network=network, budget=budget,
                            tolerance=tolerance, max_rounds=max_rounds, policies=chosen)
        declared_budgets(budget, list(grid.tasks))  # checks
        info = run_calibration(config, settings, out=out, write_to=write_to, job_fn=job_fn,
                               console=err, command=command)
    except ConfigError as e:
        err.print(f"[red]error:[/] {e}", highlight=False, soft_wrap=True)
        raise typer.Exit(2) from None
    for r in info["results"]:
        values = ", ".join(f"{k} {_fmt(r['sweep'].get(k))} -> {_fmt(v)}"
                           for k, v in r["calibrated"].items())
        reached = "" if r["effort"] is None else (f"  effort {r['effort']:,.0f} "
                                                  f"(target {r['target']:,.0f})")
        typer.echo(f"{r['task']} / {r['policy']}: {values}{reached}"
                   + (f"  [{r['note']}]" if r["note"] else ""))
    typer.echo(f"wrote {info['path']} (runs in {info['folder']}); run it with "
               f"fleetpipe sweep {info['path']}")
    return info["path"]
