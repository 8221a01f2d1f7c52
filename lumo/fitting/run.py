"""`fit()`: a fit definition in, a `FitResult` out.

The data flow: `FitSpec` -> one scene per target (the target's `set` values applied)
-> a `Renderer` over the fitted keys -> the targets (rendered at the truth, or read
from EXR) -> the parameters packed into an unconstrained `u` -> the solver -> the
physical values, status, history and final renders.

The problem and its residuals are `lumo.fitting.problem`'s; the checks of the status
`lumo.fitting.diagnosis`'s.
"""

from __future__ import annotations

import dataclasses
import gc
import pathlib
import time
from collections.abc import Callable

import drjit as dr
import mitsuba as mi
import numpy as np
from threadpoolctl import threadpool_limits

from lumo.errors import SpecError
from lumo.fitting.diagnosis import diagnose, disclaim
from lumo.fitting.problem import Problem, load_problem
from lumo.fitting.residuals import Residuals, coarse_stride, strided
from lumo.fitting.result import FitResult
from lumo.fitting.shards import ClusterSums, Shards, connect
from lumo.fitting.solvers import Solution, prepare, solve_adam, solve_optimistix
from lumo.fitting.spec import FitSpec, load_spec, validate_spec
from lumo.fitting.texture_fit import TexelProblem, fit_texels
from lumo.render import backend
from lumo.render.analysis import analyse
from lumo.render.arrays import aligned


def fit(spec: FitSpec | str | pathlib.Path, *, method: str | None = None,
        max_steps: int | None = None, variant: str | None = None,
        on_step: Callable[[dict], None] | None = None, scheduler=None) -> FitResult:
    """`lumo.fit`: its docstring says what this takes, gives and raises."""
    if not isinstance(spec, FitSpec):
        spec = load_spec(spec)
    else:
        validate_spec(spec)  # built in Python: the checks a fit file gets
    if method is not None or max_steps is not None:
        solver = spec.solver
        spec = spec.replace(solver=dataclasses.replace(
            solver, method=solver.method if method is None else method,
            max_steps=solver.max_steps if max_steps is None else max_steps))
        validate_spec(spec)  # the overrides checked as a file's values are
    if variant is not None:
        backend.set_variant(variant)
    else:
        backend.ensure_variant()
    with _one_blas_thread():
        if scheduler is None or not isinstance(scheduler, str):
            return _fit(spec, on_step, scheduler)
        with connect(scheduler) as client:
            return _fit(spec, on_step, client)


def _physical(packing, u) -> np.ndarray:
    """The physical values of the unconstrained `u`."""
    return np.array([float(v) for v in packing.to_physical(list(u), np)])


def _one_blas_thread():
    """The BLAS libraries (NumPy's, and SciPy's under JAX's LAPACK calls) on one thread
    while a fit runs: its matrices have a few rows or columns, and an OpenBLAS worker
    that ran spins for a while after, taking a core from Dr.Jit's kernels on a machine
    with few cores (`benchmarks/specialise.py --part 5` measures fits both ways). A
    library loaded during a fit (SciPy's, at JAX's first LAPACK call) is held from the
    next fit on."""
    return threadpool_limits(limits=1, user_api="blas")


