"""Threshold calibration: set each policy's thresholds so that its mean human effort over
short runs matches a declared budget per task (`fleetpipe calibrate CONFIG`, or
`fleetpipe sweep CONFIG --calibrate`, which then runs the calibrated sweep).

Why: RoHE = 100 S / (1 + E) and a policy's effort E is set by its hand-chosen thresholds,
so rankings can follow the thresholds. Calibrated thresholds compare policies at one
effort level.

The declared budget B is human effort per T = 10,000 steps with H = 5 humans (the scale of
rules.md#human-effort). `table3` (default): per task and policy, the effort the paper's
Table 3 implies on the calibration network, E = 100 S / RoHE - 1 (`table3_budgets`; a cell
above H x T = 50,000, what five humans can give, is capped there, and a cell whose
RoHE is too small for its two printed decimals to fix E within 15% is flagged; both are
noted in the output). Per task, the same for every policy: `spec` = the task's random
budget in configs/policies/<task>.yaml (rules.md#policy-random: allegro 3000, anymal
4000, humanoid 20000, ball_balance 50000); `paper` = the effort the paper's ASA implies
in Table 1; or numbers (`task=effort`). A run of T steps with H humans targets
B * (T / 10,000) * (H / 5).

The runs' length. By default each task's runs last its longest warm-up t_W (over the
grid's policies) + 1,000 steps: a shorter run measures the warm-up's effort only, which
is not what the rest of a 10,000-step job spends.

The knob. One scalar x per (task, policy) moves the policy's thresholds (random: its
budget, as 2**-x), effort falling as x rises (KNOBS): `scale` multiplies each listed threshold by 2**x (a threshold of 0 starts
from its floor; risk thresholds are capped at 1, the critic's range), `shift` adds x (FT's
z-score threshold). x = 0 is the sweep's own value (its overrides over configs/policies).
`random` is searched like the others, on its `budget` (busy humans = budget / T): its
effort follows the budget only roughly (a human given to a robot that is resetting, and
failed attempts on unreachable links, change it).

The search. Round 0 runs x in {-X, 0, +X}. Effort need not fall as x rises: on humanoid,
FE's effort rises with its threshold, because robots left alone fall, and each hard reset
holds a human for t_R steps. So the search keeps whichever neighbouring pair of evaluated
x's brackets the target (their efforts on either side of it), the pair nearest x = 0 when
several do, and flags a search whose efforts are not monotone in x. If no pair brackets it,
the target lies outside every effort reached, and the x nearest to it is kept and flagged
(e.g. n-FD sends every free human whatever its thresholds; it keeps the sweep's values).
Otherwise bisection on x, one round per step, all (task, policy) pairs of a round in one
sweep, keeping the half whose ends still bracket the target, until the mean effort over
the calibration seeds is within `tolerance` of the target or `max_rounds` is reached.
`points` P > 1 spreads P x's a round inside the bracket (and max(3, P), odd, over
[-X, X] in round 0), keeping the sub-bracket that straddles the target: the bracket
shrinks (P + 1)-fold a round: fewer rounds of 6 P jobs per task (each one pack on a GPU)
where bisection takes up to eight of 6 (tests/test_calibrate.py: P = 5 takes 5 rounds to
0.2% on a smooth curve, bisection 11). The
evaluated x closest to the target wins (ties: the one nearest the sweep's own value,
x = 0). Where effort is not monotone, more than one x may reach the target; the search
finds one of them, and the header's evaluated efforts show the rest of the curve.
Calibration jobs are the sweep's own jobs on the calibration network with `steps` shortened
and the knob's thresholds set, run by `pipeline.run.sweep.run_sweep` into one folder: a
rerun finds every finished job there and replays the same search without running anything
again (resumable, cached).

Output: a sweep file `<config>_effort.yaml` beside the config that `extends` it with one
override per (task, policy) whose values moved, headed by the command, date, commit and a
table of the sweep's, the paper's and the calibrated values with the effort and cumulative
success each reached (matching an effort can cost a policy its successes: the header shows
it); and `calibration.json` in the calibration folder, with every evaluated point.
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
from pipeline.read.paper_effort import REFERENCE_HUMANS, REFERENCE_STEPS  # budgets are per these
from tasks.paths import ARTIFACTS

SCALE_RANGE, SHIFT_RANGE = 10.0, 6.0  # x in [-10, 10] (x 1/1024 .. x 1024); shift +-6


class CalibrationInterrupted(RuntimeError):
    """A calibration stopped by SIGTERM or Ctrl-C between or during its runs; the finished
    runs stay in the folder and a rerun of the same command resumes from them."""


@dataclass(frozen=True)
class Knob:
    """How x moves a policy's thresholds: `mode` scale (value * 2**x) or shift (value + x);
    `params` (name, floor, cap): floor replaces a 0 before scaling, cap bounds the result."""

    mode: str
    params: tuple[tuple[str, float, float | None], ...]
    inverse: bool = False  # the parameters rise as x falls (a budget: effort rises with it)

    @property
    def span(self) -> float:
        return SCALE_RANGE if self.mode == "scale" else SHIFT_RANGE

    def values(self, base: dict[str, float], x: float) -> dict[str, float]:
        out = {}
        for name, floor, cap in self.params:
            b = float(base[name])
            power = -x if self.inverse else x
            v = max(b, floor) * 2.0 ** power if self.mode == "scale" else b + power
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
    "random": Knob("scale", (("budget", 1.0, None),), inverse=True),
}
WARMUP_MARGIN = 1_000  # calibration runs last t_W + this many steps (module docstring)


@dataclass
class Search:
    """One (task, policy) bisection; efforts[x] = mean effort over the seeds at x
    (successes[x]: their mean cumulative success, reported, not searched on)."""

    task: str
    policy: str
    target: float
    base: dict[str, float]
    knob: Knob
    paper: dict[str, Any] = field(default_factory=dict)
    efforts: dict[float, float] = field(default_factory=dict)
    successes: dict[float, float] = field(default_factory=dict)
    bracket: tuple[float, float] | None = None
    done: bool = False
    note: str = ""
    budget_note: str = ""  # where the target came from, when it needs saying
    to_job: float = 1.0  # random's budget: calibration runs' value -> the job's (x T / steps)

    def error(self, x: float) -> float:
        return abs(self.efforts[x] - self.target) / max(self.target, 1.0)

    @property
    def best(self) -> float:
        return min(self.efforts, key=lambda x: (self.error(x), abs(x)))


def _bracket(s: Search, lo: float = -math.inf, hi: float = math.inf
             ) -> tuple[float, float] | None:
    """The neighbouring pair of evaluated x's in [lo, hi] whose efforts lie on either side of
    the target, the one nearest x = 0 when several do; None when no pair does."""
    xs = [x for x in sorted(s.efforts) if lo <= x <= hi]
    above = [s.efforts[x] >= s.target for x in xs]
    pairs = [(xs[i], xs[i + 1]) for i in range(len(xs) - 1) if above[i] != above[i + 1]]
    return min(pairs, key=lambda ab: min(abs(ab[0]), abs(ab[1]))) if pairs else None


def search(searches: list[Search], evaluate: Callable[[list[tuple[Search, float]]], None],
           tolerance: float = 0.1, max_rounds: int = 8, points: int = 1) -> list[Search]:
    """Run the searches in lockstep. `evaluate(pairs)` fills `s.efforts[x]` for each
    (search, x) it is given (one round: one batch of runs). Effort may rise or fall with x
    (module docstring): a bracket is any pair of x's whose efforts lie on either side of
    the target. `points` x's per search and round: round 0 spreads max(3, points) (odd, so
    that x = 0 is one) over [-span, span], each later round `points` evenly inside the
    bracket, which shrinks (points + 1)-fold (1: bisection). More points per round make
    fewer, larger rounds: what a GPU running a round's jobs in one pack wants."""
    if points < 1:
        raise ValueError(f"points must be >= 1, got {points}")
    first = max(3, points + (points % 2 == 0))
    evaluate([(s, round(-s.knob.span + 2.0 * s.knob.span * i / (first - 1), 6))
              for s in searches for i in range(first)])
    for s in searches:
        bracket = _bracket(s)
        if s.error(s.best) <= tolerance:
            s.done = True
        elif bracket is None:
            most, least = max(s.efforts.values()), min(s.efforts.values())
            s.done = True
            s.note = _join(s.note, (
                f"budget above the most effort reached ({most:.0f} at x = "
                f"{max(s.efforts, key=s.efforts.get):g})" if s.target > most else
                f"budget below the least effort reached ({least:.0f} at x = "
                f"{min(s.efforts, key=s.efforts.get):g})"))
        else:
            s.bracket = bracket
    for _ in range(max_rounds):
        active = [s for s in searches if not s.done]
        if not active:
            break
        # (P = 1: the midpoint as bisection always computed it, so that the x's, and the
        # job ids of an earlier calibration folder, stay the same to the last bit.)
        inside = [(s, round((s.bracket[0] + s.bracket[1]) / 2.0 if points == 1 else
                            s.bracket[0] + (s.bracket[1] - s.bracket[0]) * i / (points + 1), 6))
                  for s in active for i in range(1, points + 1)]
        evaluate(inside)
        for s in active:
            a, b = s.bracket
            s.bracket = _bracket(s, a, b) or s.bracket  # a and b straddle: one pair does
            if any(s.error(x) <= tolerance for x in s.efforts if a <= x <= b):
                s.done = True
    for s in searches:
        if not s.done:
            s.note = _join(s.note, f"not within {100 * tolerance:.0f}% after {max_rounds} "
                                   "rounds")
        xs = sorted(s.efforts)
        if not _monotone([s.efforts[x] for x in xs]):
            s.note = _join("effort not monotone in the thresholds: " + ", ".join(
                f"{s.efforts[x]:,.0f} at x = {x:g}" for x in xs), s.note)
    return searches


