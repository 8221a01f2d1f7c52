"""Monte Carlo noise: how the fitted values' error falls with spp, and how a
fixed-seed fit differs from one that draws new samples at every evaluation.

    .venv/bin/python benchmarks/mc_noise.py [FIT.toml] [--spp 1,2,4,8,16]

The targets are rendered at the truth with 256 spp and another seed than the fit's
(`target_spp`, `target_seed`), so the fit never sees its own samples: what is left is
the error Monte Carlo noise causes. With a fixed seed every evaluation uses the same
samples, so the objective is smooth and LM converges, to a point biased by that one
draw; with `reseed` each evaluation draws new samples, which Adam averages over its
steps while LM's acceptance tests see noise. Prints the final largest relative error
and the time per (spp, seed mode, method).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fit", nargs="?", default=str(ROOT / "fits" / "phong_sphere.toml"))
    parser.add_argument("--spp", default="1,2,4,8,16")
    parser.add_argument("--adam-steps", type=int, default=400)
    parser.add_argument("-o", "--output", help="save each result.json here")
    args = parser.parse_args()
    spec = lumo.load_spec(args.fit)
    print(f"{pathlib.Path(args.fit).name}: targets at 256 spp, seed 7")
    print(f"{'spp':>4} {'seeds':8} {'method':6} {'status':18} {'steps':>5} "
          f"{'max rel. error':>14} {'seconds':>8}")
    for spp in map(int, args.spp.split(",")):
        for reseed in (False, True):
            render = dataclasses.replace(spec.render, spp=spp, target_spp=256, target_seed=7,
                                         reseed=reseed)
            for method in ("lm", "adam"):
                steps = args.adam_steps if method == "adam" else spec.solver.max_steps
                result = lumo.fit(spec.replace(render=render), method=method, max_steps=steps)
                if args.output:
                    mode = "reseed" if reseed else "fixed"
                    result.save(pathlib.Path(args.output) / f"spp{spp}_{mode}_{method}")
                error = max(result.relative_errors().values())
                print(f"{spp:4d} {'new' if reseed else 'fixed':8} {method:6} {result.status:18} "
                      f"{result.steps:5d} {error:14.2e} {result.seconds:8.2f}")


if __name__ == "__main__":
    main()
