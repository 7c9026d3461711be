"""MLflow tracking of a sweep: one parent run per sweep folder, one nested run per job.

Only the sweep driver writes here (workers never import MLflow). Everything a run holds is
already on disk (the job's Parquet and summary.json), so tracking is best effort: a store
that is down or locked never fails a job or the sweep. `log_job` catches the error, warns
once per store, writes `jobs/<job_id>/tracking_pending.json`, and `fleetpipe sync SWEEP`
(`sync_sweep`) later logs every finished job that has no FINISHED run under the sweep's
parent run. Runs are found by their `job_id` tag, so syncing twice never duplicates a run.

What a job run holds:
- params: task, network, policy, seed, n_robots, n_humans, steps, t_T, t_R, t_B and the
  overrides flattened to `overrides.<a>.<b>`;
- metrics: the summary's final values (`rohe`, `cumulative_success`, ...), `wall_time_s`,
  and the curves `curve/rohe`, `curve/cum_successes` at ~100 steps (logged with step=);
- tags: job_id, sweep, sweep_dir, status (finished | failed), kind=job,
  mlflow.parentRunId (the nesting), git_commit;
- artifacts: timeseries.parquet and summary.json.
All params, metrics and tags go through `MlflowClient.log_batch` (chunked to MLflow's
per-request limits). `import mlflow` costs about a second, so it happens inside functions.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np

from pipeline.run.faults import fault_point
from pipeline.run.manifest import downsample_indices, read_jobs
from tasks.paths import ARTIFACTS

EXPERIMENT_NAME = "fleetpipe"
# MLflow 3's UI asks what an untagged experiment is and may open it on its GenAI pages
# (traces, onboarding); this tag marks it a machine-learning experiment, whose default tab
# is the runs table. MLflow 3.18's UI also follows a workflow switch kept in the browser,
# so `ui_url` adds workflowType=machine_learning to the link it prints.
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}
UI_WORKFLOW = "machine_learning"
CURVE_POINTS = 100  # points per logged curve
CURVES = ("rohe", "cum_successes")  # Parquet columns logged as curves
SPEC_PARAMS = ("task", "network", "policy", "seed", "n_robots", "n_humans", "steps", "t_T",
               "t_R", "t_B", "backend")
DONE_MARKER = "tracking.json"
DIGEST_TAG = "summary_sha256"  # which result a run holds: a rerun's new summary differs
PENDING_MARKER = "tracking_pending.json"
RETRY_AFTER_S = 60.0  # after a failure, skip the store for this long (no stall per job)
# MLflow's per-request limits for log_batch.
_MAX_PARAMS, _MAX_TAGS, _MAX_METRICS, _MAX_ENTITIES = 100, 100, 1000, 1000
# Short HTTP timeouts for remote stores, unless the user set them (MLflow's default is 120 s
# with 7 retries, which would stall the driver for minutes per job on a dead server).
_HTTP_ENV_DEFAULTS = {"MLFLOW_HTTP_REQUEST_TIMEOUT": "10", "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1",
                      "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1"}

_down_until: dict[str, float] = {}  # tracking uri -> monotonic time before which we skip it
_warned: set[str] = set()
_clients: dict[str, Any] = {}
_parents: dict[str, tuple[str, str]] = {}  # parent run id -> (experiment id, sweep name)


@contextmanager
def _library_warnings_silenced() -> Iterator[None]:
    """MLflow and SQLAlchemy deprecation chatter is theirs, not the user's: keep it out of
    the driver's output (our own TrackingWarning still goes through)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        yield


class TrackingWarning(UserWarning):
    """The tracking store could not be written; results are safe on disk, sync later."""


def default_tracking_uri() -> str:
    """`sqlite:///<repo>/artifacts/mlflow.db` (MLflow 3 has no file store)."""
    return f"sqlite:///{ARTIFACTS / 'mlflow.db'}"


def resolve_tracking_uri(tracking_uri: str | None) -> str:
    """The given URI, or the default sqlite store (whose folder is created)."""
    if tracking_uri:
        return str(tracking_uri)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return default_tracking_uri()


def redact(uri: str) -> str:
    """The URI without a password (safe to print and to write into marker files)."""
    parts = urlsplit(uri)
    if parts.password is None:
        return uri
    netloc = f"{parts.username}:***@{parts.hostname}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))


