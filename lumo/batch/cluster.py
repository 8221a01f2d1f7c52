"""Running the fits on an existing Dask distributed cluster: each fit is a Dask task, and
each Dask worker thread runs its fits in a worker process of lumo's own, so that a
crash costs one fit and not the Dask worker (nor the other fits it runs).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import uuid
from collections.abc import Callable, Generator

from lumo.batch.records import FitOutcome, Task, one_line
from lumo.batch.worker import Worker

_thread = threading.local()


def _dask_fit(task: Task, init: dict, threads_per_host: dict[str, int]) -> FitOutcome:
    """A Dask task: run one fit in this worker thread's own worker process."""
    from urllib.parse import urlsplit

    from distributed import get_worker

    host = urlsplit(get_worker().address).hostname
    if host is not None and init.get("threads") is None and threads_per_host.get(host):
        init = {**init, "threads": max(1, (os.cpu_count() or 1) // threads_per_host[host])}
    worker: Worker | None = getattr(_thread, "worker", None)
    if worker is None or worker.dead or worker.init != init or worker.process.poll() is not None:
        if worker is not None:
            worker.kill()
        # Kept per thread: Linux kills it when the thread that started it ends.
        worker = _thread.worker = Worker(init)
    try:
        return worker.run(task)
    except OSError:  # it died between two fits: run this one in a fresh worker
        worker.kill()
        worker = _thread.worker = Worker(init)
        return worker.run(task)


# How often, in seconds, a batch on a cluster looks at its workers while no fit ends.
WATCH_SECONDS = 2.0


def _workers(client) -> dict:
    """The cluster's workers, by address, with what the scheduler says of each."""
    try:
        return client.scheduler_info(n_workers=-1)["workers"]
    except TypeError:  # distributed before 2025.4 lists every worker unasked
        return client.scheduler_info()["workers"]


def _watch(client, known: set[str], say: Callable[[str], None]) -> set[str]:
    """The cluster's workers now, having said which of `known` left and which joined:
    Dask runs a lost worker's fits again on the others, and the batch waits meanwhile
    (with no worker left, until one joins)."""
    now = set(_workers(client))
    for address in sorted(known - now):
        say(f"a Dask worker left ({address}): its fits run again on the {len(now)} left"
            if now else f"a Dask worker left ({address}) and none is left: the batch waits "
            f"for one to join (Ctrl-C stops it; the same command resumes it)")
    for address in sorted(now - known):
        say(f"a Dask worker joined ({address}): {len(now)} now")
    return now


def run_dask(tasks: list[Task], client, init: dict, stopped: Callable[[], bool],
             say: Callable[[str], None] | None = None) -> Generator[FitOutcome, None, None]:
    """Run `tasks` on the cluster of `client`, each Dask worker's processes set up with
    `init`; yield their outcomes as the fits end, return once `stopped()` says the batch
    was asked to stop, and cancel the fits not yet done when closed. While no fit ends,
    `say` is told of the workers that leave or join (`_watch`)."""
    from urllib.parse import urlsplit

    pending: dict = {}
    try:
        threads: dict[str, int] = {}
        workers = _workers(client)
        known, watched = set(workers), time.monotonic()
        for address_, info in workers.items():
            host = urlsplit(address_).hostname
            threads[host] = threads.get(host, 0) + int(info.get("nthreads", 1))
        token = uuid.uuid4().hex[:8]
        for i, task in enumerate(tasks):
            future = client.submit(_dask_fit, task, init, threads, key=f"lumo-fit-{token}-{i}",
                                   pure=False, retries=0)
            pending[future] = task
        while pending and not stopped():
            done = [f for f in pending if f.done()]
            if not done:
                if say is not None and time.monotonic() - watched >= WATCH_SECONDS:
                    known, watched = _watch(client, known, say), time.monotonic()
                time.sleep(0.1)
                continue
            for future in done:
                task = pending.pop(future)
                yield _dask_outcome(future, task)
                if stopped():
                    return
    finally:
        with contextlib.suppress(Exception):
            client.cancel(list(pending))  # fits in flight finish on the cluster, unused


def _dask_outcome(future, task: Task) -> FitOutcome:
    if future.status == "finished":
        return future.result()
    if future.status == "error":
        exc = future.exception()
        if type(exc).__name__ == "KilledWorker":
            return FitOutcome(task.name, "crashed",
                              error=f"every Dask worker that ran it died: {one_line(exc)}")
        return FitOutcome(task.name, "error", error=f"on the Dask cluster: {one_line(exc)}")
    return FitOutcome(task.name, "crashed", error=f"the Dask cluster reports it {future.status}")
