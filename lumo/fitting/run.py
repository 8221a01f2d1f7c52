"""`fit()`: a fit definition in, a `FitResult` out; the one driver of every kind of
problem.

The data flow: `FitSpec` -> one scene per target (the target's `set` values applied)
-> the problem's kind (`KINDS`: scalar parameters, or texel maps too), and what it
cannot combine with refused (`refuse`) -> the problem: a `Renderer` over the fitted
keys, the targets (rendered at the truth, or read) -> the solve, chosen by the method
and the way the problem linearises (`SOLVES`: Mitsuba's Adam for any; optimistix's
solvers on the dense sums of a few parameters; the sparse Levenberg-Marquardt on a
texel Jacobian) -> the kind's analysis at the solution (standard errors, status) ->
one `FitResult` with the history of the steps.

A new kind of problem is a `Problem` subclass (what it is, its `structure`, how it
linearises) with an analysis, in a module of its own, and a row of `KINDS`; a new
structure adds a row of `SOLVES`.
"""

from __future__ import annotations

import dataclasses
import gc
import pathlib
import time
from collections.abc import Callable
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np
from threadpoolctl import threadpool_limits

from lumo.errors import SpecError
from lumo.fitting import diagnosis, texture_fit
from lumo.fitting.problem import Problem, load_scenes
from lumo.fitting.residuals import Residuals, coarse_stride, strided
from lumo.fitting.result import Analysis, FitResult, Solution, image_error
from lumo.fitting.shards import ClusterSums, Shards, connect
from lumo.fitting.solvers import prepare, solve_adam, solve_optimistix
from lumo.fitting.sparse import levenberg_marquardt
from lumo.fitting.spec import METHODS, FitSpec, load_spec, validate_spec
from lumo.fitting.texels import groups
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


def _one_blas_thread():
    """The BLAS libraries (NumPy's, and SciPy's under JAX's LAPACK calls) on one thread
    while a fit runs: its matrices have a few rows or columns, and an OpenBLAS worker
    that ran spins for a while after, taking a core from Dr.Jit's kernels on a machine
    with few cores (`benchmarks/specialise.py --part 5` measures fits both ways). A
    library loaded during a fit (SciPy's, at JAX's first LAPACK call) is held from the
    next fit on."""
    return threadpool_limits(limits=1, user_api="blas")


# ------------------------------------------------------------------ the kinds
@dataclasses.dataclass(frozen=True)
class Kind:
    """A kind of problem: its class; the parameters of a fit file that are of it
    (`claims(spec, params)`, their names, `params` the first scene's `mi.traverse`);
    the methods it fits with; whether its targets may be sharded over a Dask cluster;
    whether it takes a target's own parameters; and its analysis at the solution."""

    name: str  # what its fits are called in a refusal: "a fit of texels"
    noun: str  # what its parameters are called there
    problem: type[Problem]
    claims: Callable[[FitSpec, mi.SceneParameters], list[str]]
    methods: tuple[str, ...]
    sharded: bool
    own_parameters: bool
    # Of the kind's own `problem` (a `TexelProblem` for texels): no narrower type fits
    # every kind's.
    analyse: Callable[[Any, np.ndarray, Solution], Analysis]


# A fit is of the first kind that claims any of its parameters.
KINDS = (
    Kind("texels", "texel maps", texture_fit.TexelProblem, texture_fit.TexelProblem.claims,
         ("lm", "adam"), sharded=False, own_parameters=False, analyse=texture_fit.analyse),
    Kind("scalars", "scalar parameters", Problem,
         lambda spec, params: [p.name for p in spec.parameters], METHODS, sharded=True,
         own_parameters=True, analyse=diagnosis.analyse),
)


def kind_of(spec: FitSpec, scenes) -> tuple[Kind, list[str]]:
    """The kind of the fit `spec` on its `scenes`, and the parameters it claims."""
    params = mi.traverse(scenes[0])
    return next((k, names) for k in KINDS if (names := k.claims(spec, params)))


