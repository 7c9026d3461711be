"""`fleetpipe bench faults`: kill something at a random moment of a sweep, resume, compare.

A trial runs a small sweep exactly as a user does, `python -m pipeline.cli sweep CONFIG
--out DIR --tracking-uri sqlite:///...` in its own process with its own local Ray and
MLflow store, and at a seeded random moment (seconds after the driver started, drawn
uniformly over the uninterrupted sweep's wall time) injects one fault, the kinds in turn:

- `driver`: SIGKILL of the driver process (its local Ray goes down with it);
- `worker`: SIGKILL of the Ray worker process running a job (the first running at or after
  the moment; Ray retries the job);
- `ray_head`: SIGKILL of the local Ray head, its GCS server and raylet (the driver loses
  Ray and dies);
- `mlflow_lock`: a second process holds the sqlite store's lock (`BEGIN EXCLUSIVE`) for
  2-8 s (the moment is taken at or after the store exists).

A trial whose sweep ends before its moment (a quicker run than the reference, or no job
left running for a worker fault) starts afresh with the moment drawn on 0.8x the shorter
wall time, so every trial injects its fault.

Then it reruns the same command, as README says to, until the command exits 0 and no job
waits to be logged (`tracking_pending.json`), at most `MAX_RESUMES` times, and checks
against one uninterrupted sweep of the same config:
1. tables: every file `aggregate_sweep` writes to tables/ is byte-equal; every job's
   timeseries equals the reference (DataFrame) and so do its final metrics;
2. store: one parent run, FINISHED, and under it exactly one FINISHED run per job, no
   other run (deleted ones aside);
3. attempts: no job ran more often than its runs.log records (a ledger, written by the
   job wrapper `ledger_job` outside the sweep folder, counts the real executions), and no
   job that was finished when the fault hit ran again;
4. no temp file of the atomic writers in the sweep folder; no process of the trial left.

Reported per trial: fault, moment, what was hit, jobs rerun (jobs executed more than once),
resumes, time lost (the faulted run and its resumes, minus the uninterrupted sweep's wall
time). The sweep is the ball_balance quick sweep cut down (`trial_config`); `job_fn` swaps the job for
the tests' millisecond stand-in.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pipeline.run.processes import alive, cmdline, descendants, kill, session_members
from tasks.paths import REPO_ROOT

FAULTS = ("driver", "worker", "ray_head", "mlflow_lock")
MAX_RESUMES = 6
RAY_START_FAILED = "timed out during startup"  # Ray's words when its node did not come up
LEDGER_ENV = "FLEETPIPE_LEDGER"  # file the wrapper appends one line per execution to
LEDGER_JOB_ENV = "FLEETPIPE_LEDGER_JOB"  # the job function the wrapper runs
REAL_JOB = "workers.fleet:run_job"
WRAPPER = "pipeline.bench.faults:ledger_job"
RUN_TIMEOUT_S = 600.0  # a run that takes longer is killed and reported as hung
LOCK_S = (2.0, 8.0)  # how long the mlflow_lock fault holds the store


# ----------------------------------------------------------------------------- job side


def ledger_job(spec: dict[str, Any]) -> dict[str, Any]:
    """The job, with one line {job_id, pid, time} appended to $FLEETPIPE_LEDGER first: an
    execution count kept apart from the sweep's own runs.log."""
    from pipeline.run.worker import load_job_fn

    line = json.dumps({"job_id": spec["job_id"], "pid": os.getpid(), "time": time.time()})
    fd = os.open(os.environ[LEDGER_ENV], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, (line + "\n").encode())
    finally:
        os.close(fd)
    return load_job_fn(os.environ.get(LEDGER_JOB_ENV, REAL_JOB))(spec)


def read_ledger(path: Path) -> dict[str, int]:
    """job id -> executions."""
    counts: dict[str, int] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                job_id = json.loads(line)["job_id"]
            except (ValueError, KeyError):
                continue
            counts[job_id] = counts.get(job_id, 0) + 1
    return counts


