"""A fit through each integrator a scene may name: lumo's own and Mitsuba's.

    .venv/bin/python benchmarks/integrators.py [--resolution 32] [--adam-steps 100]

The job is `fits/cooktorrance_sphere.toml` (kd, ks, roughness and eta from five
lights, targets with the fit's own samples) with the scene's `$integrator` switched.
`lumo_whitted` traces once and shades the trace at every step; Mitsuba's integrators
render in full, and each column of the Jacobian is their own `render_forward` (path
replay for the `prb` family, naive forward AD for `direct` and `path`). Each row is
one fit: its status, steps, largest relative error, seconds, and render equivalents in
one unit for all rows, a plain render of the five targets by `lumo_whitted`, measured
in this run. Adam (through `mi.render` and `dr.backward`, Mitsuba's usual workflow) runs
`--adam-steps` steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import lumo
from lumo.fitting.problem import Problem

ROOT = pathlib.Path(__file__).resolve().parent.parent
INTEGRATORS = ("lumo_whitted", "prb", "prb_projective", "direct", "direct_projective", "path")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=32)
    parser.add_argument("--adam-steps", type=int, default=100)
    args = parser.parse_args()
    base = lumo.load_spec(ROOT / "fits" / "cooktorrance_sphere.toml")

    def spec(integrator, method="lm"):
        steps = args.adam_steps if method == "adam" else base.solver.max_steps
        return base.replace(
            scene_set={**base.scene_set, "integrator": integrator,
                       "resolution": args.resolution},
            solver=dataclasses.replace(base.solver, method=method, max_steps=steps))

    unit = Problem(spec("lumo_whitted")).plain_render_seconds()
    print(f"Cook-Torrance sphere, 5 targets, {args.resolution}x{args.resolution}, "
          f"{base.render.spp} spp; unit: lumo_whitted's plain render of the targets, "
          f"{unit * 1e3:.1f} ms")
    print(f"{'integrator':18} {'method':6} {'status':18} {'steps':>5} {'max rel. error':>14} "
          f"{'seconds':>8} {'render eq.':>10}")
    for integrator in INTEGRATORS:
        for method in ("lm", "adam"):
            result = lumo.fit(spec(integrator, method))
            error = max(result.relative_errors().values())
            print(f"{integrator:18} {method:6} {result.status:18} {result.steps:5d} "
                  f"{error:14.1e} {result.seconds:8.2f} {result.seconds / unit:10.0f}",
                  flush=True)


if __name__ == "__main__":
    main()