def refuse(spec: FitSpec, kind: Kind, names: list[str], client=None) -> None:
    """Refuse what `spec` combines that cannot run: a method its kind (claiming the
    parameters `names`) does not fit with, a target's own parameters where its kind
    takes none, and, across a Dask cluster (`client`), Adam, a target's own
    parameters, or a kind whose targets cannot be sharded.

    Raises:
        SpecError: naming the field.
    """
    method = spec.solver.method
    own = next((p for p in spec.parameters if p.target is not None), None)
    if client is not None and method == "adam":
        raise SpecError("a fit across a Dask cluster takes the optimistix methods, not "
                        "adam", file=spec.source, field="solver.method")
    if client is not None and own is not None:
        raise SpecError("a fit across a Dask cluster takes no target's own parameters",
                        file=spec.source, field=own.field)
    if client is not None and not kind.sharded:
        raise SpecError(f"a fit across a Dask cluster takes no {kind.noun}",
                        file=spec.source, field="parameters")
    if own is not None and not kind.own_parameters:
        raise SpecError(f"a fit of {kind.name} takes no target's own parameters",
                        file=spec.source, field=own.field)
    if method not in kind.methods:
        raise SpecError(f"{kind.noun} ({', '.join(names)}) fit with method "
                        + " or ".join(f'"{m}"' for m in kind.methods) + f", not {method!r}",
                        file=spec.source, field="solver.method")


def load_problem(spec: FitSpec, client=None) -> Problem:
    """The fit's problem, of its kind (`KINDS`), once `refuse` finds nothing to refuse."""
    scenes = load_scenes(spec)
    kind, names = kind_of(spec, scenes)
    refuse(spec, kind, names, client)
    return kind.problem(spec, scenes)


# ------------------------------------------------------------------ the history
class History:
    """A fit's per-step entries: at each point a step evaluates, its values, loss and
    relative errors, with the seconds since `start` and the renders as of then. The
    entries are made when `flush`ed (a step's own work is not slowed by them), or at
    once where `on_step` watches the steps."""

    def __init__(self, problem: Problem, render_seconds: float, on_step=None):
        self.problem, self.render_seconds, self.on_step = problem, render_seconds, on_step
        self.entries: list[dict] = []
        self._pending: list[tuple] = []
        self._last: np.ndarray | None = None  # the point of the last entry
        self.restart: int | None = None  # the restart whose steps these are (`_restarts`)
        self.start = time.perf_counter()

    def begin(self) -> None:
        """The fit's clock starts now, less the trace done once (which is the fit's,
        made when the problem found the covered pixels)."""
        self.start = time.perf_counter() - self.problem.renderer.traces.seconds

    def add(self, x, loss: float | None = None, **extra) -> None:
        """A step at the fit's vector `x` with its `loss` (None: evaluated when the
        entry is made), and `extra` fields (a coarse step's `coarse` stride)."""
        if self.restart is not None:
            extra = {**extra, "restart": self.restart}
        self._pending.append((np.array(x, dtype=np.float64), loss,
                              (time.perf_counter(), self.problem.renderer.renders), extra))
        self._last = self._pending[-1][0]
        if self.on_step:
            self.flush()
            self.on_step(self.entries[-1])

    def end(self, x) -> None:
        """The solve ended at `x`: its entry (`final`), where the last step's entry is
        at another point (a solver that stops on a small step it took, without a
        Jacobian there), so that the history ends at the result's values and loss.
        Its loss is evaluated when the entry is made at the last `flush`, after the
        fit's renders are counted, and `on_step` does not see it."""
        x = np.array(x, dtype=np.float64)
        if self._last is not None and np.array_equal(x, self._last):
            return
        extra = {"final": True} if self.restart is None else {"final": True,
                                                              "restart": self.restart}
        self._pending.append((x, None, (time.perf_counter(), self.problem.renderer.renders),
                              extra))
        self._last = x

    def flush(self) -> list[dict]:
        problem = self.problem
        for x, loss, (now, renders), extra in self._pending:
            seconds = now - self.start
            self.entries.append({
                "step": len(self.entries), "seconds": seconds,
                "render_equivalents": seconds / self.render_seconds, "renders": renders,
                "loss": problem.loss(x) if loss is None else float(loss),
                "values": problem.values(x), "errors": problem.relative_errors(x), **extra})
        self._pending.clear()
        return self.entries


