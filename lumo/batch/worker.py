"""The worker processes of lumo's own, which run the fits, and the pipes to them.

A crash costs one fit: each fit runs in a worker process that its parent watches over a
pipe, so a segfault, a SIGKILL or the kernel's OOM killer ends only that process; the
parent knows which fit it was running and records it as `crashed` with the signal, and
a fresh worker takes the next fit. A worker dies with its parent on Linux, even when
the parent is killed with SIGKILL.

The parent's end is `Worker`; the worker's own is `serve`, which a child process runs
with `python -c`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import tempfile
import time
import traceback
from typing import Any

from lumo.batch.records import FitOutcome, Task, one_line
from lumo.fitting.result import FitResult

# Messages on the pipes are pickles, each after its length (8 bytes, big-endian). The
# parent sends `init`, then a `Task` per fit and None to end; the worker
# answers each fit with `_STARTED` once it is set up and starts it, then the `FitOutcome`.
_HEADER = struct.Struct(">Q")
_STARTED = "started"

# The worker's entry: its parent's sys.path first, so that it imports what its parent
# would (lumo from a checkout, a test's fit function), then `serve`.
_BOOT = ("import sys; sys.path[:0] = sys.argv[4:]; from lumo.batch.worker import serve; "
         "serve(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))")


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


class Worker:
    """A worker process of lumo's own, and the fit it is running.

    Arguments:
        init: what the worker sets up once: `{"variant", "threads"}`.
    """

    def __init__(self, init: dict[str, Any]):
        self.init = init
        self.task: Task | None = None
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

    def submit(self, task: Task) -> None:
        """Send a fit; raises OSError if the worker is gone."""
        self.task, self.started = task, time.monotonic()
        _send(self.to_worker, task)

    def receive(self) -> FitOutcome | None:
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

    def run(self, task: Task) -> FitOutcome:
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

    @property
    def _running(self) -> Task:
        """The fit sent and not yet answered (`expire` and `_crashed` come only during
        one)."""
        if self.task is None:
            raise RuntimeError("no fit is running in this worker")
        return self.task

    def expire(self) -> FitOutcome:
        """Stop a fit past its timeout."""
        task = self._running
        self.process.kill()
        self.process.wait()
        self.dead = True
        log = self._take_log()
        self.close()
        return FitOutcome(task.name, "timeout", log=log,
                       error=f"no result after {task.timeout:g} s; its worker was stopped",
                       seconds=time.monotonic() - self.started)

    def _crashed(self) -> FitOutcome:
        task = self._running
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
        return FitOutcome(task.name, "crashed", error=f"its worker process {how}", log=log,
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


def serve(fd_in: int, fd_out: int, parent: int) -> None:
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
        setup_error = f"the worker could not set up: {one_line(exc)}"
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
            outcome = FitOutcome(task.name, "error", error=setup_error)
        else:
            outcome = _fit_one(task)
        sys.stdout.flush()  # the parent reads the fit's output once it has the outcome
        sys.stderr.flush()
        outcome = dataclasses.replace(outcome, seconds=time.perf_counter() - start)
        try:
            _send(fd_out, outcome)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            _send(fd_out, FitOutcome(task.name, "error", seconds=outcome.seconds,
                                  error=f"its result cannot be sent back: {one_line(exc)}"))


def _setup(init: dict[str, Any]) -> None:
    from lumo.fitting import solvers
    from lumo.render import backend

    backend.set_variant(init["variant"])
    # A process of lumo's own: JAX keeps its compiled steps in lumo's cache.
    solvers.use_compilation_cache()
    if init.get("threads"):
        import drjit as dr

        dr.set_thread_count(init["threads"])


def _fit_one(task: Task) -> FitOutcome:
    try:
        module, _, name = task.fit_function.partition(":")
        function: Any = importlib.import_module(module)  # a module, then its attributes
        for part in name.split("."):
            function = getattr(function, part)
        result = function(task.spec)
        if not isinstance(result, FitResult):
            raise TypeError(f"{task.fit_function} returned {type(result).__name__}, "
                            f"not a FitResult")
    except Exception as exc:
        traceback.print_exc()  # into the fit's log
        return FitOutcome(task.name, "error", error=one_line(exc))
    return FitOutcome(task.name, result.status, result=result)


def _die_with(parent: int) -> None:
    """Ask Linux to kill this process when its parent dies (even by SIGKILL)."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).prctl(pr_set_pdeathsig, int(signal.SIGKILL))
    if os.getppid() != parent:
        os._exit(1)  # the parent went before we asked