def _monotone(values: list[float]) -> bool:
    steps = [b - a for a, b in zip(values[:-1], values[1:], strict=True)]
    return all(d <= 0 for d in steps) or all(d >= 0 for d in steps)


def _join(*notes: str) -> str:
    return "; ".join(n for n in notes if n)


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


def table3_budgets(network: str, tasks: list[str], policies: list[str]
                   ) -> dict[tuple[str, str], tuple[float, str]]:
    """{(task, policy): (effort per 10,000 steps and 5 humans, note)} from the paper's
    Table 3 on `network`: E = 100 S / RoHE - 1 (`pipeline.read.paper_effort`, which notes a
    cell capped at H x T and one whose printed RoHE leaves E uncertain), and for a missing
    cell the task's mean over its other policies, noted."""
    from pipeline.read.paper_effort import implied_efforts

    cells = implied_efforts()
    if network not in set(cells["network"]):
        raise ConfigError(f"--budget table3: the paper's Table 3 has no network {network!r} "
                          f"(it has {', '.join(dict.fromkeys(cells['network']))})")
    cells = cells[cells["network"] == network].set_index(["task", "policy"])
    out: dict[tuple[str, str], tuple[float, str]] = {}
    for task in tasks:
        found = {p: (float(cells.loc[(task, p), "effort"]), str(cells.loc[(task, p), "note"]))
                 for p in policies if (task, p) in cells.index}
        if not found:
            raise ConfigError(f"--budget table3: the paper's Table 3 has no usable cell for "
                              f"task {task!r} on {network!r}")
        mean = sum(e for e, _ in found.values()) / len(found)
        for policy in policies:
            out[(task, policy)] = found.get(policy, (
                mean, f"no Table 3 cell on {network}: the task's mean over its other policies"))
    return out