# How many fits this process has run: its first is cold (Dr.Jit compiles its kernels,
# JAX its steps, Mitsuba loads its plugins), later ones warm; `result.json`'s `clock`.
_FITS_RUN = [0]


def clock() -> dict[str, Any]:
    """The clock a fit's `seconds` are read on, the same for `lumo fit`, a batch's
    workers and a fit across a Dask cluster: `warm` (False for the first fit of its
    process, which compiles what later fits reuse) and `fit_in_process` (1, 2, ...)."""
    return {"seconds": "wall clock of the solve alone (perf_counter), from the solver "
                       "ready to its end", "warm": _FITS_RUN[0] > 1,
            "fit_in_process": _FITS_RUN[0]}


# ------------------------------------------------------------------ the driver
def _fit(spec: FitSpec, on_step, client=None) -> FitResult:
    _FITS_RUN[0] += 1
    problem = load_problem(spec, client)
    kind = next(k for k in KINDS if type(problem) is k.problem)
    renderer, method = problem.renderer, spec.solver.method
    render_seconds = problem.plain_render_seconds()
    # Readying the solver is the process's start-up, not the fit's: it is once per
    # process and configuration, and reported apart.
    setup = time.perf_counter()
    problem.ready(method)
    if method != "adam" and problem.structure == "dense":
        prepare(method, spec.solver.rtol, spec.solver.atol, sum(problem.packing.sizes))
    setup_seconds = time.perf_counter() - setup
    renderer.renders = 0  # readying is not the fit's
    history = History(problem, render_seconds, on_step)
    history.begin()
    cluster: dict = {}  # a fit across a cluster: its shards, and a worker lost
    solve = _adam if method == "adam" else SOLVES[problem.structure]
    decorrelated: dict | None = None

    def solved() -> Solution:
        nonlocal decorrelated
        solution = solve(problem, history, client, cluster)
        if method != "adam" and problem.structure == "dense" and problem.decorrelated:
            solution, decorrelated = _decorrelate(problem, solution, history)
        if problem.streamed:
            # The last Jacobian of every target (a solve with the sums on the host left
            # it), what the solve left in reference cycles, and Dr.Jit's cache of freed
            # memory given back before the analysis makes its own arrays (the
            # collection takes tens of milliseconds, spent only where the analysis is
            # this large).
            renderer.forget()
            gc.collect()
            dr.flush_malloc_cache()
        return solution

    solution = solved()
    history.end(solution.x)
    seconds = time.perf_counter() - history.start
    images = problem.render(solution.x)
    renders = renderer.renders
    # The analysis at the solution costs one Jacobian; it is not part of the solve's
    # seconds and renders, unless it sends the fit to restart (`_restarts`), which
    # then counts every solve and analysis until the last.
    analysis = kind.analyse(problem, solution.x, solution)
    restarts = None
    if method != "adam" and problem.structure == "dense" and client is None \
            and spec.solver.restarts > 0 and _restartable(problem, solution, analysis):
        solution, analysis, restarts = _restarts(problem, solution, analysis, solved,
                                                 kind, history)
        history.end(solution.x)
        seconds = time.perf_counter() - history.start
        images = problem.render(solution.x)
        renders = renderer.renders
    entries = history.flush()
    x = solution.x
    return FitResult(
        status=analysis.status,
        reason=analysis.reason,
        steps=solution.steps,
        renders=renders,
        seconds=seconds,
        setup_seconds=setup_seconds,
        render_seconds=render_seconds,
        settings={"spp": renderer.spp, "seed": spec.render.seed,
                  "sampler": renderer.sampler_name or "scene",
                  "resolution": [int(problem.targets.shape[2]), int(problem.targets.shape[1])],
                  "targets": len(spec.targets), "target": targets_label(spec),
                  "integrator": plugin_name(renderer.scenes[0].integrator(), "Integrator"),
                  "filter": plugin_name(renderer.scenes[0].sensors()[0].film().rfilter(),
                                        "Filter"),
                  **cluster,
                  **({} if decorrelated is None else {"jacobian": decorrelated}),
                  **({} if restarts is None else {"restarts": restarts}),
                  **({"photographs": problem.photographs} if problem.photographs else {}),
                  "clock": clock()},
        residual_count=int(problem.masks.sum()),
        target_squares=float(sum(w * w * float(np.sum(np.square(t[m], dtype=np.float64)))
                                 for w, t, m in zip(problem.sqrt_w, problem.targets,
                                                    problem.masks, strict=True))),
        image_error=image_error(images, problem.targets, problem.masks).to_json(),
        parameters=problem.parameters_json(x, analysis),
        uncertainty=None if analysis.uncertainty is None else analysis.uncertainty.to_json(),
        history=entries,
        method=method,
        loss=problem.loss(x),
        images=images,
        targets=np.asarray(problem.targets, dtype=np.float32),
        source=None if spec.source is None else str(spec.source),
        inputs=spec.inputs,
        analysis=tuple(analyse(renderer.scenes[0], [p.key for p in spec.parameters]).lines()),
        maps=analysis.maps,
    )


