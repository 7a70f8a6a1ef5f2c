"""Progress on a console that is not a terminal: a line every so often and when done, none for a short task;
on a terminal, rich's bar alone."""

from __future__ import annotations

import io

from rich.console import Console

from funcanon.progress import LoggedProgress


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def lines(out: io.StringIO) -> list[str]:
    return [line for line in out.getvalue().splitlines() if line]


def test_a_log_gets_a_line_every_so_often_and_one_at_the_end() -> None:
    out, clock = io.StringIO(), Clock()
    with LoggedProgress(console=Console(file=out, force_terminal=False), every_s=60, get_time=clock) as bar:
        job = bar.add_task("episodes", total=10)
        for _ in range(10):
            clock.now += 25  # a report at 50 s is not due; at 75 s it is; then at 150 and 225 s; the end at 250 s
            bar.advance(job)
        bar.advance(job, 0)  # after the end: nothing more
    assert lines(out) == ["episodes: 3/10 (30%), 75 s", "episodes: 6/10 (60%), 150 s", "episodes: 9/10 (90%), 225 s",
                          "episodes: 10/10 (100%), 250 s"]


def test_a_short_task_says_nothing_and_fields_and_stretches_are_reported() -> None:
    out, clock = io.StringIO(), Clock()
    with LoggedProgress(console=Console(file=out, force_terminal=False), every_s=60, get_time=clock) as bar:
        quick = bar.add_task("quick", total=2)
        bar.advance(quick, 2)
        job = bar.add_task("train", total=None, loss="-")
        clock.now = 70
        bar.update(job, completed=5, loss="0.0100")  # no total yet: a count
        bar.update(job, description="episodes", completed=0, total=4)  # a new stretch begins at 70 s
        clock.now = 200
        bar.update(job, completed=1)
    assert lines(out) == ["train: 5, loss 0.0100, 70 s", "episodes: 1/4 (25%), loss 0.0100, 130 s"]


def test_a_terminal_shows_the_bar_and_no_lines() -> None:
    out, clock = io.StringIO(), Clock()
    with LoggedProgress(console=Console(file=out, force_terminal=True), every_s=0, get_time=clock) as bar:
        job = bar.add_task("episodes", total=3)
        for _ in range(3):
            clock.now += 100
            bar.advance(job)
    assert not bar.disable and "episodes: " not in out.getvalue()
