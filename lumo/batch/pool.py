"""The local pool: `--workers N` worker processes of the batch's own, each running one
fit at a time, a fresh one taking over from one that crashed or ran past its timeout.
"""

from __future__ import annotations

import select
import time
from collections import deque
from collections.abc import Callable, Generator

from lumo.batch.records import BatchError, FitOutcome, Task
from lumo.batch.worker import Worker


def run_local(tasks: list[Task], workers: int, init: dict,
              stopped: Callable[[], bool]) -> Generator[FitOutcome, None, None]:
    """Run `tasks` on `workers` worker processes set up with `init`; yield their outcomes
    as the fits end, return once `stopped()` says the batch was asked to stop, and stop
    the workers when closed."""
    queue = deque(tasks)
    pool: list[Worker] = []

    def start(worker: Worker | None) -> Worker:
        """Give `worker` (or a new one, if it is gone) the next fit."""
        for _ in range(3):
            try:
                if worker is None or worker.dead:
                    worker = Worker(init)
                worker.submit(queue[0])
                queue.popleft()
                return worker
            except OSError:  # it died between two fits: not that fit's fault
                if worker is not None:
                    worker.kill()
                worker = None
        raise BatchError("worker processes die as soon as they start; see --debug")

    try:
        for _ in range(min(workers, len(queue))):
            pool.append(start(None))
        while pool and not stopped():
            readable = select.select([w.from_worker for w in pool], [], [], 0.2)[0]
            now = time.monotonic()
            for worker in list(pool):
                if worker.from_worker in readable:
                    outcome = worker.receive()
                elif worker.overdue(now):
                    outcome = worker.expire()
                else:
                    continue
                if outcome is None:
                    continue
                pool.remove(worker)
                yield outcome
                if stopped():
                    pool.append(worker)
                    return
                if queue:
                    pool.append(start(worker))
                else:
                    worker.stop()
    finally:
        for worker in pool:
            worker.kill()