def _sqlite_path(uri: str) -> Path | None:
    """The database file of a sqlite:/// URI, None for other stores."""
    if not uri.startswith("sqlite:///"):
        return None
    return Path(uri[len("sqlite:///"):])


def _client(uri: str) -> Any:
    """A cached MlflowClient for `uri` (imports mlflow on first use)."""
    if uri not in _clients:
        # No usage telemetry to MLflow's servers from experiment machines (unless the user
        # asked for it by setting the variable).
        os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
        if uri.startswith(("http://", "https://")):
            for key, value in _HTTP_ENV_DEFAULTS.items():
                os.environ.setdefault(key, value)
        db = _sqlite_path(uri)
        if db is not None and not db.parent.is_dir():
            # SQLAlchemy would say only "unable to open database file".
            raise FileNotFoundError(f"folder of the sqlite tracking store does not exist: {db}")
        # MLflow's INFO lines ("Creating initial MLflow database tables...") and alembic's
        # migration chatter are the library's business, not the sweep's output.
        os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
        import logging

        from mlflow.tracking import MlflowClient

        for name in ("mlflow", "alembic"):
            logging.getLogger(name).setLevel(logging.WARNING)
        if db is not None and not db.exists():
            create_sqlite_store(db)
        _clients[uri] = MlflowClient(tracking_uri=uri)
    return _clients[uri]


def create_sqlite_store(db: Path) -> None:
    """Create a new MLflow sqlite store at `db` whole or not at all.

    MLflow builds a new store by running its schema migrations one by one (about 5 s on
    the 2-core machine). A process killed part way, such as a sweep driver under SIGKILL,
    would leave a half-migrated file that every later open fails on ("table ... already
    exists", "duplicate column name"); so the migrations run on a temp file beside `db`,
    which is then hard-linked into place. Where another process got there first, its store
    is kept. Temp files of creators that died are removed."""
    from mlflow.tracking import MlflowClient

    from pipeline.run.processes import pid_exists

    prefix = f".{db.name}."
    for stale in db.parent.glob(f"{prefix}*.tmp*"):  # with sqlite's -journal, -wal, -shm
        pid = stale.name[len(prefix):].partition(".tmp")[0]
        if pid.isdigit() and not pid_exists(int(pid)):
            stale.unlink(missing_ok=True)
    tmp = db.parent / f"{prefix}{os.getpid()}.tmp"
    sqlite_files = [tmp.with_name(tmp.name + s) for s in ("", "-journal", "-wal", "-shm")]
    for path in sqlite_files:
        path.unlink(missing_ok=True)
    try:
        MlflowClient(tracking_uri=f"sqlite:///{tmp}").search_experiments(max_results=1)
        try:
            os.link(tmp, db)
        except FileExistsError:
            pass
    finally:
        for path in sqlite_files:
            path.unlink(missing_ok=True)


def _experiment_id(client: Any, uri: str) -> str:
    """The id of the `fleetpipe` experiment, created on first use and tagged as a
    machine-learning experiment (EXPERIMENT_TAGS). For a sqlite store the artifacts go to
    mlruns/ beside the database (MLflow would otherwise use ./mlruns of the current
    folder)."""
    experiment = client.get_experiment_by_name(EXPERIMENT_NAME)
    if experiment is None:
        db = _sqlite_path(uri)
        location = (db.parent / "mlruns").resolve().as_uri() if db is not None else None
        try:
            client.create_experiment(EXPERIMENT_NAME, artifact_location=location,
                                     tags=EXPERIMENT_TAGS)
        except Exception:
            pass  # another process may have created it between our two calls
        experiment = client.get_experiment_by_name(EXPERIMENT_NAME)
        if experiment is None:
            raise RuntimeError(f"could not create the MLflow experiment {EXPERIMENT_NAME!r}")
    for key, value in EXPERIMENT_TAGS.items():  # an experiment made before the tags existed
        if experiment.tags.get(key) != value:
            client.set_experiment_tag(experiment.experiment_id, key, value)
    return experiment.experiment_id


def _search_all(client: Any, experiment_id: str, filter_string: str) -> Iterator[Any]:
    """Every active run matching `filter_string`, over all result pages."""
    token = None
    while True:
        page = client.search_runs([experiment_id], filter_string=filter_string,
                                  max_results=1000, page_token=token)
        yield from page
        token = page.token
        if not token:
            return


