"""Progress of long commands on stderr: rich's bar on a terminal; elsewhere (a log file, CI, `nohup`) a plain line
per task every `every_s` seconds and one when it is done, where a bar would show nothing until the command ends."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.progress import Progress, ProgressColumn, TaskID

EVERY_S = 60.0


class LoggedProgress(Progress):
    """A rich `Progress` that, on a console which is not a terminal, reports its tasks as lines instead of a bar.
    A task that finishes before its first report says nothing: a short run needs no log line."""

    def __init__(self, *columns: str | ProgressColumn, transient: bool = True, every_s: float = EVERY_S,
                 console: Console | None = None, get_time: Callable[[], float] | None = None) -> None:
        console = console or Console(stderr=True)
        super().__init__(*columns, console=console, transient=transient, get_time=get_time,
                         disable=not console.is_terminal)
        self.every_s = every_s
        self._began: dict[TaskID, float] = {}  # when each task began what it describes
        self._said: dict[TaskID, float] = {}  # when each task last reported a line (its beginning until it has)
        self._closed: set[TaskID] = set()  # the tasks that are done

    def add_task(self, description: str, start: bool = True, total: float | None = 100.0, completed: int = 0,
                 visible: bool = True, **fields: Any) -> TaskID:
        task = super().add_task(description, start, total, completed, visible, **fields)
        self._began[task] = self._said[task] = self.get_time()
        return task

    def update(self, task_id: TaskID, **changes: Any) -> None:
        """As rich's; a new description starts a new stretch of work (`funcanon bench tables`: the data sets, the
        trainings, the episodes), which reports as a task of its own."""
        if changes.get("description") not in (None, self._tasks[task_id].description):
            self._began[task_id] = self._said[task_id] = self.get_time()
            self._closed.discard(task_id)
        super().update(task_id, **changes)
        self._report(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._report(task_id)

    def _report(self, task_id: TaskID) -> None:
        if not self.disable or task_id in self._closed:  # the bar shows it, or the task has said it is done
            return
        task, now = self._tasks[task_id], self.get_time()
        if task.total is not None and task.completed >= task.total:
            self._closed.add(task_id)
            if self._said[task_id] == self._began[task_id]:  # it has said nothing
                return
        elif now - self._said[task_id] < self.every_s:
            return
        done = f"{task.completed:g}" + (f"/{task.total:g} ({task.completed / max(task.total, 1e-9):.0%})"
                                        if task.total is not None else "")
        fields = "".join(f", {k} {v}" for k, v in task.fields.items())
        self.console.print(f"{task.description}: {done}{fields}, {now - self._began[task_id]:.0f} s", markup=False,
                           highlight=False, soft_wrap=True)
        self._said[task_id] = now
