"""Progress on stderr for commands that take longer than a moment.

:func:`progress` shows a spinner with the elapsed time (and, when the amount of work is
known, a bar with the estimated time left) on stderr while a block runs.  It shows nothing
when stderr is not a terminal or the command prints ``--json``, so logs and pipes stay clean.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from gcs.cli.common import err_console


class Step:
    """What a running block reports: ``advance(n)`` work done, ``say(text)`` what it does;
    ``done()`` removes the display before the block ends (e.g. before a live view starts)."""

    def __init__(
        self,
        advance: Callable[[float], None],
        say: Callable[[str], None],
        done: Callable[[], None] = lambda: None,
    ) -> None:
        self.advance = advance
        self.say = say
        self.done = done


@contextmanager
def progress(
    description: str, total: float | None = None, *, enabled: bool = True
) -> Iterator[Step]:
    """A spinner (``total`` None) or a bar with ETA around the block (module docstring)."""
    if not enabled or not err_console.is_terminal:
        yield Step(lambda n=1.0: None, lambda text: None)
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = [SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn()]
    if total is not None:
        columns += [BarColumn(), MofNCompleteColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    with Progress(*columns, console=err_console, transient=True, refresh_per_second=4) as bar:
        task = bar.add_task(description, total=total)
        yield Step(
            lambda n=1.0: bar.advance(task, n),
            lambda text: bar.update(task, description=f"{description}: {text}"),
            bar.stop,
        )