def _quoted(value: str) -> str:
    """`value` as a filter-string literal; ids and paths with quotes are refused (MLflow's
    filter grammar has no reliable escape)."""
    if "'" in value:
        raise ValueError(f"cannot search MLflow for a value containing a quote: {value!r}")
    return f"'{value}'"


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts to one level with dotted keys: {"a": {"b": 1}} -> {"a.b": 1}."""
    flat: dict[str, Any] = {}
    for key in sorted(mapping):
        value = mapping[key]
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def job_params(spec: Mapping[str, Any]) -> dict[str, str]:
    """The run's params: the experiment-defining spec fields and the flattened overrides
    (where the job ran, e.g. out_dir or device, is not a param)."""
    params = {k: spec[k] for k in SPEC_PARAMS if k in spec}
    params.update(flatten(spec.get("overrides") or {}, "overrides."))
    return {k: _param_value(v) for k, v in params.items()}


def _param_value(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True, default=str)
    return text[:6000]  # MLflow's limit on a param value


def _final_metrics(summary: Mapping[str, Any]) -> dict[str, float]:
    metrics: dict[str, float] = {}
    for key, value in (summary.get("final") or {}).items():
        if isinstance(value, int | float) and not isinstance(value, bool):
            metrics[key] = float(value)
    if isinstance(summary.get("wall_time_s"), int | float):
        metrics["wall_time_s"] = float(summary["wall_time_s"])
    return metrics


def _log_batches(client: Any, run_id: str, params: list, metrics: list, tags: list) -> None:
    """Everything in as few log_batch calls as MLflow's per-request limits allow."""
    while params or metrics or tags:
        p, params = params[:_MAX_PARAMS], params[_MAX_PARAMS:]
        t, tags = tags[:_MAX_TAGS], tags[_MAX_TAGS:]
        room = min(_MAX_METRICS, _MAX_ENTITIES - len(p) - len(t))
        m, metrics = metrics[:room], metrics[room:]
        client.log_batch(run_id, metrics=m, params=p, tags=t)


def _job_dir(parquet_path: str | os.PathLike) -> Path:
    return Path(parquet_path).parent


def _sweep_dir_of(parquet_path: str | os.PathLike) -> Path:
    """SWEEP from SWEEP/jobs/<job_id>/timeseries.parquet."""
    return Path(parquet_path).resolve().parents[2]


def _write_marker(path: Path, payload: dict[str, Any]) -> None:
    """Atomic JSON write (temp file + rename) of a tracking marker."""
    from tasks.atomic import write_json_atomic

    write_json_atomic(payload, path)


def summary_digest(job_dir: Path) -> str | None:
    """sha256 (hex) of the job's summary.json bytes; None when it cannot be read."""
    import hashlib

    try:
        return hashlib.sha256((Path(job_dir) / "summary.json").read_bytes()).hexdigest()
    except OSError:
        return None


def _find_parent(client: Any, experiment_id: str, sweep_dir: Path) -> Any | None:
    key = str(sweep_dir.resolve())
    for run in _search_all(client, experiment_id, "tags.kind = 'sweep'"):
        if run.data.tags.get("sweep_dir") == key:
            return run
    return None


def _ensure_parent(uri: str, sweep_dir: Path, sweep_name: str | None,
                   params: Mapping[str, Any] | None = None,
                   mark_running: bool = True,
                   tags: Mapping[str, str] | None = None) -> tuple[str, bool]:
    """Find or create the parent run of `sweep_dir`; raises on store errors. `tags` are set
    on it at every call (params only when it is created: MLflow keeps a param's first value).
    Returns (run id, whether it was created now)."""
    client = _client(uri)
    experiment_id = _experiment_id(client, uri)
    run = _find_parent(client, experiment_id, sweep_dir)
    created = run is None
    if run is not None:
        run_id = run.info.run_id
        name = run.data.tags.get("sweep", sweep_name or sweep_dir.name)
        if mark_running and run.info.status != "RUNNING":
            client.update_run(run_id, status="RUNNING")
    else:
        from mlflow.entities import Param

        name = sweep_name or sweep_dir.name
        run = client.create_run(experiment_id, run_name=name, tags={
            "kind": "sweep", "sweep": name, "sweep_dir": str(sweep_dir.resolve())})
        run_id = run.info.run_id
        flat = {k: _param_value(v) for k, v in flatten(params or {}).items()}
        _log_batches(client, run_id, [Param(k, v) for k, v in flat.items()], [], [])
    for key, value in (tags or {}).items():
        client.set_tag(run_id, key, value)
    _parents[run_id] = (experiment_id, name)
    return run_id, created


