"""The named methods: optimistix's least-squares solvers, and Mitsuba's Adam.

A method takes the problem in the unconstrained coordinates `u` and returns where it
ended, how (`status`), and a per-step history. lumo configures these solvers; it does
not write its own.

- `lm`: `optimistix.LevenbergMarquardt`, driven step by step (`init`, `step`,
  `terminate`) so that each step's time, renders and loss are recorded.
- `adam`: `mi.ad.Adam` in Dr.Jit's reverse mode through `mi.render`, the usual
  Mitsuba workflow, as the baseline. The learning rate decays exponentially to 1% of
  its start over `max_steps`; it stops once every `u` moves less than
  `atol + rtol |u|` for 10 steps in a row.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

OnStep = Callable[[dict], None]


@dataclasses.dataclass(frozen=True)
class Outcome:
    u: np.ndarray
    status: str
    steps: int
    history: list[dict]


def _status_name(result) -> str:
    import optimistix as optx

    for name, item in optx.RESULTS._name_to_item.items():
        if bool(result == item):
            return name
    return "unknown"


def solve_least_squares(residual, u0: np.ndarray, *, method: str, max_steps: int,
                        rtol: float, atol: float, record: Callable[[np.ndarray], dict],
                        on_step: OnStep | None = None) -> Outcome:
    """Minimise `0.5 |residual(u)|^2` with an optimistix least-squares solver.

    Arguments:
        residual: a JAX function `u -> r` (float64).
        record: `(u, loss or None) -> history entry`, called with each evaluated point.
    """
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    if method != "lm":
        raise ValueError(f"unknown least-squares method {method!r}")
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)

    def fn(y, args):
        return residual(y), None

    y = jnp.asarray(u0, dtype=jnp.float64)
    f_struct = jax.ShapeDtypeStruct(jax.eval_shape(residual, y).shape, jnp.float64)
    options: dict = {}
    tags: frozenset = frozenset()
    state = solver.init(fn, y, None, options, f_struct, None, tags)
    step = eqx.filter_jit(lambda y, state: solver.step(fn, y, None, options, state, tags))
    terminate = eqx.filter_jit(lambda y, state: solver.terminate(fn, y, None, options, state, tags))

    history = [record(np.asarray(y), None)]
    if on_step:
        on_step(history[-1])
    steps, status = 0, "max_steps_reached"
    while steps < max_steps:
        y, state, _ = step(y, state)
        steps += 1
        history.append(record(np.asarray(state.y_eval), None))
        history[-1]["step"] = steps
        if on_step:
            on_step(history[-1])
        done, result = terminate(y, state)
        if bool(done):
            status = _status_name(result)
            break
    # optimistix's `y` is the last accepted point; `y_eval` may be a rejected trial.
    return Outcome(np.asarray(y), status, steps, history)


def solve_adam(loss_and_backward, u0: np.ndarray, *, max_steps: int, learning_rate: float,
               rtol: float, atol: float, record: Callable[[np.ndarray, float | None], dict],
               on_step: OnStep | None = None) -> Outcome:
    """Minimise with `mi.ad.Adam`.

    Arguments:
        loss_and_backward: `u (mi.Float, gradient enabled) -> loss (float)`; it must
            run `dr.backward` on the loss so that `dr.grad(u)` holds the gradient.
        record: `(u, loss or None) -> history entry`.
    """
    import drjit as dr
    import mitsuba as mi

    opt = mi.ad.Adam(lr=learning_rate)
    opt["u"] = mi.Float(np.asarray(u0, dtype=np.float32))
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
    return Outcome(previous, status, steps, history)


def now() -> float:
    return time.perf_counter()
