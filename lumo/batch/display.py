"""The progress display of a batch: what it will do, a progress bar with an ETA and a
line per fit as it ends, and a closing line.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from lumo.batch.records import FAILED, FitOutcome
from lumo.fitting.result import solve_time

if TYPE_CHECKING:  # rich is imported when a display opens, not with lumo
    from rich.progress import Progress


class Display:
    """A progress bar with an ETA, a line per fit as it ends, and a closing line.

    The ETA is the fits left times the batch's wall seconds per fit ended so far (every
    worker's fits counted: their throughput, not one fit's time), none before the first
    ends; `clock` gives the seconds (`time.monotonic`)."""

    def __init__(self, total: int, *, quiet: bool, console=None,
                 clock: Callable[[], float] = time.monotonic):
        from rich.console import Console

        self.total, self.quiet = total, quiet
        self.console = console or Console()
        self.progress: Progress | None = None
        self.counts: dict[str, int] = {}
        self.clock, self.start, self.ended = clock, clock(), 0

    def announce(self, fits: int, skipped: int, changed: int, output: pathlib.Path) -> None:
        if self.quiet:
            return
        text = f"lumo batch: {fits} fits, {self.total} to run, {skipped} skipped (finished)"
        if changed:
            text += f"; {changed} run again (definition changed)"
        self.console.print(text + f" -> {output}", markup=False, highlight=False)

    def __enter__(self) -> Display:
        if self.quiet or not self.total:
            return self
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self.progress = Progress(TextColumn("fitting"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TextColumn("ETA {task.fields[eta]}"),
                                 TextColumn("{task.fields[counts]}"), console=self.console)
        self.progress.__enter__()
        self.task = self.progress.add_task("fits", total=self.total, counts="", eta="-")
        return self

    def eta(self) -> str:
        """The time the fits left should take, `h:mm:ss`, or `-` before one has ended."""
        if not self.ended:
            return "-"
        left = (self.total - self.ended) * (self.clock() - self.start) / self.ended
        seconds = max(int(round(left)), 0)
        return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"

    def done(self, outcome: FitOutcome) -> None:
        self.counts[outcome.status] = self.counts.get(outcome.status, 0) + 1
        self.ended += 1
        if self.progress is None:
            return
        mark = "x" if outcome.status in FAILED else "+"
        line = f"{mark} {outcome.name}: {outcome.status}"
        if outcome.result is not None:
            errors = [e for e in outcome.result.relative_errors().values() if e is not None]
            line += f", {outcome.result.steps} steps"
            line += f", max rel. error {max(errors):.1e}" if errors else ""
        line += f" ({outcome.seconds:.1f} s"
        if outcome.result is not None:
            line += f"; {solve_time(outcome.result.to_json())}"
        line += ")"
        if outcome.error:
            line += f": {outcome.error}"
        self.progress.console.print(line, markup=False, highlight=False)
        counts = ", ".join(f"{n} {s}" for s, n in sorted(self.counts.items()))
        self.progress.update(self.task, advance=1, counts=counts, eta=self.eta())

    def say(self, text: str) -> None:
        """A line of what happens besides the fits (a Dask worker lost), unless quiet."""
        if self.quiet:
            return
        console = self.progress.console if self.progress is not None else self.console
        console.print(text, markup=False, highlight=False)

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.__exit__(*exc)
            self.progress = None

    def close(self, report) -> None:
        """The closing line, from the batch's `BatchReport`."""
        if self.quiet:
            return
        counts = ", ".join(f"{n} {s}" for s, n in sorted(self.counts.items())) or "none"
        text = f"lumo batch: ran {len(report.ran)} ({counts}), skipped {len(report.skipped)}"
        if report.interrupted:
            text += (f"; stopped by {report.interrupted}: run the same command again to "
                     f"resume")
        if report.failed:
            text += f"; {len(report.failed)} failed (see their result.json and log.txt)"
        self.console.print(text + f"; summary in {report.output / 'summary.md'}", markup=False,
                           highlight=False)