def _parent_info(client: Any, parent_run_id: str) -> tuple[str, str]:
    if parent_run_id not in _parents:
        run = client.get_run(parent_run_id)
        _parents[parent_run_id] = (run.info.experiment_id, run.data.tags.get("sweep", ""))
    return _parents[parent_run_id]


def _children(client: Any, experiment_id: str, parent_run_id: str,
              job_id: str | None = None) -> list[Any]:
    query = f"tags.`mlflow.parentRunId` = {_quoted(parent_run_id)}"
    if job_id is not None:
        query += f" and tags.job_id = {_quoted(job_id)}"
    return list(_search_all(client, experiment_id, query))


def _log_job_strict(uri: str, parent_run_id: str, job_id: str, spec: Mapping[str, Any],
                    summary: Mapping[str, Any] | None, parquet_path: str | os.PathLike,
                    error: str | None = None) -> str:
    """Log one job run under `parent_run_id`, replacing any earlier run of the same job id
    (a rerun, or a log cut off half way). Raises on store errors. Returns the run id."""
    from mlflow.entities import Metric, Param, RunTag

    client = _client(uri)
    experiment_id, sweep_name = _parent_info(client, parent_run_id)
    for old in _children(client, experiment_id, parent_run_id, job_id):
        client.delete_run(old.info.run_id)
    status = "finished" if summary is not None else "failed"
    versions = (summary or {}).get("versions") or {}
    start_ms, end_ms = job_times_ms(_job_dir(parquet_path), summary)
    run = client.create_run(experiment_id, run_name=job_id, start_time=start_ms, tags={
        "mlflow.parentRunId": parent_run_id, "kind": "job", "job_id": job_id,
        "sweep": sweep_name, "status": status})
    run_id = run.info.run_id

    now_ms = int(time.time() * 1000)
    metrics = []
    if summary is not None:
        last_step = int((summary.get("spec") or spec).get("steps", 0)) - 1
        metrics = [Metric(k, v, now_ms, max(last_step, 0))
                   for k, v in sorted(_final_metrics(summary).items())]
        metrics += _curve_metrics(Path(parquet_path), now_ms)
    tags = [RunTag("sweep_dir", str(_sweep_dir_of(parquet_path)))]
    digest = summary_digest(_job_dir(parquet_path)) if summary is not None else None
    if digest:
        tags.append(RunTag(DIGEST_TAG, digest))
    if versions.get("git_commit"):
        tags.append(RunTag("git_commit", str(versions["git_commit"])))
    if error:
        tags.append(RunTag("error", error[-5000:]))
    params = [Param(k, v) for k, v in sorted(job_params(spec).items())]
    _log_batches(client, run_id, params, metrics, tags)
    fault_point("die_mid_job_log")

    job_dir = _job_dir(parquet_path)
    for name in ("timeseries.parquet", "summary.json"):
        if (job_dir / name).is_file():
            client.log_artifact(run_id, str(job_dir / name))
    client.set_terminated(run_id, "FINISHED" if summary is not None else "FAILED",
                          end_time=end_ms)
    return run_id


def job_times_ms(job_dir: Path, summary: Mapping[str, Any] | None) -> tuple[int | None, int | None]:
    """(start, end) of the job itself in ms since the epoch, for the run's duration in
    MLflow (not the time of logging): the end is when the job wrote summary.json (or the
    driver its error.txt), the start its last recorded start in runs.log, else the end
    minus the job's wall time. (None, None) when the folder tells nothing."""
    end = None
    for name in ("summary.json", "error.txt"):
        try:
            end = (job_dir / name).stat().st_mtime
            break
        except OSError:
            continue
    from pipeline.run.manifest import read_starts

    times = [s.get("time") for s in read_starts(job_dir) if isinstance(s, dict)]
    times = [t for t in times if isinstance(t, int | float)]
    start = times[-1] if times else None
    wall = (summary or {}).get("wall_time_s")
    if start is None and end is not None and isinstance(wall, int | float):
        start = end - float(wall)
    if start is not None and end is not None and start > end:
        start = None  # a start recorded after the outputs: not this result's
    to_ms = lambda t: None if t is None else int(round(t * 1000))  # noqa: E731
    return to_ms(start), to_ms(end)


