"""The named methods: optimistix's least-squares solvers, and Mitsuba's Adam.

A method takes the problem in the unconstrained coordinates `u` and returns where it
ended, how (`status`), and a per-step history. lumo configures these solvers; it does
not write its own.

- `lm`, `gn`, `dogleg`: optimistix's `LevenbergMarquardt`, `GaussNewton` and `Dogleg`
  on the residuals; `bfgs`: optimistix's `BFGS` on the loss `0.5 |r|^2` (its gradient
  comes from reverse mode through the bridge). The whole loop is compiled by JAX
  (`optx.least_squares`, `optx.minimise`); each step's time, renders and loss are
  recorded by the residuals' callback (`lumo.fitting.bridge.Residuals`'s hook), once per
  evaluation.
- `adam`: `mi.ad.Adam` in Dr.Jit's reverse mode through `mi.render`, the usual
  Mitsuba workflow, as the baseline. The learning rate decays exponentially to 1% of
  its start over `max_steps`; it stops once every `u` moves less than
  `atol + rtol |u|` for 10 steps in a row.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.fitting.params import coded_to_physical
from lumo.render.arrays import aligned

OnStep = Callable[[dict], None]

LEAST_SQUARES_METHODS = ("lm", "gn", "dogleg")
MINIMISER_METHODS = ("bfgs",)
METHODS = LEAST_SQUARES_METHODS + MINIMISER_METHODS + ("adam",)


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


@dataclasses.dataclass(frozen=True)
class Solution:
    """Where a method ended (`u`, unconstrained), how (`status`), after how many steps,
    and the history of its steps."""

    u: np.ndarray
    status: str
    steps: int
    history: list[dict]


def _status_name(result) -> str:
    import optimistix as optx

    # On the items' integer values: `result == item` dispatches a JAX comparison apiece.
    value = int(np.asarray(result._value))
    for name, item in optx.RESULTS._name_to_item.items():
        if int(np.asarray(item._value)) == value:
            return name
    return "unknown"


def physical(u, codes, lo, hi):
    """`x` from `u` in `jnp` (`lumo.fitting.params.coded_to_physical`)."""
    import jax.numpy as jnp

    return coded_to_physical(u, codes, lo, hi, jnp)


def residuals(u, args):
    """The fit's residuals at `x(u)`, reduced (`lumo.fitting.bridge.Residuals`): `P + 1` numbers
    with the loss, gradient and Gauss-Newton matrix of the full ones."""
    from lumo.fitting.bridge import reduced_residuals_by_id

    rid, codes, lo, hi = args
    return reduced_residuals_by_id(physical(u, codes, lo, hi), rid)


def _solve(u0, args, method, rtol, atol, max_steps):
    import jax.numpy as jnp
    import optimistix as optx

    solver = _optimistix_solver(method, rtol, atol)
    if method in MINIMISER_METHODS:
        def loss(y, a):
            r = residuals(y, a)
            return 0.5 * jnp.sum(r * r)

        sol = optx.minimise(loss, solver, u0, args, max_steps=max_steps, throw=False)
    else:
        sol = optx.least_squares(residuals, solver, u0, args, max_steps=max_steps,
                                 throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


@functools.cache
def _compiled_solve():
    import jax

    # Module-level and keyed only by the static configuration and the number of
    # parameters, so a second fit with as many reuses the compiled solver.
    return jax.jit(_solve, static_argnums=(2, 3, 4, 5))


def solve_optimistix(u0: np.ndarray, args: tuple, *, method: str, max_steps: int,
                     rtol: float, atol: float) -> tuple[np.ndarray, str, int]:
    """Minimise `0.5 |residuals(u)|^2` with an optimistix solver (`lm`, `gn`, `dogleg`,
    `bfgs`), the whole loop compiled by JAX.

    Arguments:
        u0: the start, unconstrained.
        args: `(id, codes, lo, hi)` as NumPy (or JAX) arrays: the id of the fit's registered
            `lumo.fitting.bridge.Residuals`, and the packing's transforms.

    Returns:
        The last accepted `u`, the status name, and the number of steps.
    """
    if method not in LEAST_SQUARES_METHODS + MINIMISER_METHODS:
        raise ValueError(f"unknown optimistix method {method!r}")
    u, result, steps = _compiled_solve()(np.asarray(u0, dtype=np.float64), args, method,
                                         float(rtol), float(atol), int(max_steps))
    status = _status_name(result)
    if status == "nonlinear_max_steps_reached":
        status = "max_steps_reached"
    return np.asarray(u), status, int(steps)


def solve_adam(loss_and_backward, u0: np.ndarray, *, max_steps: int, learning_rate: float,
               rtol: float, atol: float, record: Callable[[np.ndarray, float | None], dict],
               on_step: OnStep | None = None) -> Solution:
    """Minimise with `mi.ad.Adam`.

    Arguments:
        loss_and_backward: `u (mi.Float, gradient enabled) -> loss (float)`; it must
            run `dr.backward` on the loss so that `dr.grad(u)` holds the gradient.
        record: `(u, loss or None) -> history entry`.
    """
    opt = mi.ad.Adam(lr=learning_rate)
    opt["u"] = aligned(np.asarray(u0, dtype=np.float32), mi.Float)
    decay = 0.01 ** (1.0 / max(max_steps, 1))
    history: list[dict] = []
    still, steps, status = 0, 0, "max_steps_reached"
    previous = np.asarray(u0, dtype=np.float64)
    while steps < max_steps:
        # The pass that gives the gradient at u_k also gives the loss at u_k: the
        # history entry of step k costs no extra render.
        loss = loss_and_backward(opt["u"])
        history.append(record(previous, loss))
        history[-1]["step"] = steps
        if on_step:
            on_step(history[-1])
        opt.step()
        opt.set_learning_rate(learning_rate * decay ** (steps + 1))
        steps += 1
        u = np.asarray(opt["u"], dtype=np.float64)
        still = still + 1 if np.all(np.abs(u - previous) <= atol + rtol * np.abs(u)) else 0
        previous = u
        if still >= 10:
            status = "successful"
            break
    dr.eval()
    history.append(record(previous, None))
    history[-1]["step"] = steps
    return Solution(previous, status, steps, history)