def plugin_name(plugin, kind: str) -> str:
    """A Mitsuba plugin's short name, its class's less `kind` (`WhittedIntegrator`:
    `whitted`, `GaussianFilter`: `gaussian`), lower case."""
    # Mitsuba's C++ plugins print as their class (`PathIntegrator[...]`), where the
    # Python type is a base (`MonteCarloIntegrator`); Python plugins print as theirs.
    name = str(plugin).split("[", 1)[0].strip() or type(plugin).__name__
    return name.removesuffix(kind).lower() or name.lower()


def targets_label(spec: FitSpec) -> str:
    """What a fit's targets are, in a few words: `synthetic` (with its noise), the
    image files' names (the first two, and how many more), or the reference scenes'."""
    kinds = []
    synthetic = [t for t in spec.targets if t.synthetic]
    if synthetic:
        noise = sorted({t.noise for t in synthetic if t.noise})
        kinds.append("synthetic" + (f", noise {', '.join(f'{n:g}' for n in noise)}"
                                    if noise else ""))
    for attribute in ("image", "reference"):
        names = list(dict.fromkeys(pathlib.Path(getattr(t, attribute)).name
                                   for t in spec.targets if getattr(t, attribute) is not None))
        if names:
            more = f" (+{len(names) - 2})" if len(names) > 2 else ""
            kinds.append(", ".join(names[:2]) + more)
    return "; ".join(kinds)