# ----------------------------------------------------------------------------- the sweep


def trial_config(policies: int = 4, seeds: int = 2, steps: int = 60,
                 delay_s: float = 0.0) -> dict[str, Any]:
    """The ball_balance quick sweep cut down to `policies` x `seeds` jobs of 8 robots, `steps` steps and
    a tiny learner (seconds per job); `delay_s` pads each job (for the stand-in job)."""
    from pipeline.config import load_config

    quick = load_config(REPO_ROOT / "configs" / "quick_ball_balance.yaml").raw
    chosen = quick["grid"]["policies"][-policies:]  # the end of the list holds asa, n_asa
    defaults: dict[str, Any] = {
        "n_robots": 8, "n_humans": 2, "steps": steps,
        "learner": {"members": 2, "hidden": 32, "critic_hidden": 32, "batch": 32,
                    "pretrain_steps": 20, "critic_pretrain_steps": 0}}
    if delay_s:
        defaults["fault"] = {"delay_s": delay_s}
    return {"name": "faults", "extends": "quick_ball_balance",
            "description": "fault trials: the ball_balance quick sweep cut down",
            "defaults": defaults,
            "grid": {"networks": ["always"], "policies": chosen,
                     "seeds": list(range(seeds))}}


@dataclass
class Run:
    """One execution of the sweep command."""

    returncode: int | None
    wall_s: float
    output: str
    hung: bool = False

    @property
    def ray_start_failed(self) -> bool:
        """Ray's local node did not come up (a loaded machine): nothing ran, rerun."""
        return self.returncode != 0 and RAY_START_FAILED in " ".join(self.output.split())


@dataclass
class Trial:
    index: int
    fault: str
    moment_s: float | None  # when the fault was injected (s after the driver started)
    target: str  # what was hit
    runs: list[Run] = field(default_factory=list)
    jobs_rerun: int = 0
    time_lost_s: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def row(self) -> dict[str, Any]:
        out = asdict(self)
        out["resumes"] = len(self.runs) - 1
        out["ok"] = self.ok
        out["runs"] = [{"returncode": r.returncode, "wall_s": round(r.wall_s, 2),
                        "hung": r.hung} for r in self.runs]
        return out


class Sweep:
    """A sweep folder, its store and its ledger, and the command that runs it."""

    def __init__(self, root: Path, config: Path, job_fn: str, max_parallel: int) -> None:
        self.root, self.config = root, config
        self.out = root / "sweep"
        self.db = root / "mlflow.db"
        self.uri = f"sqlite:///{self.db}"
        self.ledger = root / "ledger.jsonl"
        self.job_fn, self.max_parallel = job_fn, max_parallel

    def command(self) -> list[str]:
        return [sys.executable, "-m", "pipeline.cli", "sweep", str(self.config), "--out",
                str(self.out), "--tracking-uri", self.uri, "--no-aggregate", "--max-parallel",
                str(self.max_parallel), "--job-fn", WRAPPER]

    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if k != "FLEETPIPE_FAULT"}
        env.update({LEDGER_ENV: str(self.ledger), LEDGER_JOB_ENV: self.job_fn,
                    "PYTHONUNBUFFERED": "1"})
        return env

    def start(self) -> tuple[subprocess.Popen, Any]:
        log = tempfile.TemporaryFile(mode="w+")
        driver = subprocess.Popen(self.command(), cwd=REPO_ROOT, env=self.env(), stdout=log,
                                  stderr=subprocess.STDOUT, start_new_session=True)
        return driver, log


def _finish(driver: subprocess.Popen, log: Any, started: float, timeout_s: float) -> Run:
    """Wait for the driver, then end whatever of its session is left (Ray processes)."""
    hung = False
    try:
        driver.wait(timeout=max(1.0, timeout_s - (time.monotonic() - started)))
    except subprocess.TimeoutExpired:
        hung = True
        kill([driver.pid])
        driver.wait()
    wall = time.monotonic() - started
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and session_members(driver.pid):
        time.sleep(0.2)
    kill(session_members(driver.pid))
    log.seek(0)
    output = log.read()
    log.close()
    return Run(driver.returncode, wall, output, hung)


