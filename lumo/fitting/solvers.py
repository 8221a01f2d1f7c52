"""The named methods: optimistix's least-squares solvers, and Mitsuba's Adam.

A method takes the problem in the unconstrained coordinates `u` and returns where it
ended, how (`status`), and a per-step history. lumo configures these solvers; it does
not write its own.

- `lm`, `gn`, `dogleg`: optimistix's `LevenbergMarquardt`, `GaussNewton` and `Dogleg`
  on the residuals; `bfgs`: optimistix's `BFGS` on the loss `0.5 |r|^2`. The solver is
  stepped through its `init`, `step` and `terminate` as optimistix's own loop does,
  each compiled by JAX; at each step the host evaluates the reduced residuals and their
  Jacobian (`lumo.fitting.residuals.Residuals.reduced`) at the point the solver asks
  for, and the step sees them as the residual function, linear in the physical values
  and exact there (`r + J (x(u) - x)`: the value and Jacobian a callback would give).
  The compiled steps hold no callback, so they are exported once per configuration
  (`jax.export`, kept in `cache_dir()`) and a new process loads them instead of
  tracing the solver again.
- `adam`: `mi.ad.Adam` in Dr.Jit's reverse mode through `mi.render`, the usual
  Mitsuba workflow, as the baseline, as Mitsuba's tutorials run it: a constant
  learning rate unless `learning_rate_decay` asks for a geometric one, new samples at
  every step (the problem's `adam_pass`); it stops once every `u` moves less than
  `atol + rtol |u|` for 10 steps in a row.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import pathlib
import pickle
import platform
import re
import tempfile
from collections.abc import Callable
from importlib import metadata

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.fitting.params import coded_to_physical
from lumo.fitting.spec.schema import LEAST_SQUARES_METHODS, MINIMISER_METHODS
from lumo.render.arrays import aligned


def _optimistix_solver(method: str, rtol: float, atol: float):
    import equinox as eqx
    import optimistix as optx

    solvers = {"lm": optx.LevenbergMarquardt, "gn": optx.GaussNewton,
               "dogleg": optx.Dogleg, "bfgs": optx.BFGS}
    if method not in solvers:
        raise ValueError(f"unknown optimistix method {method!r}; expected one of {tuple(solvers)}")
    solver = solvers[method](rtol=rtol, atol=atol)
    if method in ("lm", "dogleg"):
        # A trust-region step is taken when it does not raise the loss (a ratio of
        # actual to predicted reduction >= 0, as in Madsen, Nielsen and Tingleff's
        # LM), not only above 0.01. At the solution the predicted reduction falls
        # below the float32 rounding of the renders, a step no longer changes the
        # image, and only a taken step can end the fit.
        solver = eqx.tree_at(lambda s: s.search.low_cutoff, solver, 0.0)
    return solver


def _results() -> dict[int, str]:
    """optimistix's result names by code."""
    import optimistix as optx

    return {int(np.asarray(item._value)): name
            for name, item in optx.RESULTS._name_to_item.items()}


def physical(u, codes, lo, hi):
    """`x` from `u` in `jnp` (`lumo.fitting.params.coded_to_physical`)."""
    import jax.numpy as jnp

    return coded_to_physical(u, codes, lo, hi, jnp)