# ------------------------------------------------------------------ the solves
def _dense(problem: Problem, history: History, client=None, cluster=None) -> Solution:
    """optimistix's method on the sums of a few parameters; where the targets have many
    pixels (`coarse_stride`) and the sums stay in Dr.Jit, shading only the samples of
    the pixels kept, first on a regular subset of them (every `stride`-th row and
    column), then from there on all of them, within `max_steps` in all: the final
    values, status and standard errors are the full problem's. A coarse step's history
    entry says its `coarse` stride, and its loss is the subset's scaled by the pixels
    it stands for. With a Dask `client`, the sums come from shards of the targets on
    its workers (`lumo.fitting.shards`), and the dict `cluster` receives the entry
    `cluster` (the result's `settings.cluster`): the shards' targets, the evaluations,
    and the one at which a worker was lost and the fit went on here."""
    level = {"stride": None, "scale": 1.0}

    def hook(x, loss):
        # Once per Jacobian, i.e. once per solver step, at the point it evaluates.
        if level["stride"] is None:
            history.add(x, loss)
        else:
            history.add(x, loss * level["scale"], coarse=level["stride"])

    spec = problem.spec.solver
    shards = None
    state: dict[str, Any] = {"evaluations": 0, "lost": None, "error": None}

    def sharded(made: Residuals, stride=None) -> Residuals:
        # Its sums from the shards; its own where a worker is lost.
        if shards is not None:
            made.source = ClusterSums(shards, stride, made.source, state, problem.renderer)
        return made

    def residuals(mask, stride=None):
        return sharded(Residuals(problem.renderer, problem.targets, problem.sqrt_w, mask,
                                 hook), stride)

    full = residuals(problem.masks)
    # Coarse steps where a subset of the pixels costs less than all of them.
    stride = (coarse_stride(problem.masks)
              if spec.coarse and full.selective else None)
    if client is not None:
        shards = Shards(client, problem.spec, stride)
        sharded(full)
        cluster["cluster"] = state
        state["shards"] = shards.parts
    u, count = problem.unconstrained(problem.x_init), 0
    if stride is not None:
        mask = strided(problem.masks, stride)
        level.update(stride=stride, scale=problem.masks.sum() / mask.sum())
        u, status, count = _optimistix(problem, u, residuals(mask, stride), spec.max_steps)
        level.update(stride=None, scale=1.0)
        if status == "successful" and _converged(problem, u, full):
            return Solution(problem.physical(u), status, count + 1)
    u, status, more = _optimistix(problem, u, full, max(spec.max_steps - count, 1))
    return Solution(problem.physical(u), status, count + more)


# The statuses of a least-squares fit that may have ended in another basin than the
# truth's, whose fit starts again (`_restarts`).
RESTART_ON = ("local_minimum", "stalled")


def _restartable(problem: Problem, solution: Solution, analysis: Analysis) -> bool:
    """Whether a fit should start again from elsewhere: it ended `local_minimum` or
    `stalled`, or, against targets rendered with its own samples (whose truth leaves a
    residual of their noise alone), with residuals above that noise whatever its
    status says (a lobe gone to 0 on the way: `ks F(eta)` with `eta` at its bound)."""
    if analysis.status in RESTART_ON:
        return True
    # A `successful` analysis has found no local minimum already; another status (a
    # parameter named unidentifiable first) has not looked.
    return (solution.status == "successful" and analysis.status != "successful"
            and diagnosis.local_minimum(problem, solution.x) is not None)


def _starts(problem: Problem) -> list[np.ndarray]:
    """The restarts' starts: halfway from the fit's start to the middle of its bounds,
    then that middle (the start where a bound is infinite), inside the bounds; a fit
    tries as many of them as `[solver] restarts` says."""
    lo, hi = problem.packing.bounds().T
    x0 = np.asarray(problem.x_init, dtype=np.float64)
    middle = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), x0)
    inside = 1e-3 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return [np.clip(x, lo + inside, hi - inside) for x in (0.5 * (x0 + middle), middle)]