def run_plain(sweep: Sweep) -> Run:
    driver, log = sweep.start()
    return _finish(driver, log, time.monotonic(), RUN_TIMEOUT_S)


# ----------------------------------------------------------------------------- faults


def _running_job_pid(sweep: Sweep) -> tuple[str, int] | None:
    """(job id, worker pid) of a job started in a worker and not finished yet."""
    from pipeline.run.manifest import read_starts

    jobs = sweep.out / "jobs"
    for job_dir in sorted(jobs.iterdir()) if jobs.is_dir() else ():
        if (job_dir / "summary.json").exists():
            continue
        starts = read_starts(job_dir)
        if starts and alive(int(starts[-1]["pid"])):
            return job_dir.name, int(starts[-1]["pid"])
    return None


def _finished_jobs(sweep: Sweep) -> dict[str, int]:
    """job id -> summary.json mtime (ns) of every job with a summary now."""
    stamps = {}
    for summary in sweep.out.glob("jobs/*/summary.json"):
        try:
            stamps[summary.parent.name] = summary.stat().st_mtime_ns
        except OSError:
            continue
    return stamps


def _lock_store(db: Path, seconds: float) -> subprocess.Popen:
    code = ("import sqlite3, sys, time\n"
            "c = sqlite3.connect(sys.argv[1], isolation_level=None, timeout=60)\n"
            "c.execute('BEGIN EXCLUSIVE')\n"
            "print('locked', flush=True)\n"
            "time.sleep(float(sys.argv[2]))\n"
            "c.execute('ROLLBACK')\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(db), str(seconds)],
                              stdout=subprocess.PIPE, text=True)
    holder.stdout.readline()  # returns once the lock is held
    return holder


def faulted_run(sweep: Sweep, fault: str, moment_s: float,
                rng: random.Random) -> tuple[Run, float | None, str, dict[str, int]]:
    """Run the sweep and inject `fault` at `moment_s` (or the first chance after it).
    Returns the run, when the fault hit (None: the sweep ended first), what it hit, and
    the finished jobs (id -> summary mtime) at that moment."""
    driver, log = sweep.start()
    started = time.monotonic()
    hit_at, target, finished_then = None, "missed: the sweep ended first", {}
    holder = None
    while driver.poll() is None and time.monotonic() - started < RUN_TIMEOUT_S:
        now = time.monotonic() - started
        if hit_at is None and now >= moment_s:
            finished_then = _finished_jobs(sweep)
            if fault == "driver":
                kill([driver.pid])
                hit_at, target = now, f"driver pid {driver.pid}"
            elif fault == "worker":
                running = _running_job_pid(sweep)
                if running is not None:
                    kill([running[1]])
                    hit_at, target = now, f"worker of {running[0]}"
            elif fault == "ray_head":
                head = [p for p in descendants(driver.pid) if Path(
                    cmdline(p).split(" ", 1)[0]).name in ("gcs_server", "raylet")]
                if len(head) >= 2:
                    kill(head)
                    hit_at, target = now, "GCS server and raylet"
            elif fault == "mlflow_lock":
                if sweep.db.is_file() and sweep.db.stat().st_size > 0:
                    seconds = round(rng.uniform(*LOCK_S), 1)
                    holder = _lock_store(sweep.db, seconds)
                    hit_at, target = now, f"store locked {seconds} s"
            if hit_at is None:
                finished_then = {}
        time.sleep(0.1)
    run = _finish(driver, log, started, RUN_TIMEOUT_S)
    if holder is not None:
        holder.wait()
    return run, hit_at, target, finished_then


# ----------------------------------------------------------------------------- checks


