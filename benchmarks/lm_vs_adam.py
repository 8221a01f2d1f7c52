"""LM against Adam on the default Phong fit: time and renders to reach an accuracy.

    .venv/bin/python benchmarks/lm_vs_adam.py [--repeats 3]

Both methods start from the same point of `fits/phong_sphere.toml` (ks 50% off, n a
factor 2 off). For each, the time (and render count) of the first step whose largest
relative parameter error falls below 1e-2 and 1e-3, and the time of one plain render of
the same scene measured in the same run, so that times also print as render
equivalents. Figures are medians over the repeats; the first repeat also pays for
kernel compilation and is reported separately.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mitsuba as mi
import numpy as np

import lumo
from lumo.fitting import Problem
from lumo.spec import default_spec_path

THRESHOLDS = (1e-2, 1e-3)


def first_below(result, truth, threshold):
    for entry in result.history:
        errs = [abs(entry["values"][k] - truth[k]) / abs(truth[k]) for k in truth]
        if max(errs) < threshold:
            return entry["seconds"], entry["renders"], entry["step"]
    return None


def plain_render_seconds(spec, repeats=20):
    problem = Problem(spec)
    scene = problem.renderer.scenes[0]
    mi.render(scene, spp=spec.render.spp)  # compile
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        np.asarray(mi.render(scene, spp=spec.render.spp))
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--adam-steps", type=int, default=400)
    args = parser.parse_args()
    spec = lumo.load_spec(default_spec_path())
    truth = {p.name: p.truth for p in spec.parameters}
    render_s = plain_render_seconds(spec)
    print(f"variant {mi.variant()}; one plain render of one target: {render_s * 1e3:.2f} ms")
    print(f"(a fit over {len(spec.targets)} targets renders each; render equivalents below "
          f"are seconds / (targets x one render))")
    unit = render_s * len(spec.targets)
    for method, steps in (("lm", spec.solver.max_steps), ("adam", args.adam_steps)):
        rows = []
        for _ in range(args.repeats):
            result = lumo.fit(spec, method=method, max_steps=steps)
            rows.append((result, [first_below(result, truth, t) for t in THRESHOLDS]))
        first, rest = rows[0], rows[1:] or rows
        print(f"\n{method}: status {first[0].status}, {first[0].steps} steps, "
              f"final errors {first[0].relative_errors()}")
        print(f"  first run (with compilation): {first[0].seconds:.3f} s")
        for i, t in enumerate(THRESHOLDS):
            reached = [r[1][i] for r in rest if r[1][i] is not None]
            if not reached:
                print(f"  to {t:g}: not reached in {steps} steps")
                continue
            seconds = statistics.median(x[0] for x in reached)
            renders = statistics.median(x[1] for x in reached)
            step = statistics.median(x[2] for x in reached)
            print(f"  to {t:g}: {seconds:.3f} s = {seconds / unit:.0f} render equivalents, "
                  f"{renders:.0f} renders, step {step:.0f} (median of {len(reached)})")


if __name__ == "__main__":
    main()
