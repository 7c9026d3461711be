"""The driver's calls into tracking and aggregation (docs/DESIGN.md, "Sweep folder and
hooks"), each one guarded: an exception or warning there is printed as a warning and never
fails a job or the sweep."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

from pipeline.read import report as report_hooks
from pipeline.run import tracking as tracking_hooks
from pipeline.run.manifest import SweepFolder


class Hooks:
    """Calls into pipeline.run.tracking and pipeline.read.aggregate (docs/DESIGN.md, "Sweep folder
    and hooks"); each call is guarded: tracking or aggregation never fails a job."""

    def __init__(self, folder: SweepFolder, name: str, tracking_uri: str | None,
                 tracking: bool, aggregate: bool, warn: Callable[[str], None],
                 note: Callable[[str], None] = print) -> None:
        self.folder, self.uri, self.warn, self.note = folder, tracking_uri, warn, note
        self._start, self._log, self._finish = ((tracking_hooks.start_sweep, tracking_hooks.log_job,
                                                 tracking_hooks.finish_sweep) if tracking
                                                else (None, None, None))
        self._reconcile = tracking_hooks.reconcile_sweep if tracking else None
        self._outputs = tracking_hooks.log_sweep_outputs if tracking else None
        self._aggregate = report_hooks.aggregate_with_report if aggregate else None
        self.run_id: str | None = None
        self.name = name

    def _call(self, fn: Callable | None, *args: Any, **kwargs: Any) -> Any:
        if fn is None:
            return None
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result = fn(*args, **kwargs)
            for w in caught:
                self.warn(f"{fn.__module__}.{fn.__name__}: {w.message}")
            return result
        except Exception as e:  # noqa: BLE001
            self.warn(f"{fn.__module__}.{fn.__name__} failed: {type(e).__name__}: {e}")
            return None

    def start(self, params: dict[str, Any], tags: dict[str, str] | None = None) -> None:
        self.run_id = self._call(self._start, self.uri, self.folder.root, self.name, params,
                                 tags=tags)

    def reconcile(self, retry: bool = False) -> None:
        """Log what the store lacks of the jobs on disk (a driver killed before logging
        them); adopts the parent run when start() could not reach the store."""
        report = self._call(self._reconcile, self.uri, self.run_id, self.folder.root,
                            self.name, retry=retry)
        if report:
            self.run_id = report["parent_run_id"]
            if report["logged"]:
                self.note(f"tracking: logged {len(report['logged'])} job(s) that "
                          f"{report['tracking_uri']} lacked")

    def job_finished(self, job_id: str, spec: dict, summary: dict | None,
                     error: str | None) -> None:
        parquet = self.folder.job_dir(job_id) / "timeseries.parquet"
        self._call(self._log, self.uri, self.run_id, job_id, spec, summary, parquet, error=error)

    def finish(self, status: str, metrics: dict[str, float]) -> None:
        """Attach the tables, figures and report page to the parent run, then close it."""
        self._call(self._outputs, self.uri, self.run_id, self.folder.root)
        self._call(self._finish, self.uri, self.run_id, status, metrics)

    def aggregate(self) -> dict | None:
        return self._call(self._aggregate, self.folder.root)