def policy_budgets(kind: str, tasks: list[str], policies: list[str], network: str
                   ) -> dict[tuple[str, str], tuple[float, str]]:
    """{(task, policy): (budget per 10,000 steps and 5 humans, note)} for the budget kind
    (`table3`, or a per-task kind of `declared_budgets`, the same for every policy)."""
    if kind == "table3":
        return table3_budgets(network, tasks, policies)
    per_task = declared_budgets(kind, tasks)
    return {(t, p): (per_task[t], "") for t in tasks for p in policies}


def calibration_steps(loaded: LoadedConfig, task: str, network: str) -> int:
    """A task's calibration run length: its longest t_W over the grid's policies +
    `WARMUP_MARGIN` (at least `WARMUP_MARGIN`)."""
    warmups = [_base_params(loaded, task, policy, network)["params"].get("t_W")
               for policy in loaded.config.grid.policies
               if any(j.task == task and j.policy == policy for j in expand(loaded))]
    return int(max([w for w in warmups if w is not None] or [0])) + WARMUP_MARGIN


def target_effort(budget: float, steps: int, n_humans: int) -> float:
    """A budget declared per 10,000 steps and 5 humans, scaled to a run's steps and humans."""
    return budget * steps / REFERENCE_STEPS * n_humans / REFERENCE_HUMANS


