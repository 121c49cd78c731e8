"""Progress display for runs: a live bar in a terminal, plain log lines otherwise."""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


class RunProgress:
    """A ``progress(event, slot, result)`` callback for :func:`workflows.run_workflow`.

    Use as a context manager. In a terminal it shows one bar over all tasks with the
    latest event; otherwise (CI, pipes) it writes one line per finished task to stderr.
    """

    LOG_EVERY_S = 10.0

    def __init__(self, total: int, title: str, *, console: Console | None = None, live: bool | None = None):
        self.console = console or Console(stderr=True)
        self.live = self.console.is_terminal if live is None else live
        self.total = total
        self.title = title
        self.done = 0
        self._progress = None
        self._task = None
        self._t0 = time.perf_counter()
        self._last_log = -float("inf")

    def __enter__(self) -> RunProgress:
        if self.live:
            self._progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TimeElapsedColumn(), TextColumn("{task.fields[last]}"), console=self.console, transient=False)
            self._progress.start()
            self._task = self._progress.add_task(self.title, total=self.total, last="")
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.stop()

    def __call__(self, event: str, slot, result=None) -> None:
        if event == "started":
            if self._progress is not None:
                self._progress.update(self._task, last=f"running {slot.label}")
            return
        if event == "progress":
            self._task_progress(slot, result)
            return
        self.done += 1
        detail = {
            "done": f"done {slot.label} ({slot.seconds:.2f} s)" if slot.seconds is not None else f"done {slot.label}",
            "cached": f"cached {slot.label}",
            "failed": f"FAILED {slot.label}: {slot.error}",
            "skipped": f"skipped {slot.label} (an input failed)",
        }.get(event, f"{event} {slot.label}")
        if self._progress is not None:
            self._progress.update(self._task, advance=1, last=detail if event != "failed" else f"failed {slot.label}")
            if event == "failed":
                self._progress.console.print(f"[red]{detail}[/red]")
        else:
            elapsed = time.perf_counter() - self._t0
            print(f"[{self.done}/{self.total} {elapsed:6.1f}s] {detail}", file=sys.stderr, flush=True)

    def _task_progress(self, slot, report: dict) -> None:
        """How far a running task is: on the bar's line; as a log line at most every
        ``LOG_EVERY_S`` seconds (and at the end of the task's work) otherwise."""
        text = f"{slot.label} {report['done']}/{report['total']} {report['unit']}"
        if self._progress is not None:
            self._progress.update(self._task, last=text)
            return
        now = time.perf_counter()
        if report["done"] < report["total"] and now - self._last_log < self.LOG_EVERY_S:
            return
        self._last_log = now
        print(f"[{self.done}/{self.total} {now - self._t0:6.1f}s] {text}", file=sys.stderr, flush=True)
