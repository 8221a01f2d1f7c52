"""Many fits at once: `lumo batch FIT_OR_DIR... -o RESULTS`, on local worker processes or
on an existing Dask distributed cluster, resumable and safe against crashes.

What a batch leaves in RESULTS:

    <suite>/<case>/result.json      the fit's result (`FitResult.save`), or its failure:
                                    status `error`, `crashed` or `timeout` and `error`
    <suite>/<case>/render_i.exr     the final renders and residuals, per target
    <suite>/<case>/fit.json         the fit's definition as it ran (the case merged in)
    <suite>/<case>/log.txt          what the fit printed, where it printed anything
    summary.csv, summary.md         one row per fit: status, cost, values, errors
    .lock                           held while a batch writes here

If this looks like a lot of machinery, here is what it is for:

- **A crash costs one fit.** Every fit runs in a worker process of lumo's own, which
  its parent watches over a pipe: a segfault, a SIGKILL or the kernel's OOM killer ends
  only that process, the parent knows which fit it was running and records it as
  `crashed` with the signal, and a fresh worker takes the next fit. Locally the parent
  is the batch (`--workers N` of them); on Dask each worker thread keeps one, so a
  crash does not take the Dask worker (nor the other fits it runs) with it.
- **Nothing finished is lost.** Only the batch process writes results, each file
  atomically (a temporary file, then a rename), and `result.json` last, after the
  renders; the old `result.json` goes first. So a `result.json` present is complete and
  means its fit is done, whatever moment the batch was stopped at.
- **Stopping is clean.** SIGINT and SIGTERM ask the batch to stop between two results:
  it stops its workers (the fits in flight are run again next time), writes the
  summary, and exits with 128 + the signal's number. Workers die with their parent on
  Linux, even when the parent is killed with SIGKILL.
- **Running again resumes.** A fit is skipped when its `result.json` holds a status
  other than a failure and its `fit.json` matches its definition; failures and changed
  fits run again; `--force` runs everything again.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import json
import math
import os
import pathlib
import pickle
import re
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from lumo.errors import LumoError
from lumo.io import write_json, write_text
from lumo.result import FitResult
from lumo.suite import Case, collect_cases

FAILED = ("error", "crashed", "timeout")
"""The statuses of a fit that did not run to its end; they run again on the next batch."""

DEFAULT_FIT_FUNCTION = "lumo.fitting:fit"
EXIT_FAILED = 1


class BatchError(LumoError, ValueError):
    """A batch cannot start: bad options, a results folder in use, no Dask scheduler."""


@dataclasses.dataclass(frozen=True)
class Outcome:
    """How one fit of a batch ended.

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
        fits: fit files, suite files and directories of them, or `lumo.suite.Case`s.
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
            (`lumo.fitting.fit`'s signature); for tests and experiments.

    Returns:
        A `BatchReport`; a fit that failed says so in its row, never as an exception.

    Raises:
        SpecError, SuiteError: a fit or suite file is invalid (before anything runs).
        BackendError: an unknown variant.
        BatchError: bad options, `output` in use by another batch, no scheduler.
    """
    from lumo import backend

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
        client = stack.enter_context(_connect(scheduler)) if scheduler else None
        stack.enter_context(_lock(output))
        rows: dict[str, dict[str, Any]] = {}
        todo, skipped, changed = [], [], 0
        for case in cases:
            folder = output / case.name
            _clean_temporaries(folder)
            state, row = _finished(folder, case)
            if state == "finished" and not force:
                rows[case.name] = row
                skipped.append(case.name)
                continue
            if state == "changed":
                changed += 1
            rows[case.name] = _pending_row(case)
            todo.append(case)
        _clean_temporaries(output)
        summary = _Summary(output, [c.name for c in cases], rows)
        summary.write()

        display = _Display(len(todo), quiet=quiet, console=console)
        display.announce(len(cases), len(skipped), changed, output)
        tasks = [_Task(c.name, c.spec, fit_function, timeout) for c in todo]
        signals = _Signals()
        if client is not None:
            init = {"variant": variant, "threads": None}
            outcomes = _run_dask(tasks, client, init, signals.stopped)
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            init = {"variant": variant, "threads": threads}
            outcomes = _run_local(tasks, workers, init, signals.stopped)
        ran = []
        with signals, display, contextlib.closing(outcomes):
            for outcome in outcomes:
                case = by_name[outcome.name]
                rows[case.name] = _write(output / case.name, case, outcome)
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


# --------------------------------------------------------------------------------------
# The results folder
# --------------------------------------------------------------------------------------

# The temporary files of lumo.io's atomic writes (`.{stem}.{random}{suffix}`) and ours.
_TEMPORARY = re.compile(r"\.(result|fit|log|summary|render_\d+|residual_\d+)\.[\w-]+"
                        r"\.(json|exr|txt|csv|md)")
_OUTPUTS = ("render_*.exr", "residual_*.exr", "log.txt")


@contextlib.contextmanager
def _lock(output: pathlib.Path):
    """Hold `output/.lock` while a batch writes there; the kernel lets go of it when the
    process ends, however it ends."""
    import fcntl  # POSIX, like the worker processes' pipes and sessions

    output.mkdir(parents=True, exist_ok=True)
    fd = os.open(output / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BatchError(f"{output}: another lumo batch is writing to this folder") from None
        yield
    finally:
        os.close(fd)


def _clean_temporaries(folder: pathlib.Path) -> None:
    """Remove what an atomic write left when its process was killed mid-write."""
    if folder.is_dir():
        for path in folder.iterdir():
            if _TEMPORARY.fullmatch(path.name) and path.is_file():
                path.unlink(missing_ok=True)


def _jsonable(value: Any) -> Any:
    """`value` as it reads back from JSON (TOML's dates become text)."""
    return json.loads(json.dumps(value, default=str))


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
    if record.get("definition") != _jsonable(case.definition):
        return "changed", None
    return "finished", _row(case.name, result)


def _write(folder: pathlib.Path, case: Case, outcome: Outcome) -> dict[str, Any]:
    """Write one fit's files, `result.json` last; return its summary row."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "result.json").unlink(missing_ok=True)  # from here on, not finished
    for pattern in _OUTPUTS:
        for stale in folder.glob(pattern):
            stale.unlink(missing_ok=True)
    write_json(folder / "fit.json", {"fit": case.name, "source": _text(case.spec.source),
                                     "definition": _jsonable(case.definition)})
    if outcome.log.strip():
        write_text(folder / "log.txt", outcome.log)
    if outcome.result is not None:
        outcome.result.save(folder)
        data = outcome.result.to_json()
    else:
        data = _failure_json(case, outcome)
        write_json(folder / "result.json", data)
    return _row(case.name, data)


def _text(value: Any) -> str | None:
    return None if value is None else str(value)


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _failure_json(case: Case, outcome: Outcome) -> dict[str, Any]:
    """A failed fit's `result.json`: `result.json`'s fields, empty, and the error."""
    spec = case.spec
    return {
        "status": outcome.status,
        "error": outcome.error,
        "method": spec.solver.method,
        "steps": 0,
        "renders": 0,
        "seconds": outcome.seconds,
        "loss": None,
        "parameters": {p.name: {"value": None, "init": _plain(p.init), "truth": _plain(p.truth),
                                "key": p.key} for p in spec.parameters},
        "relative_errors": {p.name: None for p in spec.parameters},
        "history": [],
        "source": _text(spec.source),
    }


def _row(name: str, data: dict[str, Any]) -> dict[str, Any]:
    parameters = data.get("parameters") or {}
    errors = data.get("relative_errors") or {}
    return {
        "fit": name,
        "status": data.get("status"),
        "method": data.get("method"),
        "steps": data.get("steps"),
        "renders": data.get("renders"),
        "seconds": data.get("seconds"),
        "loss": data.get("loss"),
        "values": {k: (p or {}).get("value") for k, p in parameters.items()},
        "errors": {k: errors.get(k) for k in parameters},
        "error": data.get("error") or "",
    }


def _pending_row(case: Case) -> dict[str, Any]:
    names = [p.name for p in case.spec.parameters]
    return {"fit": case.name, "status": "pending", "method": case.spec.solver.method,
            "steps": None, "renders": None, "seconds": None, "loss": None,
            "values": dict.fromkeys(names), "errors": dict.fromkeys(names), "error": ""}


class _Summary:
    """`summary.csv` and `summary.md`: one row per fit, a value and a relative-error
    column per parameter (the union over the fits, in order of appearance)."""

    def __init__(self, output: pathlib.Path, names: list[str], rows: dict[str, dict]):
        self.output, self.names, self.rows = output, names, rows
        self.last = -math.inf

    def write(self, throttle: bool = False) -> None:
        now = time.monotonic()
        if throttle and now - self.last < 1.0:
            return  # rewriting a long table after every fit would cost more than the fits
        self.last = now
        rows = [self.rows[n] for n in self.names]
        parameters = list(dict.fromkeys(k for r in rows for k in r["values"]))
        header = ["fit", "status", "method", "steps", "renders", "seconds", "loss"]
        header += [c for p in parameters for c in (p, f"{p} rel. error")] + ["error"]
        table = []
        for r in rows:
            cells = [r["fit"], r["status"], r["method"], r["steps"], r["renders"],
                     r["seconds"], r["loss"]]
            for p in parameters:
                cells += [r["values"].get(p), r["errors"].get(p)]
            table.append(cells + [r["error"]])
        self._csv(header, table)
        self._markdown(header, table)

    def _csv(self, header, table) -> None:
        import csv
        import io

        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(header)
        for cells in table:
            writer.writerow(["" if c is None else json.dumps(c) if isinstance(c, list) else c
                             for c in cells])
        write_text(self.output / "summary.csv", text.getvalue())

    def _markdown(self, header, table) -> None:
        def cell(c) -> str:
            if c is None:
                return "-"
            if isinstance(c, float):
                return f"{c:.4g}"
            if isinstance(c, list):
                return "(" + ", ".join(f"{x:.4g}" for x in c) + ")"
            text = str(c).replace("|", "\\|").replace("\n", " ")
            return text if len(text) <= 100 else text[:99] + "…"

        lines = ["| " + " | ".join(header) + " |",
                 "|" + "|".join("---" if i < 3 else "---:" for i in range(len(header) - 1))
                 + "|---|"]
        lines += ["| " + " | ".join(cell(c) for c in cells) + " |" for cells in table]
        write_text(self.output / "summary.md", "\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------
# Worker processes
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Task:
    name: str
    spec: Any  # a FitSpec
    fit_function: str
    timeout: float | None


# Messages on the pipes are pickles, each after its length (8 bytes, big-endian). The
# parent sends `init`, then a `_Task` per fit and None to end; the worker
# answers each fit with `_STARTED` once it is set up and starts it, then the `Outcome`.
_HEADER = struct.Struct(">Q")
_STARTED = "started"

# The worker's entry: its parent's sys.path first, so that it imports what its parent
# would (lumo from a checkout, a test's fit function), then `_serve`.
_BOOT = ("import sys; sys.path[:0] = sys.argv[4:]; from lumo.batch import _serve; "
         "_serve(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))")


def _send(fd: int, message: Any) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


def _read(fd: int, size: int) -> bytes:
    chunks, left = [], size
    while left:
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            raise EOFError
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _receive(fd: int) -> Any:
    (size,) = _HEADER.unpack(_read(fd, _HEADER.size))
    return pickle.loads(_read(fd, size))


class _Worker:
    """A worker process of lumo's own, and the fit it is running.

    Arguments:
        init: what the worker sets up once: `{"variant", "threads"}`.
    """

    def __init__(self, init: dict[str, Any]):
        self.init = init
        self.task: _Task | None = None
        self.started = 0.0
        self.dead = False
        # What the worker prints (stdout and stderr, Python's and C's, a segfault's stack)
        # goes to a file only the two processes hold: unlinked at once, it is gone when
        # they are, however they end. Appending, it is read back and emptied after each fit.
        fd, name = tempfile.mkstemp(prefix="lumo-worker-", suffix=".log")
        os.close(fd)
        self.output = os.open(name, os.O_RDWR | os.O_APPEND)
        os.unlink(name)
        to_child, self.to_worker = os.pipe()
        self.from_worker, from_child = os.pipe()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-c", _BOOT, str(to_child), str(from_child),
                 str(os.getpid()), *[p for p in sys.path if p]],
                pass_fds=(to_child, from_child), stdin=subprocess.DEVNULL,
                stdout=self.output, stderr=self.output,
                # Its own session: a Ctrl-C in the terminal reaches the batch alone,
                # which stops its workers itself.
                start_new_session=True)
        except BaseException:
            for fd in (self.output, self.to_worker, self.from_worker):
                os.close(fd)
            raise
        finally:
            os.close(to_child)
            os.close(from_child)
        _send(self.to_worker, init)

    def submit(self, task: _Task) -> None:
        """Send a fit; raises OSError if the worker is gone."""
        self.task, self.started = task, time.monotonic()
        _send(self.to_worker, task)

    def receive(self) -> Outcome | None:
        """Once `from_worker` is readable (or closed): the fit's outcome, or None when
        the worker says it has started the fit (its timeout counts from then)."""
        try:
            outcome = _receive(self.from_worker)
        except (EOFError, OSError):
            return self._crashed()
        if outcome == _STARTED:
            self.started = time.monotonic()
            return None
        outcome = dataclasses.replace(outcome, log=self._take_log())
        self.task = None
        return outcome

    def run(self, task: _Task) -> Outcome:
        """Send a fit and wait for its outcome (or its timeout)."""
        self.submit(task)
        while True:
            wait = None if task.timeout is None else self.started + task.timeout - time.monotonic()
            if wait is not None and wait <= 0:
                return self.expire()
            if select.select([self.from_worker], [], [], wait)[0]:
                outcome = self.receive()
                if outcome is not None:
                    return outcome

    def overdue(self, now: float) -> bool:
        timeout = self.task.timeout if self.task else None
        return timeout is not None and now - self.started > timeout

    def expire(self) -> Outcome:
        """Stop a fit past its timeout."""
        task = self.task
        self.process.kill()
        self.process.wait()
        self.dead = True
        log = self._take_log()
        self.close()
        return Outcome(task.name, "timeout", log=log,
                       error=f"no result after {task.timeout:g} s; its worker was stopped",
                       seconds=time.monotonic() - self.started)

    def _crashed(self) -> Outcome:
        task = self.task
        try:
            code = self.process.wait(timeout=30)  # it closed its end: it is exiting
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait()
        self.dead = True
        how = f"exited with code {code}"
        if code < 0:
            with contextlib.suppress(ValueError):
                how = f"was killed by {signal.Signals(-code).name}"
        log = self._take_log()
        self.close()
        return Outcome(task.name, "crashed", error=f"its worker process {how}", log=log,
                       seconds=time.monotonic() - self.started)

    def _take_log(self) -> str:
        """What the worker printed since the last fit ended (its last 64 kB, which say
        what happened), and empty the file for the next one."""
        with contextlib.suppress(OSError):
            size = os.fstat(self.output).st_size
            data = os.pread(self.output, min(size, 65536), max(0, size - 65536))
            os.ftruncate(self.output, 0)
            return data.decode(errors="replace")
        return ""

    def stop(self) -> None:
        """Ask the worker to exit, and make sure it does."""
        if not self.dead:
            with contextlib.suppress(OSError):
                _send(self.to_worker, None)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        self.kill()

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.dead = True
        self.close()

    def close(self) -> None:
        for fd in (self.to_worker, self.from_worker, self.output):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.to_worker = self.from_worker = self.output = -1


def _serve(fd_in: int, fd_out: int, parent: int) -> None:
    """The worker process: set up once, then run the fits it is sent, one at a time,
    until it is sent None or its parent goes away."""
    import faulthandler

    _die_with(parent)
    faulthandler.enable()  # a segfault prints the Python stack into the worker's output
    init = _receive(fd_in)
    setup_error = None
    try:
        _setup(init)
    except Exception as exc:
        traceback.print_exc()  # into the worker's output: the first fit's log.txt
        setup_error = f"the worker could not set up: {_one_line(exc)}"
    while True:
        try:
            message = _receive(fd_in)
        except EOFError:
            return
        if message is None:
            return
        task = message
        _send(fd_out, _STARTED)
        start = time.perf_counter()
        if setup_error:
            outcome = Outcome(task.name, "error", error=setup_error)
        else:
            outcome = _fit_one(task)
        sys.stdout.flush()  # the parent reads the fit's output once it has the outcome
        sys.stderr.flush()
        outcome = dataclasses.replace(outcome, seconds=time.perf_counter() - start)
        try:
            _send(fd_out, outcome)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            _send(fd_out, Outcome(task.name, "error", seconds=outcome.seconds,
                                  error=f"its result cannot be sent back: {_one_line(exc)}"))


def _setup(init: dict[str, Any]) -> None:
    from lumo import backend

    backend.set_variant(init["variant"])
    if init.get("threads"):
        import drjit as dr

        dr.set_thread_count(init["threads"])


def _fit_one(task: _Task) -> Outcome:
    try:
        module, _, name = task.fit_function.partition(":")
        function: Callable = importlib.import_module(module)
        for part in name.split("."):
            function = getattr(function, part)
        result = function(task.spec)
        if not isinstance(result, FitResult):
            raise TypeError(f"{task.fit_function} returned {type(result).__name__}, "
                            f"not a FitResult")
    except Exception as exc:
        traceback.print_exc()  # into the fit's log
        return Outcome(task.name, "error", error=_one_line(exc))
    return Outcome(task.name, result.status, result=result)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    text = text[0] if text else ""
    return text if isinstance(exc, LumoError) else f"{type(exc).__name__}: {text}".rstrip(": ")


def _die_with(parent: int) -> None:
    """Ask Linux to kill this process when its parent dies (even by SIGKILL)."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).prctl(pr_set_pdeathsig, int(signal.SIGKILL))
    if os.getppid() != parent:
        os._exit(1)  # the parent went before we asked


# --------------------------------------------------------------------------------------
# Running: local workers, or a Dask cluster
# --------------------------------------------------------------------------------------
# Both are generators: they yield outcomes as fits end, return once `stopped()` says
# the batch was asked to stop, and stop their workers when closed.


def _run_local(tasks: list[_Task], workers: int, init: dict,
               stopped: Callable[[], bool]) -> Iterator[Outcome]:
    queue = deque(tasks)
    pool: list[_Worker] = []

    def start(worker: _Worker | None) -> _Worker:
        """Give `worker` (or a new one, if it is gone) the next fit."""
        for _ in range(3):
            try:
                if worker is None or worker.dead:
                    worker = _Worker(init)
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


_thread = threading.local()


def _dask_fit(task: _Task, init: dict, threads_per_host: dict[str, int]) -> Outcome:
    """A Dask task: run one fit in this worker thread's own worker process."""
    from urllib.parse import urlsplit

    from distributed import get_worker

    host = urlsplit(get_worker().address).hostname
    if init.get("threads") is None and threads_per_host.get(host):
        init = {**init, "threads": max(1, (os.cpu_count() or 1) // threads_per_host[host])}
    worker: _Worker | None = getattr(_thread, "worker", None)
    if worker is None or worker.dead or worker.init != init or worker.process.poll() is not None:
        if worker is not None:
            worker.kill()
        # Kept per thread: Linux kills it when the thread that started it ends.
        worker = _thread.worker = _Worker(init)
    try:
        return worker.run(task)
    except OSError:  # it died between two fits: run this one in a fresh worker
        worker.kill()
        worker = _thread.worker = _Worker(init)
        return worker.run(task)


@contextlib.contextmanager
def _connect(address: str, timeout: float = 30):
    """A Dask client of the scheduler at `address`, closed on leaving."""
    from distributed import Client

    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:
        raise BatchError(f"--scheduler: cannot reach a Dask scheduler at {address}: "
                         f"{_one_line(exc)}") from exc
    try:
        yield client
    finally:
        client.close()


def _run_dask(tasks: list[_Task], client, init: dict,
              stopped: Callable[[], bool]) -> Iterator[Outcome]:
    from urllib.parse import urlsplit

    pending: dict = {}
    try:
        threads: dict[str, int] = {}
        try:
            workers = client.scheduler_info(n_workers=-1)["workers"]
        except TypeError:  # distributed before 2025.4 lists every worker unasked
            workers = client.scheduler_info()["workers"]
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


def _dask_outcome(future, task: _Task) -> Outcome:
    if future.status == "finished":
        return future.result()
    if future.status == "error":
        exc = future.exception()
        if type(exc).__name__ == "KilledWorker":
            return Outcome(task.name, "crashed",
                           error=f"every Dask worker that ran it died: {_one_line(exc)}")
        return Outcome(task.name, "error", error=f"on the Dask cluster: {_one_line(exc)}")
    return Outcome(task.name, "crashed", error=f"the Dask cluster reports it {future.status}")


# --------------------------------------------------------------------------------------
# Signals and the display
# --------------------------------------------------------------------------------------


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


class _Display:
    """A progress bar with an ETA, a line per fit as it ends, and a closing line."""

    def __init__(self, total: int, *, quiet: bool, console=None):
        from rich.console import Console

        self.total, self.quiet = total, quiet
        self.console = console or Console()
        self.progress = None
        self.counts: dict[str, int] = {}

    def announce(self, fits: int, skipped: int, changed: int, output: pathlib.Path) -> None:
        if self.quiet:
            return
        text = f"lumo batch: {fits} fits, {self.total} to run, {skipped} skipped (finished)"
        if changed:
            text += f"; {changed} run again (definition changed)"
        self.console.print(text + f" -> {output}", markup=False, highlight=False)

    def __enter__(self) -> _Display:
        if self.quiet or not self.total:
            return self
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(TextColumn("fitting"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                 TextColumn("{task.fields[counts]}"), console=self.console)
        self.progress.__enter__()
        self.task = self.progress.add_task("fits", total=self.total, counts="")
        return self

    def done(self, outcome: Outcome) -> None:
        self.counts[outcome.status] = self.counts.get(outcome.status, 0) + 1
        if self.progress is None:
            return
        mark = "x" if outcome.status in FAILED else "+"
        line = f"{mark} {outcome.name}: {outcome.status}"
        if outcome.result is not None:
            errors = [e for e in outcome.result.relative_errors().values() if e is not None]
            line += f", {outcome.result.steps} steps"
            line += f", max rel. error {max(errors):.1e}" if errors else ""
        line += f" ({outcome.seconds:.1f} s)"
        if outcome.error:
            line += f": {outcome.error}"
        self.progress.console.print(line, markup=False, highlight=False)
        counts = ", ".join(f"{n} {s}" for s, n in sorted(self.counts.items()))
        self.progress.update(self.task, advance=1, counts=counts)

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.__exit__(*exc)
            self.progress = None

    def close(self, report: BatchReport) -> None:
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


# --------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------


def add_parser(commands) -> None:
    """Add `lumo batch` to the `lumo` command's subparsers."""
    p = commands.add_parser(
        "batch", help="run many fits (fit files, suites, directories) and summarise them",
        description="Run every fit of the fit files, suite files and directories given, "
                    "one folder per fit under RESULTS, skipping those already finished.")
    p.add_argument("fits", nargs="+", metavar="FIT_OR_DIR",
                   help="a fit file, a suite file, or a directory of them (*.toml)")
    p.add_argument("-o", "--output", default="results", metavar="RESULTS",
                   help="results folder (default: results)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: 1)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster (tcp://host:8786)")
    p.add_argument("--force", action="store_true", help="run finished fits again")
    p.add_argument("--timeout", type=float, metavar="SECONDS",
                   help="stop a fit after this long (status timeout)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--variant", help="Mitsuba variant (default: $LUMO_VARIANT or llvm_ad_rgb)")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.add_argument("--fit-function", default=DEFAULT_FIT_FUNCTION, help=argparse.SUPPRESS)
    p.set_defaults(run=_run_cli)


def _run_cli(args) -> int:
    if args.scheduler and args.workers is not None:
        raise BatchError("give --workers (local processes) or --scheduler (a Dask "
                         "cluster), not both")
    try:
        workers = 1 if args.workers is None else args.workers
        report = run_batch(args.fits, args.output, workers=workers,
                           scheduler=args.scheduler, force=args.force, timeout=args.timeout,
                           variant=args.variant, quiet=args.quiet,
                           fit_function=args.fit_function)
    except KeyboardInterrupt:  # a second Ctrl-C
        return 128 + signal.SIGINT.value
    return report.exit_code
