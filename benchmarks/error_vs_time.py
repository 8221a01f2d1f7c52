"""Error against run time: each method's time to a relative error of 1e-3 in every
parameter, as ratios to Adam measured in the same run.

    .venv/bin/python benchmarks/error_vs_time.py [FIT.toml ...] [--repeats 3] [-o DIR]

With no fit file it runs the shipped suites: `fits/phong_sphere.toml` and every
`fits/cooktorrance_*.toml`. Every method first runs once untimed, so that the timed
runs pay for no compilation (neither Dr.Jit's kernels nor JAX's solver); that first
run's time is printed too. Times are medians over the repeats; "render equivalents"
divide by the time of one plain render of all the fit's targets, measured by the fit
itself. With `-o DIR`, each timed fit's result.json goes to DIR and `lumo report`
draws the figures from them.

Two Adam baselines, both `mi.ad.Adam` in reverse mode through `mi.render`: `adam`
renders with the fit's own integrator (`lumo_whitted`), `adam-prb` with Mitsuba's
`prb`, as people fit materials in Mitsuba today (the same images for these opaque,
point-lit scenes, so the same steps; only the cost of a step differs).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import statistics

import mitsuba as mi

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent
METHODS = ("lm", "gn", "dogleg", "bfgs", "adam", "adam-prb")
MAX_STEPS = {"adam": 1500, "adam-prb": 1500}
BASELINES = ("adam", "adam-prb")
THRESHOLD = 1e-3


def time_to(result, threshold):
    """Seconds, render equivalents and step of the first history entry with every
    error below `threshold`."""
    for entry in result.history:
        errors = entry.get("errors")
        if errors and max(errors.values()) < threshold:
            return entry["seconds"], entry["render_equivalents"], entry["step"]
    return None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fits", nargs="*")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("-o", "--output", help="save result.json files and a report here")
    args = parser.parse_args()
    fits = [pathlib.Path(f) for f in args.fits] or (
        [ROOT / "fits" / "phong_sphere.toml"]
        + sorted((ROOT / "fits").glob("cooktorrance_*.toml")))
    methods = args.methods.split(",")
    print(f"variant {mi.variant()}; threshold {THRESHOLD:g} relative error in every parameter")
    for fit in fits:
        spec = lumo.load_spec(fit)
        print(f"\n== {fit.name}: {', '.join(p.name for p in spec.parameters)}, "
              f"{len(spec.targets)} targets")
        print(f"{'method':8} {'status':18} {'first run s':>11} {'to 1e-3 s':>10} "
              f"{'render eq.':>10} {'steps':>6} {'adam / method':>14} {'adam-prb / m.':>14}")
        reached = {}
        rows = []
        for method in methods:
            steps = MAX_STEPS.get(method, spec.solver.max_steps)
            run = spec.replace(solver=dataclasses.replace(
                spec.solver, method=method.split("-")[0], max_steps=steps,
                adam_integrator="prb" if method == "adam-prb" else None))
            first = lumo.fit(run)
            timed = []
            for k in range(args.repeats):
                result = lumo.fit(run)
                if args.output:
                    result.save(pathlib.Path(args.output) / f"{fit.stem}_{method}_{k}")
                timed.append(time_to(result, THRESHOLD))
            ok = [t for t in timed if t is not None]
            seconds = statistics.median(t[0] for t in ok) if ok else None
            reached[method] = seconds
            rows.append((method, result.status, first.seconds, seconds,
                         statistics.median(t[1] for t in ok) if ok else None,
                         statistics.median(t[2] for t in ok) if ok else None))
        for method, status, first_s, seconds, equivalents, step in rows:
            if seconds is None:
                print(f"{method:8} {status:18} {first_s:11.3f} {'not reached':>10}")
                continue
            ratios = [f"{reached[b] / seconds:13.1f}x" if reached.get(b) else "-"
                      for b in BASELINES]
            print(f"{method:8} {status:18} {first_s:11.3f} {seconds:10.3f} {equivalents:10.0f} "
                  f"{step:6.0f} {ratios[0]:>14} {ratios[1]:>14}")
    if args.output:
        from lumo.studies.report import report

        for path in report([args.output], pathlib.Path(args.output) / "report"):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