def _curve_metrics(parquet_path: Path, now_ms: int) -> list:
    """`curve/<column>` metrics at ~CURVE_POINTS steps of the job's timeseries."""
    import pyarrow.parquet as pq
    from mlflow.entities import Metric

    table = pq.read_table(parquet_path, columns=["step", *CURVES])
    steps = table.column("step").to_numpy()
    rows = downsample_indices(len(steps), CURVE_POINTS)
    metrics = []
    for column in CURVES:
        values = table.column(column).to_numpy().astype(np.float64)
        metrics += [Metric(f"curve/{column}", float(values[i]), now_ms, int(steps[i]))
                    for i in rows if math.isfinite(values[i])]
    return metrics


def _store_down(uri: str, exc: BaseException) -> None:
    """Warn once per store and skip it for RETRY_AFTER_S seconds."""
    _down_until[uri] = time.monotonic() + RETRY_AFTER_S
    if uri not in _warned:
        _warned.add(uri)
        warnings.warn(f"MLflow tracking store {redact(uri)} failed ({type(exc).__name__}: "
                      f"{exc}); results stay in the sweep folder, run `fleetpipe sync SWEEP` "
                      "to log them later", TrackingWarning, stacklevel=3)


def _skipping(uri: str) -> bool:
    return time.monotonic() < _down_until.get(uri, 0.0)


class StoreUnavailable(ConnectionError):
    """The tracking store cannot be written (found by `probe_store` before MLflow retries)."""


PROBE_TIMEOUT_S = 3.0


def probe_store(tracking_uri: str | None) -> str | None:
    """Why the store cannot be written, found in at most PROBE_TIMEOUT_S (MLflow itself
    retries an unwritable sqlite file for about two minutes); None when it looks usable or
    is of a kind this cannot probe (a database server: MLflow's own error then counts).
    sqlite: the file opens for writing, or its folder takes a new file; http(s): the server
    answers /health."""
    uri = resolve_tracking_uri(tracking_uri)
    db = _sqlite_path(uri)
    if db is not None:
        if db.is_dir():
            return f"{db} is a folder, not a sqlite database file"
        if db.exists():
            try:
                with open(db, "r+b"):
                    pass
            except OSError as exc:
                return f"cannot write {db}: {exc.strerror or exc}"
            return None
        if not db.parent.is_dir():
            return f"folder of the sqlite tracking store does not exist: {db.parent}"
        import tempfile

        try:
            with tempfile.NamedTemporaryFile(dir=db.parent, prefix=".fleetpipe-probe-"):
                pass
        except OSError as exc:
            return f"cannot create {db} (folder not writable: {exc.strerror or exc})"
        return None
    if uri.startswith(("http://", "https://")):
        import urllib.error
        import urllib.request

        try:
            with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=PROBE_TIMEOUT_S):
                pass
        except urllib.error.HTTPError:
            return None  # it answers; MLflow's own calls will say more if it refuses
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            return f"no MLflow server answers at {redact(uri)} ({reason})"
    return None


def _store_unusable(uri: str, reason: str) -> None:
    """Skip the store for the rest of this process, and say so once."""
    _down_until[uri] = math.inf
    if uri not in _warned:
        _warned.add(uri)
        warnings.warn(f"MLflow tracking store {redact(uri)} cannot be written ({reason}): "
                      "this sweep logs nothing to MLflow; its results stay in the sweep "
                      f"folder and `fleetpipe sync SWEEP --tracking-uri {redact(uri)}` logs "
                      "them once the store works", TrackingWarning, stacklevel=3)


def start_sweep(tracking_uri: str | None, sweep_dir: str | os.PathLike, sweep_name: str,
                params: Mapping[str, Any] | None = None,
                tags: Mapping[str, str] | None = None) -> str | None:
    """Find or create the sweep's parent run (one per sweep folder) and mark it RUNNING.

    `params` (e.g. the config path and job count; nested dicts are flattened) are logged
    when the run is created; `tags` (the command's selection: a sweep run in parts changes
    it from one run to the next) are set at every start. Returns the parent run id, or None when the store is
    unreachable (warned once; never raises). The store is probed first (`probe_store`):
    one that cannot be written is skipped for the whole sweep at once."""
    uri = resolve_tracking_uri(tracking_uri)
    if _skipping(uri):
        return None
    reason = probe_store(uri)
    if reason is not None:
        _store_unusable(uri, reason)
        return None
    try:
        with _library_warnings_silenced():
            return _ensure_parent(uri, Path(sweep_dir), sweep_name, params, tags=tags)[0]
    except Exception as exc:  # noqa: BLE001 - tracking must never fail the sweep
        _store_down(uri, exc)
        return None


