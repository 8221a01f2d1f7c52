"""Many fits at once (`lumo batch`): `run_batch` collects the fits, decides which to run
and which are finished, runs them on local worker processes or on a Dask cluster,
writes each outcome as it comes and the summary, and reports.

- **Stopping is clean.** SIGINT and SIGTERM ask the batch to stop between two results:
  it stops its workers (the fits in flight run again next time), writes the summary,
  and exits with 128 + the signal's number.
- **Running again resumes.** A fit is skipped when its `result.json` holds a status
  other than a failure and its `fit.json` matches its definition; failures and changed
  fits run again; `force` runs everything again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import pathlib
import signal
import threading
from collections.abc import Iterable
from typing import Any

from lumo.batch.cluster import run_dask
from lumo.batch.display import Display
from lumo.batch.pool import run_local
from lumo.batch.records import FAILED, BatchError, FitOutcome, Task
from lumo.batch.results import (
    Summary,
    clean_temporaries,
    hold_lock,
    jsonable,
    pending_row,
    summary_row,
    write_outcome,
)
from lumo.fitting.shards import connect
from lumo.fitting.suite import Case, collect_cases

__all__ = ["DEFAULT_FIT_FUNCTION", "EXIT_FAILED", "FAILED", "BatchError", "BatchReport",
           "FitOutcome", "run_batch"]

DEFAULT_FIT_FUNCTION = "lumo.fitting.run:fit"
EXIT_FAILED = 1


@dataclasses.dataclass(frozen=True)
class BatchReport:
    """What a batch did.

    Attributes:
        output: the results folder.
        rows: the summary's rows, one per fit, in the batch's order.
        ran: the fits run this time; skipped: those finished before.
        interrupted: the signal that stopped the batch (`SIGINT`, `SIGTERM`), or None.
    """

    output: pathlib.Path
    rows: tuple[dict[str, Any], ...]
    ran: tuple[str, ...]
    skipped: tuple[str, ...]
    interrupted: str | None = None

    @property
    def failed(self) -> tuple[str, ...]:
        return tuple(r["fit"] for r in self.rows if r["status"] in FAILED)

    @property
    def exit_code(self) -> int:
        """128 + the signal for an interrupted batch, 1 if a fit failed, else 0."""
        if self.interrupted:
            return 128 + signal.Signals[self.interrupted].value
        return EXIT_FAILED if self.failed else 0


def run_batch(fits: Iterable, output, *, workers: int = 1, scheduler: str | None = None,
              force: bool = False, timeout: float | None = None, variant: str | None = None,
              quiet: bool = False, fit_function: str = DEFAULT_FIT_FUNCTION,
              console=None) -> BatchReport:
    """Run every fit of `fits`, writing one folder per fit and a summary under `output`.

    Arguments:
        fits: fit files, suite files and directories of them, or `lumo.fitting.suite.Case`s.
        output: the results folder (created if missing).
        workers: local worker processes (ignored with `scheduler`).
        scheduler: the address of a Dask distributed scheduler (`tcp://host:8786`) to
            run the fits on instead; lumo must be installed on its workers, and the
            scenes and target images must be at the same paths there.
        force: run the fits already finished again.
        timeout: seconds a fit may take before its worker is stopped (status `timeout`).
        variant: the Mitsuba variant every worker sets (default: `$LUMO_VARIANT`, else
            `llvm_ad_rgb`).
        quiet: no progress display.
        fit_function: `module:name` of the function a worker calls with each `FitSpec`
            (`lumo.fitting.run.fit`'s signature); for tests and experiments.

    Returns:
        A `BatchReport`; a fit that failed says so in its row, never as an exception.

    Raises:
        SpecError, SuiteError: a fit or suite file is invalid (before anything runs).
        BackendError: an unknown variant.
        BatchError: bad options, `output` in use by another batch, no scheduler.
    """
    from lumo.render import backend

    fits = list(fits)
    cases = [f for f in fits if isinstance(f, Case)]
    paths = [f for f in fits if not isinstance(f, Case)]
    cases += collect_cases(paths) if paths else []
    by_name = {c.name: c for c in cases}
    if len(by_name) != len(cases):
        raise BatchError("two fits of the batch have the same name")
    if workers < 1:
        raise BatchError(f"--workers: expected 1 or more, got {workers}")
    if timeout is not None and not timeout > 0:
        raise BatchError(f"--timeout: expected a number of seconds > 0, got {timeout}")
    if ":" not in fit_function:
        raise BatchError(f"fit_function: expected 'module:name', got {fit_function!r}")
    variant = backend.resolve_variant(variant)
    output = pathlib.Path(output)

    with contextlib.ExitStack() as stack:
        client = stack.enter_context(connect(scheduler)) if scheduler else None
        stack.enter_context(hold_lock(output))
        rows: dict[str, dict[str, Any]] = {}
        todo, skipped, changed = [], [], 0
        for case in cases:
            folder = output / case.name
            clean_temporaries(folder)
            state, row = _finished(folder, case)
            if state == "finished" and row is not None and not force:
                rows[case.name] = row
                skipped.append(case.name)
                continue
            if state == "changed":
                changed += 1
            rows[case.name] = pending_row(case)
            todo.append(case)
        clean_temporaries(output)
        summary = Summary(output, [c.name for c in cases], rows)
        summary.write()

        display = Display(len(todo), quiet=quiet, console=console)
        display.announce(len(cases), len(skipped), changed, output)
        tasks = [Task(c.name, c.spec, fit_function, timeout) for c in todo]
        signals = _Signals()
        if client is not None:
            init: dict[str, Any] = {"variant": variant, "threads": None}
            outcomes = run_dask(tasks, client, init, signals.stopped, say=display.say)
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            init = {"variant": variant, "threads": threads}
            outcomes = run_local(tasks, workers, init, signals.stopped)
        ran = []
        with signals, display, contextlib.closing(outcomes):
            for outcome in outcomes:
                case = by_name[outcome.name]
                rows[case.name] = write_outcome(output / case.name, case, outcome)
                ran.append(case.name)
                summary.write(throttle=True)
                display.done(outcome)
                if signals.stopped():
                    break
        summary.write()
    report = BatchReport(output, tuple(rows[c.name] for c in cases), tuple(ran),
                         tuple(skipped), signals.received)
    display.close(report)
    return report


def _finished(folder: pathlib.Path, case: Case) -> tuple[str, dict | None]:
    """`("finished", row)` for a fit done with this definition, else `("changed", None)`
    when it was done with another one, or `("todo", None)`."""
    try:
        result = json.loads((folder / "result.json").read_text())
        record = json.loads((folder / "fit.json").read_text())
    except (OSError, ValueError):
        return "todo", None
    if not isinstance(result, dict) or not isinstance(record, dict):
        return "todo", None
    if result.get("status") in FAILED or not isinstance(result.get("status"), str):
        return "todo", None
    if record.get("definition") != jsonable(case.definition):
        return "changed", None
    return "finished", summary_row(case.name, result)


class _Signals:
    """While a batch runs, SIGINT and SIGTERM ask it to stop between two results rather
    than interrupt whatever it is doing (writing a result, say); a second SIGINT
    interrupts at once."""

    def __init__(self):
        self.received: str | None = None
        self._saved: dict = {}

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._saved[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.received == "SIGINT" and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.received = signal.Signals(signum).name

    def stopped(self) -> bool:
        return self.received is not None

    def __exit__(self, *exc) -> None:
        for s, handler in self._saved.items():
            signal.signal(s, handler)
