"""A fit through each integrator a scene may name, lumo's own and Mitsuba's: LM's
exactness on targets of its own samples, and LM's and Adam's accuracy on targets of
other samples, in lumo's standard errors.

    .venv/bin/python benchmarks/integrators.py [--resolution 32] [--adam-steps 100]
        [--rates 0.01,0.02,0.05,0.1] [--target-spp 256] [--target-seed 7]
        [--integrators lumo_whitted,prb,...]

The job is `fits/cooktorrance_sphere.toml` (kd, ks, roughness and eta from five
lights) with the scene's `$integrator` switched. `lumo_whitted` traces once and shades
the trace at every step; Mitsuba's integrators render in full, and each column of the
Jacobian is their own `render_forward` (path replay for the `prb` family, naive forward
AD for `direct` and `path`). Per integrator, three rows:

- `lm, same samples`: targets rendered with the fit's own samples, as the fit file
  ships them; exactness (LM can land on them to float precision), not accuracy.
- `lm, other samples`: targets at `--target-spp` spp, seed `--target-seed`; its
  standard errors are the yardstick of the next row.
- `adam, other samples`: Mitsuba's usual workflow (`mi.render`, `dr.backward`, a
  constant learning rate, new samples at every step) for `--adam-steps` steps, at the
  rate of `--rates` whose last values are nearest the truth (printed).

Each row: status, steps, largest relative error, the error in the other-sample LM fit's
standard errors (|value - truth| / se, the worst component; within 2 is what the noise
allows), seconds, and render equivalents in one unit for all rows, a plain render of the
five targets by `lumo_whitted`, measured in this run.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import fair_adam

import lumo
from lumo.fitting.problem import Problem

ROOT = pathlib.Path(__file__).resolve().parent.parent
INTEGRATORS = ("lumo_whitted", "prb", "prb_projective", "direct", "direct_projective", "path")


def fit(spec):
    """`lumo.fit(spec)`, or the exception it raised: one integrator's failure does not
    stop the others' rows."""
    try:
        return lumo.fit(spec)
    except Exception as exc:  # noqa: BLE001  (printed as the row)
        return exc


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=32)
    parser.add_argument("--adam-steps", type=int, default=100)
    parser.add_argument("--integrators", default=",".join(INTEGRATORS))
    fair_adam.add_arguments(parser)
    args = parser.parse_args()
    base = lumo.load_spec(ROOT / "fits" / "cooktorrance_sphere.toml")

    def spec(integrator):
        return base.replace(
            scene_set={**base.scene_set, "integrator": integrator,
                       "resolution": args.resolution},
            solver=dataclasses.replace(base.solver, method="lm"))

    unit = Problem(spec("lumo_whitted")).plain_render_seconds()
    print(f"Cook-Torrance sphere, 5 targets, {args.resolution}x{args.resolution}, "
          f"{base.render.spp} spp; other samples: {args.target_spp} spp, seed "
          f"{args.target_seed}; Adam's rates {', '.join(map(str, args.rates))}; unit: "
          f"lumo_whitted's plain render of the targets, {unit * 1e3:.1f} ms")
    print(f"{'integrator':18} {'fit, targets':24} {'status':18} {'steps':>5} "
          f"{'max rel. error':>14} {'in SE':>7} {'seconds':>8} {'render eq.':>10}")
    for integrator in args.integrators.split(","):
        same = spec(integrator)
        other = fair_adam.other_samples(same, args.target_spp, args.target_seed)
        exact, lm = fit(same), fit(other)
        if isinstance(lm, Exception):
            rows = [("lm, same samples", exact), ("lm, other samples", lm)]
        else:
            ses = fair_adam.standard_errors(lm)
            adams = {rate: fit(fair_adam.adam(other, rate, args.adam_steps))
                     for rate in args.rates}
            rate = fair_adam.best_rate({
                r: (None, float("inf") if isinstance(a, Exception)
                    else fair_adam.final_error_in_se(a, ses)) for r, a in adams.items()})
            rows = [("lm, same samples", exact), ("lm, other samples", lm),
                    (f"adam {rate:g}, other samples", adams[rate])]
        for label, result in rows:
            if isinstance(result, Exception):
                message = str(result).strip().splitlines()[0][:90]
                print(f"{integrator:18} {label:24} failed: {type(result).__name__}: "
                      f"{message}", flush=True)
                continue
            error = max(result.relative_errors().values())
            in_se = ("-" if label.endswith("same samples")
                     else f"{fair_adam.final_error_in_se(result, ses):7.2f}")
            print(f"{integrator:18} {label:24} {result.status:18} {result.steps:5d} "
                  f"{error:14.1e} {in_se:>7} {result.seconds:8.2f} "
                  f"{result.seconds / unit:10.0f}", flush=True)


if __name__ == "__main__":
    main()
