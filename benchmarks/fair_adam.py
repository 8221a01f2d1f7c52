"""What the benchmarks that compare lumo with Adam share: a grid of learning rates whose
best is the baseline, targets the fit did not render, and an error counted in lumo's
standard errors.

lumo's `adam` is Mitsuba's tutorial loop: a constant learning rate (unless `[solver]
learning_rate_decay` is given), new samples at every step (seed + step), the reverse
pass decorrelated by `mi.render`'s `seed_grad`. It cannot land exactly on targets
rendered with the fit's own samples, where LM can: a race to a tight relative error on
such targets measures exactness, not accuracy. Accuracy is raced on targets of other
samples (`other_samples`, e.g. 256 spp, seed 7), to within what their noise allows:
`WITHIN` of the standard errors of lumo's LM fit to the same targets (`error_in_se`).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

RATES = (0.01, 0.02, 0.05, 0.1)  # Mitsuba's tutorials use 0.05
TARGET_SPP, TARGET_SEED = 256, 7
WITHIN = 2.0  # standard errors


def rates(text: str) -> tuple[float, ...]:
    """`--rates 0.01,0.02` as a tuple of floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--rates {text!r}: not a list of numbers") from exc
    if not values or min(values) <= 0:
        raise argparse.ArgumentTypeError(f"--rates {text!r}: rates must be positive")
    return values


def add_arguments(parser: argparse.ArgumentParser, target_spp: int = TARGET_SPP) -> None:
    """`--rates`, `--target-spp`, `--target-seed` and `--within`, with the defaults above."""
    parser.add_argument("--rates", type=rates, default=RATES,
                        help="Adam's learning rates, comma-separated; the best is the baseline")
    parser.add_argument("--target-spp", type=int, default=target_spp,
                        help="spp of the targets of other samples than the fit's "
                             "(0: the fit's own samples)")
    parser.add_argument("--target-seed", type=int, default=TARGET_SEED,
                        help="seed of the targets of other samples than the fit's")
    parser.add_argument("--within", type=float, default=WITHIN,
                        help="accuracy: within this many of lumo's standard errors")


def other_samples(spec, spp: int = TARGET_SPP, seed: int = TARGET_SEED):
    """`spec` with its synthetic targets rendered at `spp` with seed `seed` by the
    scene's own sampler: targets the fit did not render (`spp` 0: `spec` as it is)."""
    if not spp:
        return spec
    return spec.replace(render=dataclasses.replace(spec.render, target_spp=spp,
                                                   target_seed=seed))


def adam(spec, rate: float, steps: int | None = None, integrator: str | None = None):
    """`spec` fitted by lumo's `adam` at the constant learning rate `rate`."""
    solver = dataclasses.replace(
        spec.solver, method="adam", learning_rate=rate, learning_rate_decay=1.0,
        max_steps=spec.solver.max_steps if steps is None else steps,
        adam_integrator=integrator)
    return spec.replace(solver=solver)


def standard_errors(result) -> dict[str, np.ndarray]:
    """Per parameter of an LM fit, its standard errors (NaN where not determined)."""
    out = {}
    for name, p in result.parameters.items():
        se = p.get("standard_error")
        out[name] = np.array([np.nan if s is None else float(s)
                              for s in np.atleast_1d(np.asarray(se, dtype=object))])
    return out


def error_in_se(values: dict, truths: dict, ses: dict[str, np.ndarray]) -> float:
    """The worst `|value - truth| / standard error` over the components of `values`
    (NaN where no standard error is known)."""
    worst = []
    for name, se in ses.items():
        value = np.atleast_1d(np.asarray(values[name], dtype=float))
        truth = np.atleast_1d(np.asarray(truths[name], dtype=float))
        worst.extend(np.abs(value - truth) / se)
    return float(np.max(worst)) if worst else float("nan")


def truths(result) -> dict:
    return {name: p["truth"] for name, p in result.parameters.items()}


def time_within(result, ses: dict[str, np.ndarray], within: float = WITHIN):
    """`(seconds, render equivalents, step)` of the first history entry within `within`
    standard errors of the truth in every component, or None."""
    known = truths(result)
    for entry in result.history:
        if error_in_se(entry["values"], known, ses) <= within:
            return entry["seconds"], entry["render_equivalents"], entry["step"]
    return None


def final_error_in_se(result, ses: dict[str, np.ndarray]) -> float:
    return error_in_se(result.values, truths(result), ses)


def best_rate(outcomes: dict[float, tuple[float | None, float]]) -> float:
    """The rate whose outcome `(seconds to the threshold or None, final error)` is best:
    the fastest of those that reached it, else the smallest final error."""
    return min(outcomes, key=lambda rate: (outcomes[rate][0] is None,
                                           outcomes[rate][0] or 0.0, outcomes[rate][1]))