def _pending(sweep: Sweep) -> list[str]:
    from pipeline.run.tracking import pending_jobs

    return pending_jobs(sweep.out) if (sweep.out / "jobs").is_dir() else []


def _store_problems(sweep: Sweep, job_ids: list[str]) -> list[str]:
    from mlflow.tracking import MlflowClient

    from pipeline.run.tracking import EXPERIMENT_NAME

    problems = []
    client = MlflowClient(tracking_uri=sweep.uri)
    experiment = client.get_experiment_by_name(EXPERIMENT_NAME)
    if experiment is None:
        return ["the store has no fleetpipe experiment"]
    runs = list(client.search_runs([experiment.experiment_id], max_results=10_000))
    parents = [r for r in runs if r.data.tags.get("kind") == "sweep"]
    if len(parents) != 1:
        return [f"{len(parents)} parent runs, expected 1"]
    parent = parents[0]
    if parent.info.status != "FINISHED":
        problems.append(f"parent run is {parent.info.status}")
    children = [r for r in runs if r is not parent]
    by_job: dict[str, list[Any]] = {}
    for run in children:
        if run.data.tags.get("mlflow.parentRunId") != parent.info.run_id:
            problems.append(f"run {run.info.run_id} is not under the parent")
        by_job.setdefault(run.data.tags.get("job_id", "?"), []).append(run)
    for job_id in job_ids:
        found = by_job.pop(job_id, [])
        if len(found) != 1:
            problems.append(f"{len(found)} runs of {job_id}")
        elif found[0].info.status != "FINISHED":
            problems.append(f"run of {job_id} is {found[0].info.status}")
    if by_job:
        problems.append(f"runs of unknown jobs: {sorted(by_job)}")
    return problems


def _table_files(sweep_dir: Path) -> dict[str, bytes]:
    from pipeline.read.aggregate import aggregate_sweep

    aggregate_sweep(sweep_dir, figures=False)
    return {p.name: p.read_bytes() for p in sorted((sweep_dir / "tables").iterdir())
            if p.is_file()}


def check(sweep: Sweep, reference: Sweep, reference_tables: dict[str, bytes],
          finished_then: dict[str, int]) -> tuple[list[str], int]:
    """What is wrong with the resumed sweep (empty: nothing), and how many jobs were
    started more than once (runs.log)."""
    import pandas as pd

    from pipeline.run.manifest import check_job_outputs, read_manifest, read_starts
    from tasks.atomic import is_temp_name

    problems = []
    manifest = read_manifest(reference.out)
    job_ids = list(manifest["jobs"])
    for job_id in job_ids:
        job_dir, ref_dir = sweep.out / "jobs" / job_id, reference.out / "jobs" / job_id
        steps = manifest["jobs"][job_id]["spec"]["steps"]
        reason = check_job_outputs(job_dir, job_id, steps)
        if reason is not None:
            problems.append(f"{job_id} not done: {reason}")
            continue
        frame = pd.read_parquet(job_dir / "timeseries.parquet")
        if not frame.equals(pd.read_parquet(ref_dir / "timeseries.parquet")):
            problems.append(f"{job_id}: timeseries differs from the uninterrupted sweep's")
        final = json.loads((job_dir / "summary.json").read_text())["final"]
        if final != json.loads((ref_dir / "summary.json").read_text())["final"]:
            problems.append(f"{job_id}: final metrics differ from the uninterrupted sweep's")
    if not problems:
        tables = _table_files(sweep.out)
        if set(tables) != set(reference_tables):
            problems.append(f"table files differ: {sorted(set(tables) ^ set(reference_tables))}")
        problems += [f"tables/{name} differs" for name in sorted(tables)
                     if name in reference_tables and tables[name] != reference_tables[name]]
    problems += _store_problems(sweep, job_ids)
    executions = read_ledger(sweep.ledger)
    for job_id in job_ids:
        recorded = len(read_starts(sweep.out / "jobs" / job_id))
        if executions.get(job_id, 0) > recorded:
            problems.append(f"{job_id} ran {executions[job_id]} times, runs.log records "
                            f"{recorded}")
    for job_id, mtime in finished_then.items():
        summary = sweep.out / "jobs" / job_id / "summary.json"
        if summary.stat().st_mtime_ns != mtime or executions.get(job_id, 0) > 1:
            problems.append(f"{job_id} was finished before the fault and ran again")
    temps = [p for p in sweep.out.rglob(".*.tmp") if is_temp_name(p.name)]
    if temps:
        problems.append(f"temp files left: {[str(p.relative_to(sweep.out)) for p in temps]}")
    rerun = sum(len(read_starts(sweep.out / "jobs" / j)) > 1 for j in job_ids)
    return problems, rerun


