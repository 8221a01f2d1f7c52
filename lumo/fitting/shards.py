"""One fit's targets across a Dask cluster.

Each Dask worker holds a `Shard`: the problem of its share of the targets (their
scenes, traces and target images, loaded there) and the sums of its residuals (`|r|^2`,
`J^T r`, `J^T J`, `lumo.fitting.residuals.Residuals.sums`) at the point the solver
asks. The client adds the shards' sums, in the order of the targets, and steps the
solver: the same steps as one process takes, to float64 rounding (the sums are added
in another order). The client holds the whole problem too, for the analysis at the
solution (standard errors, diagnosis, images) and as the fallback: where a worker is
lost mid-fit, the fit goes on in the client's process from the point it was at, and
its `settings.cluster` says at which evaluation.
"""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np

from lumo.errors import LumoError, SpecError
from lumo.render.evaluator import Sums


class ClusterError(LumoError, ValueError):
    """No Dask scheduler answers at the address given."""


class WorkerLost(LumoError):
    """A Dask worker holding a shard of a fit's targets was lost."""


@contextlib.contextmanager
def connect(address: str, timeout: float = 30):
    """A Dask client of the scheduler at `address`, closed on leaving.

    Raises:
        ClusterError: no scheduler answers there.
    """
    from distributed import Client

    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:
        lines = str(exc).strip().splitlines()
        message = lines[0] if lines else ""
        raise ClusterError(f"--scheduler: cannot reach a Dask scheduler at {address}: "
                           f"{type(exc).__name__}: {message}") from exc
    try:
        yield client
    finally:
        client.close()


class Shard:
    """A Dask actor: the problem of the targets `indices` of `spec` (loaded on the
    worker, in `variant`), and its residuals' sums on every pixel, or on every
    `stride`-th row and column of them (a coarse fit's first steps)."""

    def __init__(self, spec, indices: list[int], variant: str, stride: int | None):
        from lumo.fitting.problem import Problem
        from lumo.fitting.residuals import Residuals, strided
        from lumo.render import backend

        backend.set_variant(variant)
        spec = spec.replace(targets=tuple(spec.targets[i] for i in indices))
        if spec.render.memory_limit is None:
            spec = spec.replace(render=dataclasses.replace(
                spec.render, memory_limit=_worker_memory()))
        self.problem = p = Problem(spec)
        self.residuals: dict[int | None, Residuals] = {
            None: Residuals(p.renderer, p.targets, p.sqrt_w, p.masks)}
        if stride is not None:
            self.residuals[stride] = Residuals(p.renderer, p.targets, p.sqrt_w,
                                               strided(p.masks, stride))

    def sums(self, x, stride: int | None = None) -> Sums:
        return self.residuals[stride].sums(x)


def _worker_memory() -> int | None:
    """The memory the Dask worker running this may use (its `memory_limit`), which a
    shard's traces share as a fit's share the machine's (`[render] memory_limit`); None
    where the worker has no limit (a fit's default then)."""
    from distributed import get_worker

    try:
        limit = get_worker().memory_manager.memory_limit
    except ValueError:  # not on a worker
        return None
    return int(limit) if limit else None


class Shards:
    """The shards of a fit's targets on the workers of `client`: as many as there are
    workers (at most one per target), each a contiguous run of targets."""

    def __init__(self, client, spec, stride: int | None):
        import mitsuba as mi

        try:
            workers = client.scheduler_info(n_workers=-1)["workers"]
        except TypeError:  # distributed before 2025.4 lists every worker unasked
            workers = client.scheduler_info()["workers"]
        addresses = sorted(workers)
        if not addresses:
            raise WorkerLost("the Dask cluster has no workers")
        # The workers resolve a relative path in their own folders, not the client's.
        spec = spec.resolved()
        count = min(len(addresses), len(spec.targets))
        self.parts = [[int(i) for i in part]
                      for part in np.array_split(np.arange(len(spec.targets)), count)]
        self.client = client
        # The actors' handles reach their workers through the current client (a client
        # made with `set_as_default=False` is current only within `as_current`).
        with client.as_current():
            futures = [client.submit(Shard, spec, part, mi.variant(), stride, actor=True,
                                     workers=[address], pure=False)
                       for part, address in zip(self.parts, addresses, strict=False)]
            self.actors = [_loaded(future, part, address)
                           for future, part, address in zip(futures, self.parts, addresses,
                                                            strict=False)]

    def sums(self, x, stride: int | None = None) -> Sums:
        """The sums of every shard at `x`, added.

        Raises:
            WorkerLost: a shard's worker did not answer.
        """
        x = np.asarray(x, dtype=np.float64)
        parts, futures = [], []
        with self.client.as_current():
            # A lost worker shows in one of two places, depending on whether the scheduler
            # has told this client yet: calling its actor raises (it knows), or the call's
            # result does (it does not, and the worker does not answer).
            for part, actor in zip(self.parts, self.actors, strict=True):
                try:
                    futures.append(actor.sums(x, stride))
                except Exception as exc:
                    raise _lost(part, exc) from exc
            for part, future in zip(self.parts, futures, strict=True):
                try:
                    parts.append(future.result())
                except Exception as exc:  # its worker died, or the call failed there
                    raise _lost(part, exc) from exc
        squares = sum(p[0] for p in parts)
        return Sums(float(squares), np.sum([p[1] for p in parts], axis=0),
                    np.sum([p[2] for p in parts], axis=0))


def _loaded(future, part: list[int], address: str):
    """The `Shard` actor of `future`, or the bad input its worker met loading the
    targets `part` (a file it cannot read), raised as its type with the worker named."""
    try:
        return future.result()
    except SpecError as exc:
        raise type(exc)(f"the Dask worker {address} holding targets {part}: {exc}") from exc


def _lost(part: list[int], exc: Exception) -> WorkerLost:
    return WorkerLost(f"the Dask worker holding targets {part} was lost: "
                      f"{type(exc).__name__}: {exc}")


class ClusterSums:
    """The sums (an `Evaluator`) from `shards` (with `stride`), or from `local` (the
    client's own `Evaluator`) once a worker is lost; `lost` is the evaluation it was lost at
    (None while none is), `evaluations` those made. The shards' passes count in
    `renderer.renders`, as the client's own would."""

    def __init__(self, shards: Shards, stride: int | None, local, state: dict, renderer):
        self.shards, self.stride, self.local, self.state = shards, stride, local, state
        self.renderer = renderer  # counts the shards' passes as its own

    def sums(self, x) -> Sums:
        self.state["evaluations"] += 1
        if self.state["lost"] is None:
            try:
                sums = self.shards.sums(x, self.stride)
                self.renderer.renders += len(self.renderer.scenes)  # one pass per target
                return sums
            except WorkerLost as exc:
                self.state["lost"] = self.state["evaluations"]
                self.state["error"] = str(exc)
        return self.local.sums(x)