# --- runs ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Settings:
    """What the calibration runs are: `steps` per run (None: per task, its longest t_W +
    `WARMUP_MARGIN`), `seeds`, the `network`, the `budget` kind, `tolerance` (relative
    effort error), `max_rounds` of the search and its `points` per round."""

    steps: int | None = None  # None: each task's longest t_W + WARMUP_MARGIN
    seeds: tuple[int, ...] = (0,)
    network: str = "always"
    budget: str = "table3"
    tolerance: float = 0.1
    max_rounds: int = 8
    points: int = 1  # x's per search and round (1: bisection)
    policies: tuple[str, ...] | None = None  # None: every policy of the grid
    tasks: tuple[str, ...] | None = None  # None: every task of the grid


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


def _round_configs(loaded: LoadedConfig, settings: Settings, steps: dict[str, int],
                   pairs: list[tuple[Search, float]]) -> list[tuple[LoadedConfig, list]]:
    """The sweeps that run `pairs`: the sweep's config on the calibration network and
    seeds, each task's runs `steps[task]` long, no stages, one override per (task, policy)
    setting its x.
    A sweep holds at most one x per (task, policy) and one task (its grid is a product),
    so a round is as few sweeps as its pairs allow. Returns [(config, its pairs)]."""
    raw = copy.deepcopy(loaded.raw)
    raw.pop("stages", None)
    raw["name"] = f"{loaded.name}_calibration"
    raw["skip_ft_without_goals"] = True
    raw["overrides"] = list(raw.get("overrides", []))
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
        cfg["overrides"] += [{"set": {"steps": steps[group[0][0].task]}}]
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
    budgets = policy_budgets(settings.budget, list(g.tasks), list(g.policies),
                             settings.network)
    steps = {task: settings.steps or calibration_steps(loaded, task, settings.network)
             for task in g.tasks}
    searches = []
    for task in g.tasks:
        for policy in g.policies:
            if settings.policies is not None and policy not in settings.policies:
                continue
            if settings.tasks is not None and task not in settings.tasks:
                continue
            if not any(j.task == task and j.policy == policy for j in expand(loaded)):
                continue  # e.g. ft on a task without goals, skipped by the sweep
            base = _base_params(loaded, task, policy, settings.network)
            humans = int(base["settings"]["n_humans"])
            knob = KNOBS[policy]
            warmup = base["params"].get("t_W")
            if warmup is not None and warmup >= steps[task]:
                warn(f"{task}/{policy}: warm-up t_W {warmup} >= {steps[task]} calibration "
                     "steps: the runs measure the warm-up's effort only")
            budget, budget_note = budgets[(task, policy)]
            to_job = 1.0
            if policy == "random":  # its budget is an effort over the run's T: scaled to it
                to_job = int(base["settings"]["steps"]) / steps[task]
                base["params"] = {**base["params"],
                                  "budget": base["params"]["budget"] / to_job}
            searches.append(Search(
                task, policy, target_effort(budget, steps[task], humans),
                {n: base["params"][n] for n, _, _ in knob.params}, knob,
                paper={n: base["paper"].get(n) for n, _, _ in knob.params},
                budget_note=budget_note, to_job=to_job))
    started_ray = False

    def evaluate(pairs: list[tuple[Search, float]]) -> None:
        nonlocal started_ray
        todo = [(s, x) for s, x in pairs if x not in s.efforts]
        if not todo:
            return
        if not started_ray:
            started_ray = connect_ray(None)
        for cfg, group in _round_configs(loaded, settings, steps, todo):
            report = run_sweep(cfg, out=folder, tracking=False, aggregate=False,
                               job_fn=job_fn, console=console, live=False)
            if report.interrupted:
                kept = sum(r.state == "done" for r in read_jobs(folder))
                raise CalibrationInterrupted(f"calibration interrupted; its {kept} finished "
                                             f"runs are kept in {folder}: the same command "
                                             "resumes it")
            if report.failed:
                raise RuntimeError(f"calibration job(s) failed in {folder}: "
                                   + "; ".join(sorted(report.failed)))
            records = {r.job_id: r for r in read_jobs(folder)}
            for s, x in group:
                efforts, successes = [], []
                for job in expand(cfg):
                    if job.policy == s.policy:
                        record = records[job.job_id]
                        if record.state != "done":
                            raise RuntimeError(f"calibration job {job.job_id} is "
                                               f"{record.state} in {folder}")
                        final = record.summary["final"]
                        efforts.append(float(final["cumulative_human_effort"]))
                        successes.append(float(final["cumulative_success"]))
                s.efforts[x] = sum(efforts) / len(efforts)
                s.successes[x] = sum(successes) / len(successes)

    try:
        search(searches, evaluate, settings.tolerance, settings.max_rounds, settings.points)
    finally:
        if started_ray:
            import ray

            ray.shutdown()
    results = [{
        "task": s.task, "policy": s.policy, "paper": s.paper,
        "sweep": _to_job(s, s.base), "calibrated": _to_job(s, s.knob.values(s.base, s.best)),
        "x": s.best, "steps": steps[s.task], "target": s.target,
        "target_per_10000_steps": budgets[(s.task, s.policy)][0],
        "effort": s.efforts[s.best], "relative_error": s.error(s.best),
        "within_tolerance": s.error(s.best) <= settings.tolerance,
        "note": "; ".join(n for n in (s.budget_note, s.note) if n),
        "success": s.successes.get(s.best),
        "evaluated": {str(x): e for x, e in sorted(s.efforts.items())},
        "evaluated_success": {str(x): v for x, v in sorted(s.successes.items())}}
        for s in searches]
    results.sort(key=lambda r: (list(g.tasks).index(r["task"]), list(g.policies).index(r["policy"])))
    path = Path(write_to) if write_to is not None else _default_output(loaded)
    info = {"config": loaded.name, "command": command, "date": _dt.date.today().isoformat(),
            "commit": _commit(), "settings": {**settings.__dict__, "seeds": list(settings.seeds)},
            "budgets": {f"{s.task}/{s.policy}": budgets[(s.task, s.policy)][0]
                        for s in searches},
            "steps_by_task": {t: n for t, n in steps.items()
                              if any(s.task == t for s in searches)}, "results": results}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "calibration.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    path.write_text(calibrated_yaml(loaded, info, name=path.stem))
    return {"results": results, "path": path, "folder": folder}