# ----------------------------------------------------------------------------- trials


def run_trials(trials: int = 10, seed: int = 0, workdir: Path | None = None,
               job_fn: str = REAL_JOB, policies: int = 4, seeds: int = 2, steps: int = 60,
               delay_s: float = 0.0, max_parallel: int = 2,
               faults: tuple[str, ...] = FAULTS, log: Any = None,
               parallel: int = 1) -> dict[str, Any]:
    """The reference sweep, then `trials` trials (fault kinds in turn, moments from
    `seed`; `parallel` at once). Returns {reference_wall_s, jobs, trials: [Trial]};
    `log(str)` gets progress."""
    import yaml

    say = log or (lambda message: None)
    own = workdir is None
    root = Path(tempfile.mkdtemp(prefix="fp-faults-")) if own else Path(workdir)
    root.mkdir(parents=True, exist_ok=True)
    config = root / "faults.yaml"
    config.write_text(yaml.safe_dump(trial_config(policies, seeds, steps, delay_s),
                                     sort_keys=False))
    reference = Sweep(root / "reference", config, job_fn, max_parallel)
    for _ in range(MAX_RESUMES):  # a loaded machine can fail to start Ray: start afresh
        shutil.rmtree(reference.root, ignore_errors=True)
        ref_run = run_plain(reference)
        if ref_run.returncode == 0:
            break
        say(f"the uninterrupted sweep failed (exit {ref_run.returncode}), once more: "
            f"{ref_run.output.strip().splitlines()[-1:]}")
    else:
        raise RuntimeError(f"the uninterrupted sweep failed (exit {ref_run.returncode}):\n"
                           f"{ref_run.output[-3000:]}")
    reference_tables = _table_files(reference.out)
    n_jobs = len(read_ledger(reference.ledger))
    say(f"uninterrupted sweep: {n_jobs} jobs in {ref_run.wall_s:.1f} s")
    checking = threading.Lock()  # checks run one at a time (MLflow, aggregation)

    def one(index: int) -> Trial:
        rng = random.Random(f"{seed}-{index}")
        fault = faults[index % len(faults)]
        fraction = rng.uniform(0.05, 0.95)  # of the sweep's wall time
        span_s = ref_run.wall_s
        sweep = Sweep(root / f"trial{index}", config, job_fn, max_parallel)
        for _ in range(MAX_RESUMES):
            moment = round(fraction * span_s, 2)
            shutil.rmtree(sweep.root, ignore_errors=True)
            run, hit_at, target, finished_then = faulted_run(sweep, fault, moment, rng)
            if hit_at is not None:
                break
            if run.ray_start_failed:
                say(f"trial {index}: Ray did not start before the fault; the trial starts "
                    "afresh")
            elif run.returncode == 0:
                # The sweep ended before the moment: this run was quicker than the reference
                # (whose Ray start was cold), or the fault's target was gone by then (no job
                # running in the last seconds). Draw the moment on a shorter span and start
                # afresh, so every trial hits.
                span_s = 0.8 * min(span_s, run.wall_s)
                say(f"trial {index}: the sweep ended ({run.wall_s:.1f} s) before the fault "
                    f"at {moment} s; the trial starts afresh with the fault at "
                    f"{fraction * span_s:.2f} s")
            else:
                break
        trial = Trial(index, fault, None if hit_at is None else round(hit_at, 2), target,
                      [run])
        while len(trial.runs) <= MAX_RESUMES and (trial.runs[-1].returncode != 0
                                                  or _pending(sweep)):
            trial.runs.append(run_plain(sweep))
        for i, r in enumerate(trial.runs):  # what each run printed, for a closer look
            (sweep.root / f"run{i}.log").write_text(r.output)
        if trial.runs[-1].returncode != 0 or _pending(sweep):
            trial.problems.append(f"not complete after {MAX_RESUMES} resumes (exit "
                                  f"{trial.runs[-1].returncode}): "
                                  f"{trial.runs[-1].output[-500:]}")
        trial.problems += [f"run {i} hung (killed after {RUN_TIMEOUT_S:.0f} s)"
                           for i, r in enumerate(trial.runs) if r.hung]
        with checking:
            problems, trial.jobs_rerun = check(sweep, reference, reference_tables,
                                               finished_then)
        trial.problems += problems
        trial.time_lost_s = sum(r.wall_s for r in trial.runs) - ref_run.wall_s
        say(f"trial {index}: {fault} at {trial.moment_s} s ({target}): "
            f"{'ok' if trial.ok else 'FAILED: ' + '; '.join(trial.problems)}")
        return trial

    # Trials at once (`parallel`) each drive their own sweep processes; on a small machine
    # they slow each other down, which shows in the time lost.
    with ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
        results = list(pool.map(one, range(trials)))
    return {"reference_wall_s": ref_run.wall_s, "jobs": n_jobs, "workdir": str(root),
            "trials": results}


