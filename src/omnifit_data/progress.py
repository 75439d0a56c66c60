"""Progress of long jobs: a live bar on a terminal, plain lines in a log.

:func:`progress` yields ``advance(n)``. On a terminal it draws a rich bar with ETA; when the
stream is not a terminal (a pipe, a log file, a batch job) it prints one plain line when the job
starts, then at least every ``interval`` seconds (10 by default, from a timer thread, so a line
appears even while one item takes long) and when it ends::

    progress smoke -> data/smoke: 2/4 samples (50.0%), 0.41 samples/s, elapsed 4.9 s, ETA 4.9 s
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import IO

__all__ = ["progress", "format_seconds", "progress_line"]


def format_seconds(s: float) -> str:
    """``"4.9 s"``, ``"3 min 12 s"``, ``"2 h 05 min"``."""
    if s < 60:
        return f"{s:.1f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


def progress_line(label: str, done: int, total: int, unit: str, elapsed: float, done_this_run: int) -> str:
    """One plain progress line (rate and ETA from the items done in this run)."""
    pct = 100.0 * done / total if total else 100.0
    rate = done_this_run / elapsed if elapsed > 0 else 0.0
    eta = format_seconds((total - done) / rate) if rate > 0 and done < total else ("0.0 s" if done >= total else "unknown")
    return (f"progress {label}: {done}/{total} {unit} ({pct:.1f}%), {rate:.3g} {unit}/s, "
            f"elapsed {format_seconds(elapsed)}, ETA {eta}")


@contextlib.contextmanager
def progress(total: int, completed: int = 0, label: str = "", unit: str = "samples", enabled: bool = True,
             interval: float = 10.0, stream: IO[str] | None = None) -> Iterator[Callable[[int], None]]:
    """Show the progress of ``total`` items (``completed`` already done); yields ``advance(n)``."""
    if not enabled:
        yield lambda n: None
        return
    stream = sys.stdout if stream is None else stream
    if getattr(stream, "isatty", lambda: False)():
        with _rich_bar(total, completed, label, unit) as adv:
            yield adv
        return
    state = {"done": completed}
    lock = threading.Lock()
    t0 = time.perf_counter()

    def emit() -> None:
        with lock:
            d = state["done"]
        print(progress_line(label, d, total, unit, time.perf_counter() - t0, d - completed), file=stream, flush=True)

    def advance(n: int) -> None:
        with lock:
            state["done"] += int(n)

    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(interval):
            emit()

    emit()
    th = threading.Thread(target=beat, daemon=True, name="omnifit-progress")
    th.start()
    try:
        yield advance
    finally:
        stop.set()
        th.join()
        emit()


@contextlib.contextmanager
def _rich_bar(total: int, completed: int, label: str, unit: str) -> Iterator[Callable[[int], None]]:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*cols) as prog:
        task = prog.add_task(label, total=total, completed=completed)
        yield lambda n: prog.advance(task, n)