def log_job(tracking_uri: str | None, sweep_run_id: str | None, job_id: str,
            spec: Mapping[str, Any], summary: Mapping[str, Any] | None,
            parquet_path: str | os.PathLike, error: str | None = None) -> str | None:
    """Log one job as a nested run of the sweep's parent run; never raises.

    `parquet_path` is SWEEP/jobs/<job_id>/timeseries.parquet (the markers go beside it);
    `sweep_run_id` None means: find or create the parent from SWEEP. `summary` None logs a
    FAILED run (params and the `error` tag only). On success writes `tracking.json`
    {tracking_uri, run_id, parent_run_id} in the job folder and removes
    `tracking_pending.json`; on failure writes `tracking_pending.json` {tracking_uri, error}
    for `sync_sweep`. Returns the run id, or None when nothing was logged."""
    uri = resolve_tracking_uri(tracking_uri)
    job_dir = _job_dir(parquet_path)
    try:
        if _skipping(uri):
            raise ConnectionError("store failed recently; skipped until the retry interval")
        with _library_warnings_silenced():
            parent = sweep_run_id or _ensure_parent(uri, _sweep_dir_of(parquet_path), None)[0]
            run_id = _log_job_strict(uri, parent, job_id, spec, summary, parquet_path, error)
    except Exception as exc:  # noqa: BLE001 - tracking must never fail a job or the sweep
        if not _skipping(uri):
            _store_down(uri, exc)
        try:
            _write_marker(job_dir / PENDING_MARKER, {
                "tracking_uri": redact(uri), "job_id": job_id,
                "error": f"{type(exc).__name__}: {exc}"[:2000], "time": time.time()})
        except OSError as marker_exc:
            warnings.warn(f"could not write {job_dir / PENDING_MARKER}: {marker_exc}",
                          TrackingWarning, stacklevel=2)
        return None
    _mark_logged(job_dir, uri, run_id, parent)
    return run_id


def _mark_logged(job_dir: Path, uri: str, run_id: str, parent_run_id: str) -> None:
    try:
        _write_marker(job_dir / DONE_MARKER, {"tracking_uri": redact(uri), "run_id": run_id,
                                              "parent_run_id": parent_run_id})
        (job_dir / PENDING_MARKER).unlink(missing_ok=True)
    except OSError as exc:
        warnings.warn(f"could not write tracking marker in {job_dir}: {exc}", TrackingWarning,
                      stacklevel=2)


def finish_sweep(tracking_uri: str | None, sweep_run_id: str | None,
                 status: str = "FINISHED", metrics: Mapping[str, float] | None = None) -> None:
    """Close the parent run (status FINISHED, FAILED or KILLED), logging `metrics` (e.g. job
    counts) first. Never raises; does nothing for a None run id."""
    if sweep_run_id is None:
        return
    uri = resolve_tracking_uri(tracking_uri)
    if _skipping(uri):
        return
    try:
        from mlflow.entities import Metric

        now_ms = int(time.time() * 1000)
        entries = [Metric(k, float(v), now_ms, 0) for k, v in sorted((metrics or {}).items())]
        with _library_warnings_silenced():
            client = _client(uri)
            _log_batches(client, sweep_run_id, [], entries, [])
            client.set_terminated(sweep_run_id, status)
    except Exception as exc:  # noqa: BLE001 - tracking must never fail the sweep
        _store_down(uri, exc)


OUTPUT_FOLDERS = ("tables", "figures")  # of a sweep folder, logged on its parent run


