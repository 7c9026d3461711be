"""What a sweep shows while it runs: the header (what it will do, where its outputs go
and where it logs) and the progress display (a rich bar on a terminal, else one line per
finished job)."""

from __future__ import annotations

import time
from typing import Any

from pipeline.run.planning import SweepPlan


class Progress:
    """A rich bar with done/failed/running counts and ETA on a terminal; else one line per
    finished job (logs, CI)."""

    def __init__(self, console: Any, total: int, label: str, live: bool | None) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.console, self.total, self.finished = console, total, 0
        self.started = time.perf_counter()
        self.live = console.is_terminal if live is None else live
        self.bar = None
        if self.live:
            self.bar = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("[green]done {task.fields[done]}[/] [red]failed {task.fields[failed]}"
                           "[/] [cyan]running {task.fields[running]}[/]"),
                TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                console=console)
            self.task = self.bar.add_task(label, total=total, done=0, failed=0, running=0)
            self.bar.start()

    def update(self, done: int, failed: int, running: int, message: str | None = None) -> None:
        finished = done + failed
        if self.bar is not None:
            self.bar.update(self.task, completed=finished, done=done, failed=failed,
                            running=running)
            if message:
                self.bar.console.print(message)
        elif message:
            elapsed = time.perf_counter() - self.started
            eta = elapsed / finished * (self.total - finished) if finished else float("nan")
            self.console.print(f"[{finished}/{self.total}] {message} (done {done}, failed "
                               f"{failed}, running {running}, eta {eta:.0f} s)",
                               highlight=False, soft_wrap=True)

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def print_header(console: Any, plan: SweepPlan, selected: int, skipped: int, to_run: int,
                 address: str | None, tracking_uri: str | None, tracking: bool) -> None:
    """What the sweep is about to do (`selected` jobs, `skipped` of them already done,
    `to_run` to run), where its outputs go and where it logs."""
    from pipeline.run.tracking import redact, resolve_tracking_uri

    name = plan.loaded.name + (f" stage {plan.stage}" if plan.stage else "") + (
        f" --only {' --only '.join(plan.only)} ({selected} of {plan.candidates})"
        if plan.only else "")
    store = redact(resolve_tracking_uri(tracking_uri)) if tracking else "off (--no-tracking)"
    where = "a local Ray on 127.0.0.1" if address is None else f"the Ray cluster at {address}"
    console.print(f"[bold]sweep {name}[/]: {selected} jobs, {skipped} already done, "
                  f"{to_run} to run", highlight=False, soft_wrap=True)
    for label, value in (("folder", plan.folder.root.resolve()), ("MLflow", store),
                         ("runs on", where)):
        console.print(f"  {label:8} {value}", highlight=False, soft_wrap=True)
