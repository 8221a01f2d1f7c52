"""Monte Carlo noise: how the fitted values' error falls with spp, counted in the
standard errors lumo reports, for LM with fixed samples, LM with new samples at every
evaluation, and Adam at the best of a grid of learning rates.

    .venv/bin/python benchmarks/mc_noise.py [FIT.toml] [--spp 1,2,4,8,16]
        [--adam-steps 400] [--rates 0.01,0.02,0.05,0.1] [--target-spp 256]
        [--target-seed 7] [--resolution N] [-o DIR]

The targets are rendered at the truth with 256 spp and another seed than the fit's
(`target_spp`, `target_seed`), so the fit never sees its own samples: what is left is
the error Monte Carlo noise causes. Per spp, three fits:

- `lm`, fixed samples (lumo's default): every evaluation uses the same samples, so the
  objective is smooth and LM converges; its Jacobian is drawn apart from its residuals
  (`[render] decorrelate`). Its standard errors are the yardstick of the row.
- `lm`, `reseed`: each evaluation draws new samples; LM's acceptance tests see noise.
- `adam`: Mitsuba's tutorial loop (a constant learning rate, new samples at every step,
  `seed_grad`), at each rate of `--rates` for `--adam-steps` steps; the row is the rate
  whose last values are nearest the truth (in the yardstick's standard errors).

Prints per (spp, fit) the status, steps, the final largest relative error, the same in
the fixed-sample LM fit's standard errors (|value - truth| / se, the worst component;
within 2 is what the noise allows) and the seconds.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import fair_adam

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fit", nargs="?", default=str(ROOT / "fits" / "phong_sphere.toml"))
    parser.add_argument("--spp", default="1,2,4,8,16")
    parser.add_argument("--adam-steps", type=int, default=400)
    parser.add_argument("--resolution", type=int, help="the scene's $resolution")
    parser.add_argument("-o", "--output", help="save each result.json here")
    fair_adam.add_arguments(parser)
    args = parser.parse_args()
    spec = lumo.load_spec(args.fit)
    if args.resolution:
        spec = spec.replace(scene_set={**spec.scene_set, "resolution": args.resolution})
    spec = fair_adam.other_samples(spec, args.target_spp, args.target_seed)
    print(f"{pathlib.Path(args.fit).name}: targets at {args.target_spp} spp, seed "
          f"{args.target_seed}; Adam {args.adam_steps} steps at the best of rates "
          f"{', '.join(map(str, args.rates))}; 'in SE': |value - truth| / the fixed-sample "
          f"LM fit's standard error, worst component")
    print(f"{'spp':>4} {'samples':8} {'method':12} {'status':18} {'steps':>5} "
          f"{'max rel. error':>14} {'in SE':>7} {'seconds':>8}")

    def save(result, name):
        if args.output:
            result.save(pathlib.Path(args.output) / name)

    for spp in map(int, args.spp.split(",")):
        fixed = spec.replace(render=dataclasses.replace(spec.render, spp=spp))
        rows = []
        lm = lumo.fit(fixed, method="lm")
        save(lm, f"spp{spp}_fixed_lm")
        ses = fair_adam.standard_errors(lm)
        rows.append(("fixed", "lm", lm))
        render = dataclasses.replace(fixed.render, reseed=True)
        reseeded = lumo.fit(fixed.replace(render=render), method="lm")
        save(reseeded, f"spp{spp}_reseed_lm")
        rows.append(("new", "lm", reseeded))
        adams = {rate: lumo.fit(fair_adam.adam(fixed, rate, args.adam_steps))
                 for rate in args.rates}
        rate = fair_adam.best_rate({r: (None, fair_adam.final_error_in_se(a, ses))
                                    for r, a in adams.items()})
        save(adams[rate], f"spp{spp}_adam_lr{rate:g}")
        rows.append(("new", f"adam lr {rate:g}", adams[rate]))
        for samples, method, result in rows:
            error = max(result.relative_errors().values())
            print(f"{spp:4d} {samples:8} {method:12} {result.status:18} {result.steps:5d} "
                  f"{error:14.2e} {fair_adam.final_error_in_se(result, ses):7.2f} "
                  f"{result.seconds:8.2f}", flush=True)


if __name__ == "__main__":
    main()