def _restarts(problem: Problem, solution: Solution, analysis: Analysis, solved, kind,
              history: History) -> tuple[Solution, Analysis, dict]:
    """The fit solved again from each of `_starts` until one ends neither restartable
    nor with a larger loss; the fit with the least loss is kept. Gives it, its
    analysis, and what `settings.restarts` says: each start's values, status and loss,
    and which was kept (0 the first solve). History entries of a restart carry its
    `restart` number."""
    own = problem.x_init
    best = (problem.loss(solution.x), solution, analysis)
    tried = [{"start": problem.values(own), "status": analysis.status, "loss": best[0]}]
    kept = 0
    starts = _starts(problem)[:problem.spec.solver.restarts]
    try:
        for k, start in enumerate(starts, start=1):
            problem.x_init = start
            history.restart = k
            again = solved()
            looked = kind.analyse(problem, again.x, again)
            loss = problem.loss(again.x)
            tried.append({"start": problem.values(start), "status": looked.status,
                          "loss": loss})
            if loss < best[0]:
                best, kept = (loss, again, looked), k
            if not _restartable(problem, again, looked) and kept == k:
                break
    finally:
        problem.x_init = own
        history.restart = None
    return best[1], best[2], {"tried": tried, "kept": kept}


# The most Newton steps on the decorrelated sums after a solve (`_decorrelate`), and the
# share of each value's standard error within which a step ends them.
DECORRELATED_STEPS = 10
# Of the iid standard errors of the step's sums: at fixed samples a path tracer's
# `J_B^T r_A` is rough at a twentieth of a (clustered) standard error, where Newton's
# steps go to and fro (measured on the Cornell box's `alpha`, prb, 64x64 at 16 spp).
SETTLED_WITHIN = 0.25
# The most a decorrelated step moves a value, in its standard errors (the iid ones of
# the step's sums, two to four times smaller than the clustered ones a path tracer's
# pixels give): the root lies a bias from the solve's end (13 clustered standard errors
# for the Cornell box's `alpha` at 16 spp), not across the bounds, where a Jacobian of
# noise may point.
STEP_WITHIN = 10.0


def _decorrelate(problem: Problem, solution: Solution, history: History
                 ) -> tuple[Solution, dict]:
    """The root of `J_B^T r_A` from the solve's end (`Problem.decorrelated`): Newton
    steps `-H^-1 J_B^T r_A` within the bounds, `H` the symmetric part of `J_B^T J_A`
    (the derivative of `J_B^T r_A` to first order; `J_B^T J_B` would count the
    Jacobian's own noise as curvature and shorten every step), until a step moves each
    value by less than `SETTLED_WITHIN` of its standard error, at most
    `DECORRELATED_STEPS`. The solve, on the residuals' own draw, is pulled off the
    truth by its variance; its end is a start near the root. Where `H` is not positive
    definite (a Jacobian all noise), `J_B^T J_B` takes its place. A step longer than
    `STEP_WITHIN` standard errors in some value is shortened to that; steps that do
    not settle leave the fit at the point nearest the root they met (the least
    Newton decrement `g^T H^-1 g`), ended `max_steps_reached`. A solve that did not
    succeed is left as it ended. Gives the solution and what `settings.jacobian`
    says: the draw's seed and spp, the steps, and whether they settled."""
    said = {"seed": problem.jacobian_seed, "spp": problem.renderer.spp, "steps": 0,
            "settled": False}
    if solution.status != "successful":
        return solution, said
    x = solution.x
    nearest = (np.inf, x)
    for _ in range(DECORRELATED_STEPS):
        rows = problem.rows(x)
        own = rows.sensitivity
        assert own is not None  # a decorrelated problem's rows have it
        p = len(x)
        g, h, gram = np.zeros(p), np.zeros((p, p)), np.zeros((p, p))
        squares, count = 0.0, 0
        for b in range(rows.count):
            J, r = rows.make(b)
            g, h, gram = g + J.T @ r, h + J.T @ own(b), gram + J.T @ J
            squares, count = squares + float(r @ r), count + len(r)
        h = 0.5 * (h + h.T)
        if np.linalg.eigvalsh(h).min() <= 0:
            h = gram
        if said["steps"]:
            history.add(x, 0.5 * squares, decorrelated=True)
        step, pinned = problem.gauss_newton_step(x, g, h)
        inverse = np.linalg.pinv(h)
        se = np.sqrt(squares / max(count - p, 1) * np.diag(inverse @ gram @ inverse))
        decrement = float(g @ inverse @ g)
        if decrement < nearest[0]:
            nearest = (decrement, x)
        if np.all(pinned | (np.abs(step) <= SETTLED_WITHIN * se)) or np.all(
                problem.gauss_newton_excess(x, g, h) <= 1.0):
            # Within the noise, or within the solver's tolerance (targets that share
            # the fit's samples though read from files: no noise to measure by).
            said["settled"] = True
            break
        longest = float(np.max(np.abs(step) / np.maximum(se, 1e-300)))
        x = x + step * min(1.0, STEP_WITHIN / longest)
        said["steps"] += 1
    else:
        x = nearest[1]
    # Steps that did not settle ran out as a solve runs out of steps.
    status = solution.status if said["settled"] else "max_steps_reached"
    return Solution(x, status, solution.steps + said["steps"], solution.iterations), said


