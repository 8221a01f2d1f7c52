"""Time to recover a Cook-Torrance roughness to a relative 1e-3: lumo's LM (`lumo.fit`)
against Mitsuba's usual workflow, on the same geometry and lights, as a ratio in one run.

    .venv/bin/python benchmarks/cooktorrance_lm_vs_adam.py [--repeats 3] [--adam-steps 300]

Both recover the roughness alone (truth 0.2, start 0.3) from the five noise-free
targets of `fits/cooktorrance_sphere.toml` (one point light each, from 20 to 160
degrees off the viewing direction), every other parameter at its truth.

- lumo: `lumo_cooktorrance` rendered by `lumo_whitted`, `lumo.fit` with `method = "lm"`
  (forward-mode Jacobians through the JAX bridge), the fit file's settings.
- Mitsuba: the built-in `roughplastic` with a Beckmann distribution (alpha = m,
  int_ior = eta, diffuse_reflectance = kd) in the same scene, the `prb` integrator,
  `mi.render` in reverse mode and `mi.ad.Adam` on `mat.alpha`, loss the sum over the
  targets of the mean squared pixel error; its targets are rendered by the same pipeline
  at the truth, with the same sampler seed, so they too are noise-free. Adam's learning
  rate is a choice the user must make: each of `--learning-rates` is run, and the best
  is the baseline.

Each method first runs once untimed (Dr.Jit's kernels, JAX's solver compile); the timed
runs' figures are medians. Times also print as render equivalents: seconds over the time
of one plain render of all five targets with the same material and integrator.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import drjit as dr
import mitsuba as mi
import numpy as np
from cooktorrance_common import SPHERE_FIT, load

import lumo

THRESHOLD = 1e-3
TRUTH, START = 0.2, 0.3


def roughness_spec():
    spec = lumo.load_spec(SPHERE_FIT)
    (roughness,) = [p for p in spec.parameters if p.name == "roughness"]
    return spec.replace(parameters=(dataclasses.replace(roughness, init=START, truth=TRUTH),))


def lumo_time_to(spec):
    result = lumo.fit(spec, method="lm")
    for entry in result.history:
        if entry["errors"]["roughness"] < THRESHOLD:
            return entry["seconds"], entry["step"], result
    return None, None, result


def plain_render_seconds(scenes, spp, seed=0, repeats=10):
    for scene in scenes:
        np.asarray(mi.render(scene, spp=spp, seed=seed))  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for scene in scenes:
            np.asarray(mi.render(scene, spp=spp, seed=seed))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


class MitsubaWorkflow:
    """roughplastic + prb + reverse-mode mi.render + mi.ad.Adam, over the five lights."""

    def __init__(self, spec):
        values = dict(spec.scene_set)
        self.spp, self.seed = spec.render.spp, spec.render.seed
        self.scenes = [load("roughplastic", "prb", **{**values, **t.set}) for t in spec.targets]
        self.params = [mi.traverse(s) for s in self.scenes]
        # Targets at the truth (the scene's default roughness is the fit's truth).
        assert all(abs(p["mat.alpha"][0] - TRUTH) < 1e-7 for p in self.params)
        self.targets = [mi.render(s, spp=self.spp, seed=self.seed) for s in self.scenes]
        dr.eval(self.targets)

    def time_to(self, learning_rate, max_steps):
        """Seconds and steps until alpha is within THRESHOLD of the truth (None if never),
        and the last alpha."""
        # The loop of Mitsuba's tutorials: the optimizer holds the parameter under its
        # scene key, `params.update(opt)` hands it to every target's scene, and one
        # backward pass over the summed loss gives its gradient.
        key = "mat.alpha"
        opt = mi.ad.Adam(lr=learning_rate)
        opt[key] = mi.Float(START)
        for params in self.params:
            params.update(opt)
        start = time.perf_counter()
        for step in range(1, max_steps + 1):
            loss = mi.Float(0.0)
            for scene, params, target in zip(self.scenes, self.params, self.targets,
                                             strict=True):
                image = mi.render(scene, params, spp=self.spp, seed=self.seed)
                loss += dr.mean(dr.square(image - target), axis=None)
            dr.backward(loss)
            opt.step()
            opt[key] = dr.clip(opt[key], 0.01, 1.0)
            for params in self.params:
                params.update(opt)
            alpha = float(opt[key][0])
            if abs(alpha - TRUTH) / TRUTH < THRESHOLD:
                return time.perf_counter() - start, step, alpha
        return None, max_steps, alpha


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--adam-steps", type=int, default=300)
    parser.add_argument("--learning-rates", default="0.003,0.01,0.03")
    args = parser.parse_args()
    spec = roughness_spec()
    print(f"variant {mi.variant()}; roughness {START} -> {TRUTH}, threshold {THRESHOLD:g}, "
          f"{len(spec.targets)} targets, {spec.render.spp} spp")

    # ---------------------------------------------------------------- lumo: LM
    lumo_time_to(spec)  # compile
    runs = [lumo_time_to(spec) for _ in range(args.repeats)]
    result = runs[0][2]
    lumo_unit = result.render_seconds
    reached = [r for r in runs if r[0] is not None]
    print(f"\nlumo LM (lumo_cooktorrance, lumo_whitted): status {result.status}, "
          f"{result.steps} steps, final relative error {result.relative_errors()['roughness']:.1e}")
    print(f"  one plain render of the {len(spec.targets)} targets: {lumo_unit * 1e3:.1f} ms")
    if not reached:
        print("  1e-3 not reached")
        return
    lumo_seconds = statistics.median(r[0] for r in reached)
    print(f"  to {THRESHOLD:g}: {lumo_seconds:.3f} s = {lumo_seconds / lumo_unit:.0f} render "
          f"equivalents, step {statistics.median(r[1] for r in reached):.0f} "
          f"(median of {len(reached)})")

    # ------------------------------------------------ Mitsuba: prb + Adam
    mitsuba = MitsubaWorkflow(spec)
    mitsuba_unit = plain_render_seconds(mitsuba.scenes, spec.render.spp)
    print("\nMitsuba (roughplastic, prb, mi.render reverse mode, mi.ad.Adam):")
    print(f"  one plain render of the {len(spec.targets)} targets: {mitsuba_unit * 1e3:.1f} ms")
    mitsuba.time_to(0.01, 3)  # compile
    best = None
    for lr in (float(v) for v in args.learning_rates.split(",")):
        runs = [mitsuba.time_to(lr, args.adam_steps) for _ in range(args.repeats)]
        reached = [r for r in runs if r[0] is not None]
        if not reached:
            print(f"  lr {lr:g}: 1e-3 not reached in {args.adam_steps} steps "
                  f"(last alpha {runs[0][2]:.5f})")
            continue
        seconds = statistics.median(r[0] for r in reached)
        steps = statistics.median(r[1] for r in reached)
        print(f"  lr {lr:g}: to {THRESHOLD:g} in {seconds:.3f} s = "
              f"{seconds / mitsuba_unit:.0f} render equivalents, step {steps:.0f}")
        if best is None or seconds < best[0]:
            best = (seconds, lr, steps)
    if best is None:
        print("\nAdam reached 1e-3 at no learning rate tried: no ratio")
        return
    seconds, lr, steps = best
    print(f"\ntime to {THRESHOLD:g} in roughness, Mitsuba's best (Adam lr {lr:g}) / lumo's LM: "
          f"{seconds / lumo_seconds:.1f} (seconds), "
          f"{(seconds / mitsuba_unit) / (lumo_seconds / lumo_unit):.1f} (render equivalents)")


if __name__ == "__main__":
    main()
