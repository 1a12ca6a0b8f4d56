"""The run's progress bar (rich), on a terminal or in a notebook only."""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["Progress"]


class Progress:
    """A rich progress bar (or nothing), yielding an ``advance(n)`` callable.

    Only on a terminal or in a notebook: elsewhere (a log file, a pipe, CI) a transient bar
    would leave an empty line per run.
    """

    def __init__(self, enabled: bool, description: str, total: int, completed: int = 0) -> None:
        self.enabled, self.description, self.total = enabled, description, total
        self.completed = completed

    def __enter__(self) -> Callable[[int], None]:
        if self.enabled:
            from rich.console import Console

            console = Console()
            self.enabled = console.is_terminal or console.is_jupyter
        if not self.enabled:
            return lambda n: None
        from rich.progress import Progress as Bar

        self._bar = Bar(transient=True, console=console)
        self._bar.__enter__()
        task_id = self._bar.add_task(self.description, total=self.total, completed=self.completed)
        return lambda n: self._bar.advance(task_id, n)

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self._bar.__exit__(*exc)