def _to_job(s: Search, values: dict[str, float]) -> dict[str, float]:
    """A search's parameter values as the sweep's jobs take them (random's budget back to
    the job's T)."""
    if s.to_job == 1.0:
        return dict(values)
    return {k: float(f"{v * s.to_job:.6g}") if k == "budget" else v for k, v in values.items()}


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


def calibrated_yaml(loaded: LoadedConfig, info: dict[str, Any], name: str | None = None) -> str:
    """The calibrated sweep file: comments (command, date, commit, the table), then
    `extends` the calibrated config with one override per (task, policy) whose values
    moved. `name`: the sweep's name (its file's stem; default `<config>_effort`)."""
    s = info["settings"]
    lines = [f"# {loaded.name} with thresholds calibrated to a declared human-effort budget "
             "(pipeline/run/calibrate.py).",
             f"# Generated {info['date']} at commit {info['commit']} by: {info['command']}",
             f"# Budget '{s['budget']}' (effort per 10,000 steps and 5 humans"
             + (f", the paper's Table 3 on {s['network']}: 100 S / RoHE - 1" if s["budget"]
                == "table3" else "") + "): " + ", ".join(
                 f"{k} {b:,.0f}" for k, b in info["budgets"].items()) + ".",
             f"# Calibration runs: steps per task {info['steps_by_task']} (longest t_W + "
             f"{WARMUP_MARGIN} unless set), seeds {s['seeds']}, network {s['network']}, "
             f"tolerance {100 * s['tolerance']:.0f}%, at most {s['max_rounds']} rounds after "
             "the first" + (" (bisection)." if s.get("points", 1) == 1 else
                            f", {s['points']} thresholds a round."),
             "# task / policy: parameter paper -> sweep -> calibrated; effort reached / target, "
             "cumulative success there",
             ]
    for r in info["results"]:
        params = "; ".join(f"{k} {_fmt(r['paper'].get(k))} -> {_fmt(r['sweep'].get(k))} -> "
                           f"{_fmt(v)}" for k, v in r["calibrated"].items())
        reached = ("" if r["effort"] is None else
                   f"; effort {r['effort']:,.0f} / {r['target']:,.0f}")
        if r.get("success") is not None:
            reached += f", success {r['success']:,.4g}"
        note = f" ({r['note']})" if r["note"] else ""
        lines.append(f"#   {r['task']} / {r['policy']}: {params}{reached}{note}")
    stem = loaded.path.stem if loaded.path is not None else loaded.name
    body = {"extends": stem, "name": name or f"{loaded.name}_effort",
            "description": f"{loaded.name}, thresholds calibrated to the '{s['budget']}' "
                           "effort budget",
            # A policy whose values did not move keeps its job ids (its runs are reused).
            "overrides": [{"match": {"task": r["task"], "policy": r["policy"]},
                           "set": {"policy_params": r["calibrated"]}} for r in info["results"]
                          if r["calibrated"] != r["sweep"]]}
    return "\n".join(lines) + "\n" + yaml.safe_dump(body, sort_keys=False, width=100)


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and math.isfinite(value):
        return f"{value:.6g}"
    return str(value)