def cache_dir() -> pathlib.Path:
    """Where lumo keeps what it compiles once: `$LUMO_CACHE_DIR`, else
    `$XDG_CACHE_HOME/lumo`, else `~/.cache/lumo`."""
    if os.environ.get("LUMO_CACHE_DIR"):
        return pathlib.Path(os.environ["LUMO_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "lumo"


_compilation_cache = False


def use_compilation_cache() -> None:
    """Let JAX keep its compiled programs in `cache_dir()/jax` from now on, unless the
    process has a cache of its own. lumo's commands call this (in a process of their
    own); a program that imports lumo decides for itself."""
    global _compilation_cache
    _compilation_cache = True


def _float64():
    """JAX's float64 for the solver's steps, within a `with` block only: a fit leaves
    the process's setting (`jax_enable_x64`) as it found it. The images stay float32 in
    Dr.Jit."""
    import jax

    return jax.enable_x64(True)


def _configure_jax() -> None:
    import jax

    # jax's `Config` stub declares none of its options as attributes.
    if (_compilation_cache
            and jax.config.jax_compilation_cache_dir is None):  # type: ignore[attr-defined]
        jax.config.update("jax_compilation_cache_dir", str(cache_dir() / "jax"))
        # The steps compile in a fraction of a second, under JAX's default threshold.
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)


@dataclasses.dataclass(frozen=True)
class _Steps:
    """A method's compiled `init(u, codes, lo, hi)` and `step(u, leaves, r, J, x, codes,
    lo, hi)`, each returning `(leaves, x, done, result)` (`step` the new `u` first):
    the solver's state as its array leaves, the physical point whose residuals the next
    step needs, whether it terminates, and its result's code."""

    init: Callable
    step: Callable
    results: dict[int, str]  # optimistix's result names by code


def _key(method: str, rtol: float, atol: float, size: int) -> str:
    """The cache file's name: the configuration, and what the compiled steps depend on
    (the libraries' versions, the platform, the code of this module and the
    transforms')."""
    import jax

    from lumo.fitting import params

    versions = [metadata.version(name) for name in
                ("jax", "jaxlib", "optimistix", "equinox", "lineax")]
    digest = hashlib.sha256()
    for part in (*versions, platform.machine(),
                 jax.devices()[0].device_kind, pathlib.Path(__file__).read_bytes(),
                 pathlib.Path(params.__file__).read_bytes()):
        digest.update(part if isinstance(part, bytes) else str(part).encode())
    return f"solve-{method}-{size}-{float(rtol)!r}-{float(atol)!r}-{digest.hexdigest()[:16]}"


def _export(function, *args):
    """`jax.export` of `function` at `args`, allowing the custom calls it makes (LAPACK's,
    which the cache key ties to this jaxlib)."""
    import jax

    checks = []
    while True:
        try:
            return jax.export.export(jax.jit(function), disabled_checks=checks)(*args)
        except ValueError as exc:
            names = sorted(set(re.findall(r"custom_call @(\w+)", str(exc))))
            if not names or any(jax.export.DisabledSafetyCheck.custom_call(n) in checks
                                for n in names):
                raise
            checks += [jax.export.DisabledSafetyCheck.custom_call(n) for n in names]


def _build(method: str, rtol: float, atol: float, size: int):
    """The method's `init` and `step` exported (`jax.export.Exported`), and the result
    names by code."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import jax.tree_util as jtu
    import optimistix as optx

    solver = _optimistix_solver(method, rtol, atol)
    least_squares = method in LEAST_SQUARES_METHODS
    tags: frozenset[object] = frozenset()
    f_struct = jax.ShapeDtypeStruct((size + 1,) if least_squares else (), jnp.float64)

    def model(u, args):
        # The residuals near the point `x` they were evaluated at, as a function of `u`.
        r, J, x, codes, lo, hi = args
        m = r + J @ (physical(u, codes, lo, hi) - x)
        return (m if least_squares else 0.5 * jnp.sum(m * m)), None

    def fresh(u, args):
        return solver.init(model, u, args, {}, f_struct, None, tags)

    def judged(u, state, args):
        # As optimistix's loop: termination judged with the step's input `u`, and a
        # non-finite `u` is the result `nonfinite`.
        done, result = solver.terminate(model, u, args, {}, state, tags)
        result = optx.RESULTS.where(jnp.all(jnp.isfinite(u)), result, optx.RESULTS.nonfinite)
        dynamic, _ = eqx.partition(state, eqx.is_array)
        codes, lo, hi = args[3:]
        return (jtu.tree_leaves(dynamic), physical(state.y_eval, codes, lo, hi), done,
                result._value)

    def init(u, codes, lo, hi):
        args = (jnp.zeros(size + 1), jnp.zeros((size + 1, size)), jnp.zeros(size), codes,
                lo, hi)
        return judged(u, fresh(u, args), args)

    def step(u, leaves, r, J, x, codes, lo, hi):
        args = (r, J, x, codes, lo, hi)
        dynamic, static = eqx.partition(fresh(u, args), eqx.is_array)
        state = eqx.combine(jtu.tree_unflatten(jtu.tree_structure(dynamic), leaves), static)
        new_u, state, _ = solver.step(model, u, args, {}, state, tags)
        return (new_u, *judged(u, state, args))

    u = jnp.zeros(size)
    codes, bounds = jnp.zeros(size, dtype=jnp.int64), jnp.zeros(size)
    leaves = jax.eval_shape(init, u, codes, bounds, bounds)[0]
    leaves = [jnp.zeros(leaf.shape, leaf.dtype) for leaf in leaves]
    return (_export(init, u, codes, bounds, bounds),
            _export(step, u, leaves, jnp.zeros(size + 1), jnp.zeros((size + 1, size)), u,
                    codes, bounds, bounds), _results())


@functools.cache
def _steps(method: str, rtol: float, atol: float, size: int) -> _Steps:
    """The method's compiled steps: loaded from `cache_dir()`, else built and kept there
    (a cache that cannot be written or read is built again)."""
    import jax

    _configure_jax()
    path = cache_dir() / "solve" / f"{_key(method, rtol, atol, size)}.bin"
    try:
        init, step, results = pickle.loads(path.read_bytes())
        init, step = (jax.export.deserialize(bytearray(b)) for b in (init, step))
    except Exception:  # absent, or unreadable: build it
        with _float64():
            init, step, results = _build(method, rtol, atol, size)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=path.parent, delete=False) as tmp:
                tmp.write(pickle.dumps((bytes(init.serialize()), bytes(step.serialize()),
                                        results)))
            os.replace(tmp.name, path)
        except OSError:
            pass
    steps = _Steps(jax.jit(init.call), jax.jit(step.call), results)
    # Compiled now: at a start, and at a step from there.
    u, codes, bounds = np.zeros(size), np.zeros(size, dtype=np.int64), np.ones(size)
    with _float64():
        leaves, x, _, _ = _host(steps.init(u, codes, bounds - 1.0, bounds))
        steps.step(u, leaves, np.zeros(size + 1), np.zeros((size + 1, size)), x, codes,
                   bounds - 1.0, bounds)
    return steps


def _host(outputs):
    """A step's outputs as NumPy arrays: the next step's inputs are then host arrays
    at every call, as at the call that compiled it (JAX compiles a function again for
    arrays it placed on a device itself)."""
    import jax

    return jax.device_get(outputs)


def prepare(method: str, rtol: float, atol: float, size: int) -> _Steps:
    """Ready the method for `size` parameters: import JAX and load (or build) its
    compiled steps, so that the solve itself starts at once."""
    if method not in LEAST_SQUARES_METHODS + MINIMISER_METHODS:
        raise ValueError(f"unknown optimistix method {method!r}")
    return _steps(method, float(rtol), float(atol), int(size))


def solve_optimistix(u0: np.ndarray, reduced: Callable, codes, lo, hi, *, method: str,
                     max_steps: int, rtol: float, atol: float) -> tuple[np.ndarray, str, int]:
    """Minimise `0.5 |r(x(u))|^2` with an optimistix solver (`lm`, `gn`, `dogleg`,
    `bfgs`), stepped as optimistix's loop steps it.

    Arguments:
        u0: the start, unconstrained.
        reduced: `x -> (r, J)`, the reduced residuals and their Jacobian in the
            physical values (`lumo.fitting.residuals.Residuals.reduced`).
        codes, lo, hi: the packing's transforms (`lumo.fitting.params.Packing.arrays`).

    Returns:
        The last accepted `u`, the status name, and the number of steps. The solve
        also ends, `successful`, where the residuals and Jacobian at a new point are
        those of the last point evaluated, bit for bit: the renders resolve no change
        there, and the solver's ratio test rejects every step it could take
        (`lumo.fitting.diagnosis` checks the Gauss-Newton step from the end).
    """
    steps = prepare(method, rtol, atol, len(u0))
    codes = np.asarray(codes, dtype=np.int64)
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    u = np.asarray(u0, dtype=np.float64)
    successful = next(code for code, name in steps.results.items() if name == "successful")
    count = 0
    last = None  # the last point evaluated, and its residuals
    with _float64():
        leaves, x, done, result = _host(steps.init(u, codes, lo, hi))
        while not bool(done) and int(result) == successful and count < max_steps:
            x = np.asarray(x, dtype=np.float64)
            r, J = reduced(x)
            if last is not None and not np.array_equal(x, last[0]) and \
                    np.array_equal(r, last[1]) and np.array_equal(J, last[2]):
                # The renders show no change between two points: the solver's steps are
                # below what they resolve, and no step can be judged any more. It ends
                # at its last accepted point; the evaluation counts as a step (the
                # fit's history has it).
                done = True
                count += 1
                break
            last = (x, r, J)
            u, leaves, x, done, result = _host(steps.step(u, leaves, r, J, x, codes, lo, hi))
            count += 1
    status = steps.results.get(int(result), "unknown")
    if status == "successful" and not bool(done):
        status = "max_steps_reached"
    return np.asarray(u), status, count


def solve_adam(loss_and_backward, u0: np.ndarray, *, max_steps: int, learning_rate: float,
               rtol: float, atol: float, decay: float = 1.0,
               on_step: Callable[[np.ndarray, float | None], None]) -> tuple[np.ndarray, str, int]:
    """Minimise with `mi.ad.Adam`.

    Arguments:
        loss_and_backward: `(u (mi.Float, gradient enabled), step) -> loss (float)`;
            it must run `dr.backward` on the loss so that `dr.grad(u)` holds the
            gradient, and may draw new samples at every `step`.
        decay: the learning rate at the last step as a share of the first, reached
            geometrically (1: constant, as in Mitsuba's tutorials).
        on_step: `(u, loss)` at each step's `u`, with the loss there; and at the end,
            with None (a loss not evaluated).

    Returns:
        The last `u`, the status name, and the number of steps.
    """
    opt = mi.ad.Adam(lr=learning_rate)
    opt["u"] = aligned(np.asarray(u0, dtype=np.float32), mi.Float)
    rate = decay ** (1.0 / max(max_steps, 1))
    still, steps, status = 0, 0, "max_steps_reached"
    previous = np.asarray(u0, dtype=np.float64)
    while steps < max_steps:
        # The pass that gives the gradient at u_k also gives the loss at u_k: the
        # history entry of step k costs no extra render.
        loss = loss_and_backward(opt["u"], steps)
        on_step(previous, loss)
        opt.step()
        if rate != 1.0:
            opt.set_learning_rate(learning_rate * rate ** (steps + 1))
        steps += 1
        u = np.asarray(opt["u"], dtype=np.float64)
        still = still + 1 if np.all(np.abs(u - previous) <= atol + rtol * np.abs(u)) else 0
        previous = u
        if still >= 10:
            status = "successful"
            break
    dr.eval()
    on_step(previous, None)
    return previous, status, steps