def _optimistix(problem: Problem, u0, residuals: Residuals, max_steps: int):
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
    x = problem.physical(u)
    _, g, gram = residuals.sums(x, keep=True)
    return bool(np.all(problem.gauss_newton_excess(x, g, gram) <= 1.0))


def _sparse(problem, history: History, client=None, cluster=None) -> Solution:
    """Levenberg-Marquardt on the sparse Jacobian of a texel problem
    (`lumo.fitting.sparse`), from its linearisation at the start."""
    first = problem.linearise(problem.x_init)
    problem.observed_texels = problem.observed(first)
    solver = problem.spec.solver
    # The loss of the targets' float32 rounding: a step predicted to gain less is lost
    # in the renders' own.
    scaled = problem.sqrt_w[:, None, None, None] * problem.targets
    floor = 0.5 * float(np.sum((np.finfo(np.float32).eps * scaled[problem.masks]) ** 2))
    outcome = levenberg_marquardt(
        problem.x_init, problem.lo, problem.hi, problem.linearise, problem.residual_numpy,
        groups(problem.maps), max_steps=solver.max_steps, rtol=solver.rtol,
        atol=solver.atol, on_step=history.add, floor=floor, first=first)
    return Solution(outcome.x, outcome.status, outcome.steps, outcome.iterations)


def _adam(problem: Problem, history: History, client=None, cluster=None) -> Solution:
    """Mitsuba's Adam on the unconstrained `u` of any problem: its scenes rendered by
    `mi.render` (with `[solver] adam_integrator` where given, else the scene's own) and
    differentiated in reverse mode (`Problem.adam_pass`), the usual Mitsuba workflow."""
    spec = problem.spec
    targets = [aligned(t.astype(np.float32), mi.TensorXf) for t in problem.targets]
    weights = [aligned((w * w * m).astype(np.float32), mi.TensorXf)
               for w, m in zip(problem.sqrt_w, problem.masks, strict=True)]
    name = spec.solver.adam_integrator
    try:
        # Mitsuba's usual workflow renders with its own integrator (`prb`).
        integrator = None if name is None else mi.load_dict({"type": name})
    except RuntimeError as exc:
        raise SpecError(f"Mitsuba has no integrator {name!r}", file=spec.source,
                        field="solver.adam_integrator") from exc
    solver = spec.solver
    u, status, steps = solve_adam(
        problem.adam_pass(targets, weights, integrator), problem.unconstrained(problem.x_init),
        max_steps=solver.max_steps, learning_rate=solver.learning_rate,
        decay=solver.learning_rate_decay, rtol=solver.rtol,
        atol=solver.atol, on_step=lambda u, loss: history.add(problem.physical(u), loss))
    problem.after_adam()
    return Solution(problem.physical(u), status, steps)


# The solve of a least-squares method, by the way the problem linearises.
SOLVES = {"dense": _dense, "sparse": _sparse}