def calibrate_command(config: str, *, steps: int | None = None, seeds: str = "0",
                      network: str = "always", budget: str = "table3", tolerance: float = 0.1,
                      max_rounds: int = 8, points: int = 1, policies: str | None = None,
                      out: Path | None = None,
                      write_to: Path | None = None, job_fn: str | None = None,
                      command: str = "", only: list[str] | None = None,
                      stage: str | None = None) -> Path:
    """The `fleetpipe calibrate` command body: validate, calibrate, print the table;
    returns the calibrated sweep file. Bad input exits with code 2 and one line. `only`
    (`fleetpipe sweep --calibrate --only ...`): calibrate only the tasks and policies of
    the jobs the filters select (the others keep the sweep's thresholds)."""
    import typer
    from rich.console import Console

    from pipeline.run.manifest import SweepBusyError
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
        tasks = None
        if only:
            from pipeline.run.planning import plan_sweep

            selected = plan_sweep(config, None, stage, only).selected
            tasks = tuple(dict.fromkeys(j.task for j in selected))
            picked = tuple(dict.fromkeys(j.policy for j in selected))
            chosen = tuple(p for p in (chosen or picked) if p in picked)
            if not chosen:
                raise ConfigError(f"--only {' --only '.join(only)}: selects no job of the "
                                  "policies given with --policies")
        settings = Settings(steps=steps, seeds=seed_list, network=network, budget=budget,
                            tolerance=tolerance, max_rounds=max_rounds, points=points,
                            policies=chosen,
                            tasks=tasks)
        policy_budgets(budget, list(grid.tasks), list(grid.policies), network)  # checks
        info = run_calibration(config, settings, out=out, write_to=write_to, job_fn=job_fn,
                               console=err, command=command)
    except (ConfigError, SweepBusyError) as e:  # busy: another calibration of this config
        # runs in the same folder (its first sweep takes the folder's lock, before any job)
        err.print(f"[red]error:[/] {e}", highlight=False, soft_wrap=True)
        raise typer.Exit(2) from None
    except (CalibrationInterrupted, KeyboardInterrupt) as e:
        err.print(str(e) or "calibration interrupted; the same command resumes it",
                  highlight=False, soft_wrap=True)
        raise typer.Exit(130) from None
    for r in info["results"]:
        values = ", ".join(f"{k} {_fmt(r['sweep'].get(k))} -> {_fmt(v)}"
                           for k, v in r["calibrated"].items())
        reached = "" if r["effort"] is None else (f"  effort {r['effort']:,.0f} "
                                                  f"(target {r['target']:,.0f})")
        if r.get("success") is not None:
            reached += f", success {r['success']:,.4g}"
        typer.echo(f"{r['task']} / {r['policy']}: {values}{reached}"
                   + (f"  [{r['note']}]" if r["note"] else ""))
    typer.echo(f"wrote {info['path']} (runs in {info['folder']}); run it with "
               f"fleetpipe sweep {info['path']}")
    return info["path"]
