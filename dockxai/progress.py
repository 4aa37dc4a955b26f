"""Progress bars for long work: rich, on stderr, silenced by --quiet."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

LOG_WIDTH = 200
"""Columns of a bar's line when stderr is a pipe or log, where rich's 80 cut its counts and times."""

stderr_console = Console(stderr=True)
"""Where progress and warnings go; results go to stdout."""
if not stderr_console.is_terminal:
    stderr_console.width = max(stderr_console.width, LOG_WIDTH)


_waiting = None
"""The spinner of `stage_started` while it shows, stopped when the stage's first bar opens."""


@contextmanager
def stage_started(command: str, *, quiet: bool = False) -> Iterator[None]:
    """Show from a stage's first second that it runs: a spinner on stderr naming it, until the
    stage's first progress bar takes its place. It leaves no line behind, so that a failure stays
    one line; on a pipe or log (where bars print once, when done) and when `quiet`, nothing."""
    global _waiting
    if quiet or not stderr_console.is_terminal:
        yield
        return
    _waiting = stderr_console.status(f"dockxai {command}: reading its inputs")
    _waiting.start()
    try:
        yield
    finally:
        _end_waiting()


def _end_waiting() -> None:
    global _waiting
    if _waiting is not None:
        _waiting.stop()
        _waiting = None


def progress_bar(*, quiet: bool = False) -> Progress:
    """A progress bar on stderr (use as a context manager); `quiet` makes it silent."""
    _end_waiting()  # rich shows one live display at a time: the bar takes over from the spinner
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=stderr_console,
        disable=quiet,
        transient=False,
    )