def table_rows(trials: list[Trial]) -> list[list[str]]:
    def faulted(run: Run) -> str:
        return f"{'hung' if run.hung else f'exit {run.returncode}'} at {run.wall_s:.0f} s"

    def resumes(trial: Trial) -> str:
        failed = sum(r.ray_start_failed for r in trial.runs[1:])
        return f"{len(trial.runs) - 1}" + (f" ({failed} Ray start failed)" if failed else "")

    return [[str(t.index), t.fault, "-" if t.moment_s is None else f"{t.moment_s:.1f}",
             t.target, faulted(t.runs[0]), resumes(t), str(t.jobs_rerun),
             f"{t.time_lost_s:.1f}", "ok" if t.ok else "FAILED"] for t in trials]


COLUMNS = ("trial", "fault", "moment (s)", "hit", "faulted run", "resumes", "jobs rerun",
           "time lost (s)", "result")


def run(trials: int, seed: int, workdir: Path | None, job_fn: str, policies: int, seeds: int,
        steps: int, delay_s: float, max_parallel: int, json_out: bool, markdown: bool,
        parallel: int = 1) -> bool:
    """The CLI: trials, then a table (or JSON, or a Markdown table). True if all passed."""
    from pipeline.bench import print_table

    result = run_trials(trials, seed, workdir, job_fn, policies, seeds, steps, delay_s,
                        max_parallel, log=lambda m: print(m, file=sys.stderr, flush=True),
                        parallel=parallel)
    results: list[Trial] = result["trials"]
    if json_out:
        print(json.dumps({**result, "trials": [t.row() for t in results]}, indent=1))
    elif markdown:
        print("| " + " | ".join(COLUMNS) + " |")
        print("|" + "|".join("---" if i in (1, 3, 4) else "--:" for i in range(len(COLUMNS)))
              + "|")
        for row in table_rows(results):
            print("| " + " | ".join(row) + " |")
    else:
        print_table(f"Fault trials: {result['jobs']} jobs, uninterrupted sweep "
                    f"{result['reference_wall_s']:.1f} s", COLUMNS, table_rows(results),
                    notes=[p for t in results for p in (f"trial {t.index}: {x}"
                                                        for x in t.problems)],
                    min_width=150)
    return all(t.ok for t in results)
