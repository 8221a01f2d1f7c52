"""The batch's progress display: its ETA is the fits left times the batch's wall
seconds per fit ended so far (every worker's fits: their throughput), none before the
first ends, and it is what the bar shows."""

from __future__ import annotations

import io

from rich.console import Console

from lumo.batch.display import Display
from lumo.batch.records import FitOutcome


def test_the_eta_is_the_fits_left_at_the_batchs_pace():
    now = [100.0]
    display = Display(4, quiet=False, console=Console(file=io.StringIO(), width=120),
                      clock=lambda: now[0])
    with display:
        assert display.eta() == "-"
        now[0] = 110.0  # one fit ended after 10 s of the batch: 3 left at 10 s each
        display.done(FitOutcome("suite/a", "crashed", error="x", seconds=10.0))
        assert display.eta() == "0:00:30"
        now[0] = 112.0  # two workers: the second ended 2 s later; 2 left at 6 s each
        display.done(FitOutcome("suite/b", "crashed", error="x", seconds=12.0))
        assert display.eta() == "0:00:12"
        assert display.progress is not None
        task = display.progress.tasks[0]
        assert task.fields["eta"] == "0:00:12"
