"""What the batch's modules hand one another: a fit to run (`Task`), how it ended
(`FitOutcome`), the statuses of a failure (`FAILED`), and the error of a batch that
cannot start (`BatchError`). Tasks and outcomes cross the pipes to the worker processes
and the Dask cluster as pickles.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from lumo.errors import LumoError
from lumo.fitting.result import FitResult

FAILED = ("error", "crashed", "timeout")
"""The statuses of a fit that did not run to its end; they run again on the next batch."""


class BatchError(LumoError, ValueError):
    """A batch cannot start: bad options, a results folder in use, no Dask scheduler."""


@dataclasses.dataclass(frozen=True)
class Task:
    """One fit to run: its name (`suite/case`), its `FitSpec`, the `module:name` of the
    function that fits it, and the seconds it may take (None: no limit)."""

    name: str
    spec: Any  # a FitSpec
    fit_function: str
    timeout: float | None


@dataclasses.dataclass(frozen=True)
class FitOutcome:
    """How one fit of a batch ended: its result, or its failure.

    Attributes:
        name: the fit (`suite/case`).
        status: the fit's own status (`successful`, `max_steps_reached`, ...), or one of
            `FAILED`.
        result: the `FitResult`; None for a failure.
        error: one line saying what went wrong, for a failure.
        log: what the fit printed (its stdout and stderr, a segfault's stack).
        seconds: wall-clock time in its worker.
    """

    name: str
    status: str
    result: FitResult | None = None
    error: str | None = None
    log: str = ""
    seconds: float = 0.0


def one_line(exc: BaseException) -> str:
    """An exception as a `FitOutcome.error`: a LumoError's first line as it is, any other
    prefixed with its type."""
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else ""
    return text if isinstance(exc, LumoError) else f"{type(exc).__name__}: {text}".rstrip(": ")