def _log_outputs(client: Any, run_id: str, sweep_dir: Path) -> list[str]:
    """The sweep's tables/ and figures/ as artifacts of its parent run, and the report page
    (tables/report.html) also at the top, where the run's Artifacts tab shows it first."""
    logged = []
    for name in OUTPUT_FOLDERS:
        folder = sweep_dir / name
        if folder.is_dir() and any(p.is_file() for p in folder.iterdir()):
            client.log_artifacts(run_id, str(folder), artifact_path=name)
            logged.append(name)
    report = sweep_dir / "tables" / "report.html"
    if report.is_file():
        client.log_artifact(run_id, str(report))
        logged.append("report.html")
    return logged


def log_sweep_outputs(tracking_uri: str | None, sweep_run_id: str | None,
                      sweep_dir: str | os.PathLike) -> list[str]:
    """Attach the sweep's tables, figures and report page to its parent run (replacing
    earlier copies); returns what was logged. Never raises; nothing for a None run id."""
    if sweep_run_id is None:
        return []
    uri = resolve_tracking_uri(tracking_uri)
    if _skipping(uri):
        return []
    try:
        with _library_warnings_silenced():
            return _log_outputs(_client(uri), sweep_run_id, Path(sweep_dir))
    except Exception as exc:  # noqa: BLE001 - tracking must never fail the sweep
        _store_down(uri, exc)
        return []


def finished_jobs(sweep_dir: str | os.PathLike) -> list[tuple[str, Path, dict[str, Any]]]:
    """(job_id, parquet path, summary) of every done job of SWEEP (`read_jobs`), by id."""
    return [(r.job_id, r.path / "timeseries.parquet", r.summary or {})
            for r in read_jobs(sweep_dir) if r.state == "done"]


def failed_jobs(sweep_dir: str | os.PathLike) -> list[tuple[str, Path, dict[str, Any], str]]:
    """(job_id, parquet path, spec, error) of every failed job of SWEEP (`read_jobs`: the
    driver's error.txt of the last attempt, no finished result), sorted by id."""
    return [(r.job_id, r.path / "timeseries.parquet", r.spec if r.in_manifest else {},
             r.error or "") for r in read_jobs(sweep_dir) if r.state == "failed"]


def pending_jobs(sweep_dir: str | os.PathLike) -> list[str]:
    """Job ids in SWEEP/jobs that carry a `tracking_pending.json` marker, sorted."""
    return sorted(p.parent.name for p in Path(sweep_dir, "jobs").glob(f"*/{PENDING_MARKER}"))


