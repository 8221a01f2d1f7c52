"""Render throughput of lumo_cooktorrance against Mitsuba's roughconductor and
roughplastic (Beckmann), on the same scene, as ratios measured in one run.

    .venv/bin/python benchmarks/cooktorrance_throughput.py [--resolution 256] [--spp 16]

The scene is `scenes/cooktorrance_sphere.xml` (a sphere under one point light, seen
orthographically), rendered with each material in turn, under lumo's `lumo_whitted` and
under Mitsuba's `direct` integrator. Each configuration renders once untimed (kernel
compilation), then the configurations take turns, `--repeats` rounds of one render
each, so that a change in the machine's load falls on all of them alike. The figures
are medians, in million samples (camera rays) per second; the ratio is the median over
the rounds of lumo's rate over the other's. A ratio above 1 means lumo's BSDF renders
faster.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mitsuba as mi
import numpy as np
from cooktorrance_common import load

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)

MATERIALS = (None, "roughconductor", "roughplastic")  # None: lumo_cooktorrance


def render_seconds(scene, spp):
    start = time.perf_counter()
    np.asarray(mi.render(scene, spp=spp))  # np.asarray waits for the kernels
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--light-angle", type=float, default=30.0)
    args = parser.parse_args()
    samples = args.resolution**2 * args.spp
    print(f"variant {mi.variant()}; {args.resolution}x{args.resolution} pixels, {args.spp} spp, "
          f"{args.repeats} rounds")
    print(f"{'integrator':13} {'material':20} {'ms/render':>10} {'Msamples/s':>11} "
          f"{'lumo / this':>12}")
    for integrator in ("lumo_whitted", "direct"):
        scenes = {m: load(m, integrator, resolution=args.resolution,
                          light_angle=args.light_angle) for m in MATERIALS}
        for scene in scenes.values():
            render_seconds(scene, args.spp)  # compile
        times = {m: [] for m in MATERIALS}
        for _ in range(args.repeats):
            for m, scene in scenes.items():
                times[m].append(render_seconds(scene, args.spp))
        for m in MATERIALS:
            seconds = statistics.median(times[m])
            ratio = statistics.median(t / t_lumo for t, t_lumo in zip(times[m], times[None],
                                                                  strict=True))
            print(f"{integrator:13} {m or 'lumo_cooktorrance':20} {seconds * 1e3:10.2f} "
                  f"{samples / seconds / 1e6:11.1f} {ratio:12.2f}")


if __name__ == "__main__":
    main()
