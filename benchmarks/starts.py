"""Fits from anywhere: a grid of starts across each shipped fit's bounds, the count
that recover the truth, and their cost, with and without restarts.

    .venv/bin/python benchmarks/starts.py [FIT.toml ...] [--levels 3] [--restarts 0,2]

For each fit file (default: the shipped fits whose targets are synthetic with the fit's
own samples, so the truth is known exactly), every scalar parameter starts at each of
`--levels` points across its bounds (10%, 50% and 90% of the way for 3; the points of
a log scale where the bounds span more than a factor of 100), one start per point of
the grid over the parameters (a colour's channels move together). A fit recovers when
every value is within 1e-3 relative of its truth. Prints, per fit and `[solver]
restarts`, the starts recovered, the median and worst render equivalents, and the
statuses of those that did not.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import itertools
import pathlib
import statistics

import numpy as np

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEFAULT = ("phong_sphere", "phong_shadow", "cooktorrance_sphere", "hall_sphere_eta",
           "hall_sphere_highlight")


def _levels(lo: float, hi: float, count: int) -> list[float]:
    shares = np.linspace(0.1, 0.9, count)
    if lo > 0 and hi / lo > 100:
        return [float(lo * (hi / lo) ** s) for s in shares]
    return [float(lo + s * (hi - lo)) for s in shares]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fits", nargs="*")
    parser.add_argument("--levels", type=int, default=3)
    parser.add_argument("--restarts", default="0,2")
    args = parser.parse_args()
    paths = [pathlib.Path(f) for f in args.fits] or [ROOT / "fits" / f"{n}.toml"
                                                     for n in DEFAULT]
    print(f"{'fit':24} {'restarts':>8} {'recovered':>10} {'median r.eq.':>12} "
          f"{'worst r.eq.':>11}  not recovered")
    for path in paths:
        spec = lumo.load_spec(path)
        grids = [_levels(*p.bounds, args.levels) for p in spec.parameters]
        for restarts in (int(r) for r in args.restarts.split(",")):
            solver = dataclasses.replace(spec.solver, restarts=restarts)
            ok, costs, missed = 0, [], collections.Counter()
            starts = list(itertools.product(*grids))
            for start in starts:
                parameters = tuple(
                    dataclasses.replace(p, init=v if np.ndim(p.init) == 0
                                        else (v,) * len(p.init))
                    for p, v in zip(spec.parameters, start, strict=True))
                result = lumo.fit(spec.replace(parameters=parameters, solver=solver))
                costs.append(result.history[-1]["render_equivalents"] if result.history
                             else 0.0)
                errors = result.relative_errors() or {}
                if errors and max(errors.values()) < 1e-3:
                    ok += 1
                else:
                    missed[result.status] += 1
            print(f"{path.stem:24} {restarts:8d} {ok:4d} of {len(starts):<4d} "
                  f"{statistics.median(costs):12.0f} {max(costs):11.0f}  "
                  f"{', '.join(f'{k} {v}' for k, v in missed.items())}", flush=True)


if __name__ == "__main__":
    main()
