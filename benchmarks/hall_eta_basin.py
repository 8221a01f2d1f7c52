"""eta's basin of attraction through a glass sphere, and a coarse scan that finds a start.

    .venv/bin/python benchmarks/hall_eta_basin.py [FIT.toml] [--truths 1.05,1.5,2.4]
        [--starts 1.02,1.1,...] [--scan 12]

For each true eta, LM (the fit file's solver) runs from each start and the table says
where it ended: eta's basin is bounded (DESIGN.md), and from far enough LM settles in
another minimum. Then the prototype of a start search for `lumo.fit`: the loss at
`--scan` values of eta spread evenly over the parameter's bounds, the best of them
taken as LM's start. It prints the
scan's cost in renders (one primal render of the targets per point) and seconds, where
LM went from there, and the total against the plain fit from the file's start.

The scan is written here, not in `lumo.fit`, because lumo's fitting core is another
engineer's; the proposal for `lumo/fitting.py` is in the issue's closing note.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import time

import numpy as np

import lumo
from lumo.fitting.problem import Problem

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _with(spec, truth, init):
    (p,) = spec.parameters
    return spec.replace(parameters=(dataclasses.replace(p, truth=truth, init=init),))


def scan_start(spec, points: int):
    """The best by loss of `points` values spread evenly over the parameter's bounds
    (cell centres; in log for a log transform); also the scan's seconds and renders."""
    start = time.perf_counter()
    problem = Problem(spec)
    (p,) = spec.parameters
    lo, hi = p.bounds
    t = (np.arange(points) + 0.5) / points
    candidates = (np.exp(np.log(lo) + (np.log(hi) - np.log(lo)) * t) if p.transform == "log"
                  else lo + (hi - lo) * t)
    losses = [problem.loss(np.array([x])) for x in candidates]
    best = candidates[int(np.argmin(losses))]
    return best, time.perf_counter() - start, problem.renderer.renders


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fit", nargs="?", default=str(ROOT / "fits" / "hall_sphere_eta.toml"))
    parser.add_argument("--truths", default="1.05,1.5,2.4")
    parser.add_argument("--starts", default="1.02,1.1,1.2,1.35,1.7,2.0,2.6,2.95")
    parser.add_argument("--scan", type=int, default=12)
    args = parser.parse_args()
    spec = lumo.load_spec(args.fit)
    starts = [float(s) for s in args.starts.split(",")]
    print(f"{pathlib.Path(args.fit).name}: LM from each start (relative error of eta)")
    print(f"{'truth':>6} " + " ".join(f"{s:>8.2f}" for s in starts))
    for truth in map(float, args.truths.split(",")):
        errors = [lumo.fit(_with(spec, truth, s)).relative_errors()["eta"] for s in starts]
        print(f"{truth:6.2f} " + " ".join(f"{e:8.1e}" for e in errors))

    print(f"\ncoarse scan ({args.scan} points), then LM from its best point")
    print(f"{'truth':>6} {'scan best':>9} {'scan s':>7} {'renders':>7} {'LM steps':>8} "
          f"{'error':>8} {'LM s':>6}")
    for truth in map(float, args.truths.split(",")):
        far = spec.parameters[0].bounds[1] * 0.98  # a start far from every truth
        best, seconds, renders = scan_start(_with(spec, truth, far), args.scan)
        result = lumo.fit(_with(spec, truth, best))
        print(f"{truth:6.2f} {best:9.3f} {seconds:7.2f} {renders:7d} {result.steps:8d} "
              f"{result.relative_errors()['eta']:8.1e} {result.seconds:6.2f}")


if __name__ == "__main__":
    main()
