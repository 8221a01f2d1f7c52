"""Batch fitting: many fits, each in a worker process, resumable (`lumo batch`)."""

from lumo.batch.runner import FAILED, BatchError, BatchReport, run_batch

__all__ = ["FAILED", "BatchError", "BatchReport", "run_batch"]