def _fit(spec: FitSpec, on_step, client=None) -> FitResult:
    if client is not None and spec.solver.method == "adam":
        raise SpecError("a fit across a Dask cluster takes the optimistix methods, not "
                        "adam", file=spec.source, field="solver.method")
    own = next((p for p in spec.parameters if p.target is not None), None)
    if client is not None and own is not None:
        raise SpecError("a fit across a Dask cluster takes no target's own parameters",
                        file=spec.source, field=own.field)
    problem = load_problem(spec)
    if client is not None and isinstance(problem, TexelProblem):
        raise SpecError("a fit across a Dask cluster takes no texel parameters",
                        file=spec.source, field="parameters")
    if own is not None and isinstance(problem, TexelProblem):
        raise SpecError("a fit of texels takes no target's own parameters",
                        file=spec.source, field=own.field)
    if isinstance(problem, TexelProblem):
        return fit_texels(problem, on_step)
    renderer, packing = problem.renderer, problem.packing
    u0 = packing.to_unconstrained(problem.x_init)
    render_seconds = problem.plain_render_seconds()
    # Readying the solver is the process's start-up, not the fit's: it is once per
    # process and configuration, and reported apart.
    setup = time.perf_counter()
    if spec.solver.method != "adam":
        prepare(spec.solver.method, spec.solver.rtol, spec.solver.atol, len(u0))
    setup_seconds = time.perf_counter() - setup
    # The trace done once (when the problem found the covered pixels) is the fit's.
    start = time.perf_counter() - renderer.trace_seconds

    def record(u, loss=None, x=None, at=None) -> dict:
        """The history entry at `u` (or `x`), as of now or of `at` (a time and the
        renders then)."""
        now, renders = (time.perf_counter(), renderer.renders) if at is None else at
        seconds = now - start
        x = _physical(packing, u) if x is None else np.asarray(x, dtype=np.float64)
        return {"step": 0, "seconds": seconds, "render_equivalents": seconds / render_seconds,
                "renders": renders,
                "loss": problem.loss(x) if loss is None else float(loss),
                "values": packing.unflatten(x),
                "errors": problem.relative_errors(x)}

    cluster: dict = {}  # a fit across a cluster: its shards, and a worker lost
    if spec.solver.method == "adam":
        solution = _adam(problem, u0, record, on_step)
    else:
        solution = _optimistix(problem, u0, record, on_step, client, cluster)
    seconds = time.perf_counter() - start

    x = _physical(packing, solution.u)
    if problem.streamed:
        # The last Jacobian of every target (a solve with the sums on the host left it),
        # what the solve left in reference cycles, and Dr.Jit's cache of freed memory
        # given back before the analysis makes its own arrays (the collection takes
        # tens of milliseconds, spent only where the analysis is this large).
        renderer.forget()
        gc.collect()
        dr.flush_malloc_cache()
    images = renderer.render(x)
    renders = renderer.renders
    # The analysis at the solution costs one Jacobian; it is not part of the solve's
    # seconds and renders.
    try:
        uncertainty = problem.uncertainty(x)
        status, reason, unidentifiable = diagnose(solution.status, problem, x, uncertainty)
        # What the diagnosis names unidentifiable gets no standard error either.
        uncertainty = disclaim(uncertainty, unidentifiable)
        ended = solution.status if solution.status != "successful" else \
            "stalled" if status == "stalled" else None
        if ended is not None:
            uncertainty = dataclasses.replace(uncertainty, caveat=(
                f"the fit ended {ended}, not at a minimum: these describe the "
                f"Jacobian where it stopped, not the fitted values' uncertainty"))
    except Exception as exc:  # the steps ran: their result is kept, and the failure named
        uncertainty, status = None, solution.status
        said = str(exc).strip().splitlines()
        reason = (f"the fit ran ({solution.status}), but its standard errors and diagnosis "
                  f"failed: {type(exc).__name__}" + (f": {said[0]}" if said else ""))
    return FitResult(
        status=status,
        reason=reason,
        steps=solution.steps,
        renders=renders,
        seconds=seconds,
        setup_seconds=setup_seconds,
        render_seconds=render_seconds,
        settings={"spp": renderer.spp, "seed": spec.render.seed,
                  "sampler": renderer.sampler_name or "scene",
                  "resolution": [int(problem.targets.shape[2]), int(problem.targets.shape[1])],
                  "targets": len(spec.targets), **cluster},
        residual_count=int(problem.masks.sum()),
        parameters=problem.parameters_json(x, uncertainty),
        uncertainty=None if uncertainty is None else uncertainty.to_json(),
        history=solution.history,
        method=spec.solver.method,
        loss=problem.loss(x),
        images=images,
        targets=np.asarray(problem.targets, dtype=np.float32),
        source=None if spec.source is None else str(spec.source),
        inputs=spec.inputs,
        analysis=tuple(analyse(renderer.scenes[0], packing.keys).lines()),
    )


