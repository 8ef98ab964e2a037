"""Progress displays that several commands share: the training bars of `train-reference` and
`train-partners`."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, ProgressColumn, TextColumn, TimeRemainingColumn
from rich.text import Text


class _EnvStepsPerSecond(ProgressColumn):
    def render(self, task) -> Text:
        rate = task.completed / task.elapsed if task.elapsed else 0.0
        return Text(f"{rate:,.0f} env steps/s", style="progress.data.speed")


@contextmanager
def training_progress(console: Console) -> Iterator[Callable[[str, int, dict], None]]:
    """A progress bar per training task; yields the `progress(task, total, row)` callback the
    trainers take. Into a log file (no terminal) it also prints a plain line every 10 updates."""
    tasks: dict[str, int] = {}
    last_return: dict[str, str] = {}
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:,.0f} / {task.total:,.0f} env steps"),
        TextColumn("return {task.fields[ret]}"),
        _EnvStepsPerSecond(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console) as bar:

        def progress(task: str, total: int, row: dict) -> None:
            if task not in tasks:
                tasks[task] = bar.add_task(task, total=total, ret="-")
            ret = row["episode_return"]
            if ret == ret:  # not NaN: some episodes ended in this update
                last_return[task] = f"{ret:.1f}"
            if not console.is_terminal and row["update"] % 10 == 0:  # a log file: plain lines
                console.print(
                    f"{task}: update {row['update']}, {row['env_steps']:,} / {total:,} env steps, "
                    f"return {last_return.get(task, '-')}, {row['seconds']:.0f} s",
                    highlight=False,
                    soft_wrap=True,
                )
            bar.update(tasks[task], completed=row["env_steps"], ret=last_return.get(task, "-"))

        yield progress
