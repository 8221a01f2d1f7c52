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


class _Future:
    """Done after `polls` looks."""

    status = "finished"

    def __init__(self, name: str, polls: int):
        self.name, self.polls = name, polls

    def done(self) -> bool:
        self.polls -= 1
        return self.polls < 0

    def result(self) -> FitOutcome:
        return FitOutcome(self.name, "successful", seconds=1.0)


class _Client:
    """A cluster of two workers, one of which leaves once the fits are submitted."""

    def __init__(self):
        self.workers = {"tcp://10.0.0.1:1": {"nthreads": 1}, "tcp://10.0.0.2:1": {"nthreads": 1}}
        self.submitted = 0

    def scheduler_info(self, n_workers=-1):
        if self.submitted:
            self.workers.pop("tcp://10.0.0.2:1", None)
        return {"workers": dict(self.workers)}

    def submit(self, function, task, *args, **kwargs):
        self.submitted += 1
        return _Future(task.name, polls=3)

    def cancel(self, futures):
        pass


def test_a_batch_on_a_cluster_says_when_a_worker_leaves(monkeypatch):
    from lumo.batch import cluster
    from lumo.batch.records import Task

    monkeypatch.setattr(cluster, "WATCH_SECONDS", 0.0)
    said: list[str] = []
    outcomes = list(cluster.run_dask([Task("suite/a", None, None, None)], _Client(), {},
                                     lambda: False, say=said.append))
    assert [o.name for o in outcomes] == ["suite/a"]
    assert said[0] == "a Dask worker left (tcp://10.0.0.2:1): its fits run again on the 1 left"