def sync_sweep(sweep_dir: str | os.PathLike, tracking_uri: str | None = None,
               sweep_name: str | None = None) -> dict[str, Any]:
    """Log every finished job of SWEEP that has no FINISHED run under the sweep's parent run
    in this store, and every failed job (error.txt) that has no FAILED run (idempotent:
    runs are matched by their job_id tag; a half-logged run is replaced). Raises when the
    store cannot be written (the user asked for it).

    Returns {tracking_uri, parent_run_id, logged: [job ids], already: [job ids]}."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"sweep folder not found: {sweep_dir}")
    uri = resolve_tracking_uri(tracking_uri)
    reason = probe_store(uri)
    if reason is not None:
        raise StoreUnavailable(reason)
    with _library_warnings_silenced():
        return _sync(uri, sweep_dir, sweep_name)


def reconcile_sweep(tracking_uri: str | None, sweep_run_id: str | None,
                    sweep_dir: str | os.PathLike, sweep_name: str | None = None,
                    retry: bool = False) -> dict[str, Any] | None:
    """Complete the store from the sweep folder; what the driver calls at its start and end.

    Logs under the sweep's parent run (`sweep_run_id`, or the folder's, found or created)
    every job on disk that the store lacks, holds only half (a RUNNING run of a killed
    driver), holds twice, or holds with another result (`summary_sha256` differs: a rerun),
    replacing the old runs: so whatever moment an earlier driver died at, the store ends
    with one run per job, and a job it already holds is not logged again. Never raises; a
    store error warns once (`TrackingWarning`) and returns None. `retry` tries a store that
    failed recently anyway (the sweep's last chance to log). Returns sync_sweep's report."""
    uri = resolve_tracking_uri(tracking_uri)
    if retry:
        _down_until.pop(uri, None)
    if _skipping(uri):
        return None
    sweep_dir = Path(sweep_dir)
    try:
        with _library_warnings_silenced():
            if sweep_run_id is None:
                sweep_run_id = _ensure_parent(uri, sweep_dir, sweep_name)[0]
            return _sync(uri, sweep_dir, sweep_name, parent=sweep_run_id)
    except Exception as exc:  # noqa: BLE001 - tracking must never fail the sweep
        _store_down(uri, exc)
        return None


def _sync(uri: str, sweep_dir: Path, sweep_name: str | None,
          parent: str | None = None) -> dict[str, Any]:
    created = False
    if parent is None:
        parent, created = _ensure_parent(uri, sweep_dir, sweep_name, mark_running=False)
    client = _client(uri)
    experiment_id, _ = _parent_info(client, parent)
    runs_of: dict[str | None, list[Any]] = {}
    for run in _children(client, experiment_id, parent):
        runs_of.setdefault(run.data.tags.get("job_id"), []).append(run)

    def held(job_id: str, status: str, digest: str | None = None) -> Any | None:
        """The job's run if the store holds exactly one, closed as `status`, with this
        result (runs logged before the digest tag existed count as holding it)."""
        runs = runs_of.get(job_id, [])
        if len(runs) != 1:
            return None
        run = runs[0]
        if run.info.status != status.upper() or run.data.tags.get("status") != status:
            return None
        if digest is not None and run.data.tags.get(DIGEST_TAG, digest) != digest:
            return None
        return run

    logged, already = [], []
    for job_id, parquet, spec, error in failed_jobs(sweep_dir):
        if held(job_id, "failed") is not None:
            already.append(job_id)
            (parquet.parent / PENDING_MARKER).unlink(missing_ok=True)
            continue
        run_id = _log_job_strict(uri, parent, job_id, spec, None, parquet, error)
        _mark_logged(parquet.parent, uri, run_id, parent)
        logged.append(job_id)
    for job_id, parquet, summary in finished_jobs(sweep_dir):
        run = held(job_id, "finished", summary_digest(parquet.parent))
        if run is not None:
            already.append(job_id)
            if not (parquet.parent / DONE_MARKER).is_file() or (
                    parquet.parent / PENDING_MARKER).is_file():
                _mark_logged(parquet.parent, uri, run.info.run_id, parent)
            continue
        spec = summary.get("spec") or {}
        run_id = _log_job_strict(uri, parent, job_id, spec, summary, parquet)
        _mark_logged(parquet.parent, uri, run_id, parent)
        logged.append(job_id)
    _down_until.pop(uri, None)  # the store works again
    outputs = _log_outputs(client, parent, sweep_dir)
    if created:  # a parent made by sync closes; one of a running sweep stays as it is
        client.set_terminated(parent, "FINISHED")
    return {"tracking_uri": redact(uri), "parent_run_id": parent, "logged": logged,
            "already": already, "outputs": outputs}


def ui_command(tracking_uri: str | None, host: str = "127.0.0.1", port: int = 5000) -> list[str]:
    """The `mlflow ui` command line for the store (loopback by default)."""
    import sys

    uri = resolve_tracking_uri(tracking_uri)
    return [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
            "--host", host, "--port", str(int(port))]


def ui_url(tracking_uri: str | None, host: str = "127.0.0.1", port: int = 5000) -> str:
    """The UI's address of the fleetpipe experiment's runs table (the UI's home page when
    the store has no such experiment yet or cannot be read). `workflowType` makes MLflow
    3.18's UI show the machine-learning pages instead of its GenAI onboarding."""
    base = f"http://{host}:{int(port)}/"
    query = f"?workflowType={UI_WORKFLOW}"
    uri = resolve_tracking_uri(tracking_uri)
    if probe_store(uri) is not None or (_sqlite_path(uri) and not _sqlite_path(uri).exists()):
        return base + "#/" + query
    try:
        with _library_warnings_silenced():
            client = _client(uri)
            experiment = client.get_experiment_by_name(EXPERIMENT_NAME)
            if experiment is None:
                return base + "#/" + query
            for key, value in EXPERIMENT_TAGS.items():  # stores made by older versions
                if experiment.tags.get(key) != value:
                    client.set_experiment_tag(experiment.experiment_id, key, value)
    except Exception:  # noqa: BLE001 - the link is a convenience; the UI reports errors
        return base + "#/" + query
    return f"{base}#/experiments/{experiment.experiment_id}/runs{query}"


def _reset_for_tests() -> None:
    """Forget cached clients and failed stores (tests use many stores in one process)."""
    _down_until.clear()
    _warned.clear()
    _clients.clear()
    _parents.clear()
