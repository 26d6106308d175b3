"""Progress bars for the evaluation's long steps (rich, on stderr so stdout keeps the JSON line).

Usage::

    progress = Progress(enabled=True)
    with progress.task("retargeting animations", total=len(files)) as advance:
        for f in files:
            ...
            advance()              # or advance(n), or advance(completed=k) to set the position
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TaskProgressColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as RichProgress

Advance = Callable[..., None]


class Progress:
    def __init__(self, enabled: bool = True, console: Console | None = None) -> None:
        self.enabled = enabled
        self.console = console or Console(stderr=True)

    @contextmanager
    def task(self, description: str, total: float | None) -> Iterator[Advance]:
        if not self.enabled:
            yield lambda *args, **kwargs: None
            return
        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TaskProgressColumn(),
                   TimeElapsedColumn())
        with RichProgress(*columns, console=self.console, transient=False) as bar:
            task = bar.add_task(description, total=total)

            def advance(step: float = 1, *, completed: float | None = None, description: str | None = None) -> None:
                if completed is not None:
                    bar.update(task, completed=completed, description=description or bar.tasks[0].description)
                else:
                    bar.update(task, advance=step, description=description or bar.tasks[0].description)

            yield advance
            if total is not None:
                bar.update(task, completed=total)


SILENT = Progress(enabled=False)
