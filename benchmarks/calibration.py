"""Accuracy and standard errors against targets the fit did not render.

    .venv/bin/python benchmarks/calibration.py [--fits 20] [--kind samples]
        [--sampler ldsampler] [--spp 8] [--resolution 96] [-o DIR]

The job: a Cook-Torrance sphere (`scenes/cooktorrance_sphere.xml`) under three lights
(20, 60 and 100 degrees from the camera), `kd`, `ks`, `roughness` and `eta` fitted
from 30% or more off (`fits/cooktorrance_sphere.toml`'s starts), at `--spp` samples
per pixel and `--resolution`; `ks`, `roughness` and `eta` are reported. (With a light
at 160 degrees the highlight lies on the silhouette, whose pixels' Monte Carlo noise
is far larger, and the fit's errors are 10 to 100 times these.)
Fit `k` of `--fits` takes fit seed `k` and targets of one `--kind`:

- `samples`: rendered at the truth by the scene as declared (its integrator, its
  sampler) at `--target-spp` (64) with target seed `1000 + k`: lumo's renderer with
  other samples;
- `path`: rendered by Mitsuba's `path` integrator likewise, seed `2000 + k` (another
  renderer's image of the same scene; with the same seed it is `samples`' image, to
  float rounding: both draw the same numbers for the same direct light);
- `noise`: the fit's own samples plus Gaussian pixel noise of sigma 0.02.

Per parameter it prints the median relative error, the RMS over the fits of the
z-score `(fitted - truth) / standard error` (1 when the standard errors are right),
the mean z (0 when the fit is unbiased), the median render equivalents and the
statuses. `--sampler` is the fit's sampler (`[render] sampler`; `scene` keeps the
scene's). The fits run one after another in this process; the first one's compiling
counts in its seconds.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import pathlib

import numpy as np

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent
NAMES = ("ks", "roughness", "eta")
LIGHTS = (20, 60, 100)


def job(k: int, *, kind: str, sampler: str, spp: int, resolution: int,
        target_spp: int = 64) -> lumo.FitSpec:
    """Fit `k` of the study: its seed, its targets' samples."""
    base = lumo.load_spec(ROOT / "fits" / "cooktorrance_sphere.toml")
    parameters = list(base.parameters)
    if kind == "path":
        targets = tuple(lumo.TargetSpec(reference=base.scene,
                                        reference_set={"integrator": "path"},
                                        set={"light_angle": a}) for a in LIGHTS)
    else:
        noise = 0.02 if kind == "noise" else 0.0
        targets = tuple(lumo.TargetSpec(synthetic=True, set={"light_angle": a},
                                        noise=noise, noise_seed=1000 + k + i)
                        for i, a in enumerate(LIGHTS))
    render = dataclasses.replace(
        base.render, spp=spp, seed=k, resolution=(resolution, resolution),
        target_spp=None if kind == "noise" else target_spp,
        target_seed={"noise": None, "samples": 1000 + k, "path": 2000 + k}[kind])
    if sampler != "current":
        render = dataclasses.replace(render, sampler=sampler)
    return base.replace(targets=targets, parameters=tuple(parameters), render=render)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fits", type=int, default=20)
    parser.add_argument("--kind", choices=("samples", "path", "noise"), default="samples")
    parser.add_argument("--sampler", default="current")
    parser.add_argument("--spp", type=int, default=8)
    parser.add_argument("--resolution", type=int, default=96)
    parser.add_argument("--target-spp", type=int, default=64,
                        help="the targets' spp (high: what is left is the fit's own noise)")
    parser.add_argument("-o", "--output", help="save each result.json under this folder")
    args = parser.parse_args()
    errors, z, equivalents, statuses = collections.defaultdict(list), \
        collections.defaultdict(list), [], collections.Counter()
    seconds = []
    for k in range(args.fits):
        spec = job(k, kind=args.kind, sampler=args.sampler, spp=args.spp,
                   resolution=args.resolution, target_spp=args.target_spp)
        result = lumo.fit(spec)
        if args.output:
            result.save(pathlib.Path(args.output) / f"fit{k:02d}")
        statuses[result.status] += 1
        equivalents.append(result.to_json()["render_equivalents"])
        seconds.append(result.seconds)
        se = dict(zip(result.uncertainty["labels"], result.uncertainty["standard_errors"],
                      strict=True)) if result.uncertainty else {}
        line = []
        for name in NAMES:
            p = result.parameters[name]
            errors[name].append(abs(p["value"] - p["truth"]) / abs(p["truth"]))
            if se.get(name):
                z[name].append((p["value"] - p["truth"]) / se[name])
            line.append(f"{name} {p['value']:.5f} ± {se.get(name) or float('nan'):.1e}")
        print(f"fit {k:2d}  {result.status:12}  " + "  ".join(line), flush=True)
    print(f"\n{args.kind} targets ({args.target_spp} spp), sampler {args.sampler}, "
          f"{args.spp} spp, "
          f"{args.resolution}x{args.resolution}, {args.fits} fits: "
          + ", ".join(f"{n} {s}" for s, n in statuses.items()))
    print(f"{'':22}" + "".join(f"{n:>11}" for n in NAMES))
    print(f"{'median rel. error':22}"
          + "".join(f"{np.median(errors[n]):11.2e}" for n in NAMES))
    print(f"{'RMS z':22}" + "".join(f"{np.sqrt(np.mean(np.square(z[n]))):11.2f}"
                                    if z[n] else f"{'-':>11}" for n in NAMES))
    print(f"{'mean z':22}" + "".join(f"{np.mean(z[n]):11.2f}" if z[n] else f"{'-':>11}"
                                     for n in NAMES))
    print(f"median render equivalents {np.median(equivalents):.1f} (of a render at "
          f"{args.spp} spp), median seconds {np.median(seconds):.2f}")


if __name__ == "__main__":
    main()
