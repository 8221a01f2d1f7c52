"""Error against run time, in two races per fit file, as ratios to Adam's best
learning rate measured in the same run.

    .venv/bin/python benchmarks/error_vs_time.py [FIT.toml ...] [--repeats 3] [-o DIR]
        [--methods lm,adam] [--rates 0.01,0.02,0.05,0.1] [--target-spp 256]
        [--target-seed 7] [--within 2] [--adam-steps 1500] [--resolution N]

- Accuracy (the claim): targets rendered at the truth with other samples than the fit's
  (`target_spp`, `target_seed`: 256 spp, seed 7), each method's time until every
  parameter is within `--within` (2) of the standard errors of lumo's LM fit to the same
  targets (printed), the error the targets' and the fit's noise allow.
- Exactness, same-sample targets: the fit file's targets as shipped (rendered with the
  fit's own samples), time to a relative error of 1e-3 in every parameter. LM can land
  on these exactly; Adam, which draws new samples at every step as Mitsuba's tutorials
  do, cannot, so this row measures exactness, not accuracy.

With no fit file it runs the shipped suites: `fits/phong_sphere.toml` and every
`fits/cooktorrance_*.toml`. Every configuration first runs once untimed, so that the
timed runs pay for no compilation (neither Dr.Jit's kernels nor JAX's solver); that first
run's time is printed too. Times are medians over the repeats; "render equivalents"
divide by the time of one plain render of all the fit's targets, measured by the fit
itself. With `-o DIR`, each timed fit's result.json goes to DIR and `lumo report`
draws the figures from them.

Two Adam baselines, both `mi.ad.Adam` in reverse mode through `mi.render` at a constant
learning rate, each at every rate of `--rates` (the fastest to the threshold is its row,
its rate printed): `adam` renders with the fit's own integrator (`lumo_whitted`),
`adam-prb` with Mitsuba's `prb`, as people fit materials in Mitsuba today (the same
images for these opaque, point-lit scenes, so the same steps; only the cost of a step
differs).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import pathlib
import statistics

import fair_adam
import mitsuba as mi

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent
METHODS = ("lm", "gn", "dogleg", "bfgs", "adam", "adam-prb")
BASELINES = ("adam", "adam-prb")
THRESHOLD = 1e-3  # exactness: relative error in every parameter


def time_to(result, threshold):
    """Seconds, render equivalents and step of the first history entry with every
    relative error below `threshold`."""
    for entry in result.history:
        errors = entry.get("errors")
        if errors and max(errors.values()) < threshold:
            return entry["seconds"], entry["render_equivalents"], entry["step"]
    return None


def race(spec, method, rate, args, goal, label):
    """One configuration: an untimed first fit, then `--repeats` timed ones; `(status,
    first seconds, median (seconds, render equivalents, step) to the goal or None,
    median final error)`, by `goal = (reach, final)`: `reach(result)` is `(seconds,
    equivalents, step)` or None, `final(result)` the error it counts at the end."""
    reach, final = goal
    if method.startswith("adam"):
        run = fair_adam.adam(spec, rate, args.adam_steps,
                             "prb" if method == "adam-prb" else None)
    else:
        run = spec.replace(solver=dataclasses.replace(spec.solver, method=method))
    first = lumo.fit(run)
    timed, errors = [], []
    for k in range(args.repeats):
        result = lumo.fit(run)
        if args.output:
            name = f"{label}_{method}" + (f"_lr{rate:g}" if rate else "") + f"_{k}"
            result.save(pathlib.Path(args.output) / name)
        timed.append(reach(result))
        errors.append(final(result))
    ok = [t for t in timed if t is not None]
    median = tuple(statistics.median(t[i] for t in ok) for i in range(3)) if ok else None
    return result.status, first.seconds, median, statistics.median(errors)


def table(spec, methods, args, goal, label, unit):
    """Every method's row; Adam's at the best of `--rates`."""
    print(f"{'method':8} {'lr':>5} {'status':18} {'first run s':>11} {'to thr. s':>10} "
          f"{'render eq.':>10} {'steps':>6} {'final ' + unit:>11} {'adam / m.':>10} "
          f"{'adam-prb / m.':>13}")
    rows = {}
    for method in methods:
        if method.startswith("adam"):
            outcomes = {rate: race(spec, method, rate, args, goal, label)
                        for rate in args.rates}
            rate = fair_adam.best_rate({r: (o[2] and o[2][0], o[3])
                                        for r, o in outcomes.items()})
            rows[method] = (rate, *outcomes[rate])
        else:
            rows[method] = (None, *race(spec, method, None, args, goal, label))
    for method, (rate, status, first_s, reached, final) in rows.items():
        lr = f"{rate:5g}" if rate else "    -"
        if reached is None:
            print(f"{method:8} {lr} {status:18} {first_s:11.3f} {'not reached':>10} "
                  f"{'':10} {'':6} {final:11.2e}")
            continue
        seconds, equivalents, step = reached
        ratios = [f"{rows[b][3][0] / seconds:9.1f}x" if b in rows and rows[b][3] else "-"
                  for b in BASELINES]
        print(f"{method:8} {lr} {status:18} {first_s:11.3f} {seconds:10.3f} "
              f"{equivalents:10.0f} {step:6.0f} {final:11.2e} {ratios[0]:>10} "
              f"{ratios[1]:>13}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fits", nargs="*")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--adam-steps", type=int, default=1500)
    parser.add_argument("--resolution", type=int, help="the scenes' $resolution")
    parser.add_argument("-o", "--output", help="save result.json files and a report here")
    fair_adam.add_arguments(parser)
    args = parser.parse_args()
    fits = [pathlib.Path(f) for f in args.fits] or (
        [ROOT / "fits" / "phong_sphere.toml"]
        + sorted((ROOT / "fits").glob("cooktorrance_*.toml")))
    methods = args.methods.split(",")
    print(f"variant {mi.variant()}; Adam's learning rates {', '.join(map(str, args.rates))}")
    for fit in fits:
        spec = lumo.load_spec(fit)
        if args.resolution:
            spec = spec.replace(scene_set={**spec.scene_set, "resolution": args.resolution})
        print(f"\n== {fit.name}: {', '.join(p.name for p in spec.parameters)}, "
              f"{len(spec.targets)} targets, {spec.render.spp} spp")

        # -------------------------------- accuracy: targets of other samples
        noisy = fair_adam.other_samples(spec, args.target_spp, args.target_seed)
        reference = lumo.fit(noisy.replace(solver=dataclasses.replace(
            noisy.solver, method="lm")))
        ses = fair_adam.standard_errors(reference)
        print(f"accuracy: targets {args.target_spp} spp, seed {args.target_seed}; threshold "
              f"{args.within:g} of lumo LM's standard errors: "
              + ", ".join(f"{name} {', '.join(f'{s:.3g}' for s in se)}"
                          for name, se in ses.items()))
        goal = (functools.partial(fair_adam.time_within, ses=ses, within=args.within),
                functools.partial(fair_adam.final_error_in_se, ses=ses))
        table(noisy, methods, args, goal, f"{fit.stem}_other", "SE")

        # ------------------------------ exactness: the fit's own samples
        print(f"exactness, same-sample targets (the fit's own samples): threshold "
              f"{THRESHOLD:g} relative error in every parameter")
        goal = (functools.partial(time_to, threshold=THRESHOLD),
                lambda result: max(result.relative_errors().values()))
        table(spec, methods, args, goal, f"{fit.stem}_same", "rel.")
    if args.output:
        from lumo.studies.report import report

        for path in report([args.output], pathlib.Path(args.output) / "report"):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