def _optimistix(problem: Problem, u0, record, on_step, client=None, cluster=None):
    """The solve; where the targets have many pixels (`coarse_stride`) and the sums stay in
    Dr.Jit, shading only the samples of the pixels kept, first on a regular subset of
    them (every `stride`-th row and column), then from there on all of them, within
    `max_steps` in all: the final values, status and
    standard errors are the full problem's. A coarse step's history entry says its
    `coarse` stride, and its loss is the subset's scaled by the pixels it stands for.
    With a Dask `client`, the sums come from shards of the targets on its workers
    (`lumo.fitting.shards`), and the dict `cluster` receives the entry `cluster` (the
    result's `settings.cluster`): the shards' targets, the evaluations, and the one at
    which a worker was lost and the fit went on here."""
    history: list[dict] = []
    steps: list[tuple] = []  # (x, loss, (time, renders), stride) of the steps not recorded yet
    level = {"stride": None, "scale": 1.0}

    def hook(x, loss):
        # Once per Jacobian, i.e. once per solver step, at the point it evaluates. The
        # entries are made after the solve, unless a caller watches the steps.
        steps.append((np.array(x, dtype=np.float64), loss * level["scale"],
                      (time.perf_counter(), problem.renderer.renders), level["stride"]))
        if on_step:
            entries()
            on_step(history[-1])

    def entries():
        for x, loss, at, stride in steps:
            history.append(record(None, loss, x=x, at=at))
            history[-1]["step"] = len(history) - 1
            if stride is not None:
                history[-1]["coarse"] = stride
        steps.clear()

    spec = problem.spec.solver
    shards, state = None, {"evaluations": 0, "lost": None, "error": None}

    def sharded(made: Residuals, stride=None) -> Residuals:
        # Its sums from the shards; its own where a worker is lost.
        if shards is not None:
            local = made._host_sums if made.sums is None else made.sums
            made.sums = ClusterSums(shards, stride, local, state, problem.renderer)
        return made

    def residuals(mask, stride=None):
        return sharded(Residuals(problem.renderer, problem.targets, problem.sqrt_w, mask,
                                 hook), stride)

    full = residuals(problem.masks)
    # Coarse steps where a subset of the pixels costs less than all of them.
    stride = (coarse_stride(problem.masks)
              if spec.coarse and full.sums is not None and full.sums.selective else None)
    if client is not None:
        shards = Shards(client, problem.spec, stride)
        sharded(full)
        cluster["cluster"] = state
        state["shards"] = shards.parts
    u, count = u0, 0
    if stride is not None:
        mask = strided(problem.masks, stride)
        level.update(stride=stride, scale=problem.masks.sum() / mask.sum())
        u, status, count = _solve(problem, u, residuals(mask, stride), spec.max_steps)
        level.update(stride=None, scale=1.0)
        if status == "successful" and _converged(problem, u, full):
            entries()
            return Solution(u, status, count + 1, history)
    u, status, more = _solve(problem, u, full, max(spec.max_steps - count, 1))
    entries()
    return Solution(u, status, count + more, history)


def _solve(problem: Problem, u0, residuals: Residuals, max_steps: int):
    spec = problem.spec.solver
    return solve_optimistix(u0, residuals.reduced, *problem.packing.arrays(),
                            method=spec.method, max_steps=max_steps, rtol=spec.rtol,
                            atol=spec.atol)


def _converged(problem: Problem, u, residuals: Residuals) -> bool:
    """Whether the full problem's Gauss-Newton step from `u` (one evaluation, which the
    solver reuses where it goes on) moves `u` by less than the solver's tolerance,
    `atol + rtol |u|`: the full problem's minimum, to that tolerance. (Not its test on
    `|r|` too: near a noise-free minimum the linearised decrease of `|r|` is below what
    float32 renders resolve, and no step can realise it.) Where it is not, the solver
    goes on from `u`."""
    x = _physical(problem.packing, u)
    _, g, gram = residuals.normal(x, keep=True)
    return bool(np.all(problem.gauss_newton_excess(x, g, gram) <= 1.0))


def _adam(problem: Problem, u0, record, on_step):
    renderer, packing = problem.renderer, problem.packing
    targets = [aligned(t.astype(np.float32), mi.TensorXf) for t in problem.targets]
    weights = [aligned((w * w * m).astype(np.float32), mi.TensorXf)
               for w, m in zip(problem.sqrt_w, problem.masks, strict=True)]

    name = problem.spec.solver.adam_integrator
    try:
        # Mitsuba's usual workflow renders with its own integrator (`prb`).
        integrator = None if name is None else mi.load_dict({"type": name})
    except RuntimeError as exc:
        raise SpecError(f"Mitsuba has no integrator {name!r}", file=problem.spec.source,
                        field="solver.adam_integrator") from exc

    def loss_and_backward(u):
        components = [dr.gather(mi.Float, u, i) for i in range(renderer.size)]
        renderer.assign(packing.to_physical(components, dr))
        loss = mi.Float(0.0)
        seed = renderer.next_seed()
        for scene, params, target, weight in zip(renderer.scenes, renderer.params, targets,
                                                 weights, strict=True):
            image = mi.render(scene, params, spp=renderer.spp, seed=seed, integrator=integrator)
            loss += 0.5 * dr.sum(weight * dr.square(image - target), axis=None)
        dr.backward(loss)
        renderer.renders += 2 * len(renderer.scenes)  # a primal and a reverse pass each
        return float(np.asarray(loss).reshape(-1)[0])

    spec = problem.spec.solver
    return solve_adam(loss_and_backward, u0, max_steps=spec.max_steps,
                      learning_rate=spec.learning_rate, rtol=spec.rtol, atol=spec.atol,
                      record=record, on_step=on_step)
