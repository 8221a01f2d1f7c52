"""Batch fitting: many fits, each in a worker process, resumable (`lumo batch`).

Modules:
    runner: `run_batch`, which collects the fits, runs those not finished, and reports.
    records: what the modules hand one another (`Task`, `FitOutcome`, `FAILED`).
    results: the results folder, each fit's outcome and the summary.
    worker: the worker processes that run the fits, and the pipes to them.
    pool: the local pool of `--workers N` worker processes.
    cluster: the fits as tasks on an existing Dask distributed cluster.
    display: the progress display, a bar with an ETA and a line per fit.
"""

from lumo.batch.runner import FAILED, BatchError, BatchReport, run_batch

__all__ = ["FAILED", "BatchError", "BatchReport", "run_batch"]
