"""Time to recover a Beckmann roughness (truth 0.2, start 0.3): lumo's LM (`lumo.fit`)
against Mitsuba's usual workflow (`roughconductor`'s `alpha`, `prb`, `mi.ad.Adam` at the
best of a grid of learning rates), on the same geometry and lights, as a ratio in one run.

    .venv/bin/python benchmarks/cooktorrance_lm_vs_adam.py [--repeats 3] [--adam-steps 300]
        [--rates 0.01,0.02,0.05,0.1] [--target-spp 256] [--target-seed 7] [--within 2]
        [--resolution N]

Both fit the roughness alone from five targets of `fits/cooktorrance_sphere.toml`'s
scene (one point light each, from 20 to 160 degrees off the viewing direction), every
other parameter at its truth.

- lumo: `lumo_cooktorrance` rendered by `lumo_whitted`, `lumo.fit` with `method = "lm"`
  (forward-mode Jacobians through the JAX bridge), the fit file's settings.
- Mitsuba: the built-in `roughconductor` with a Beckmann distribution (alpha = m, a
  rough mirror) in the same scene, the `prb` integrator, `mi.render` in reverse mode and
  `mi.ad.Adam` on `mat.alpha.value` as Mitsuba's tutorials write the loop (a constant rate, a
  new seed per iteration, the reverse pass decorrelated by `seed_grad`), loss the sum over
  the targets of the mean squared pixel error. Mitsuba's derivative of this `alpha` is
  right; that of `roughplastic`'s, which this benchmark used to fit, is 58% off. The two
  pipelines' materials differ (lumo's has a diffuse lobe and a dielectric Fresnel term):
  each recovers the same roughness from its own renders.

Two races, each pipeline's targets rendered by itself at the truth:

- Accuracy (the claim): targets of other samples (`--target-spp` spp, seed
  `--target-seed`), time until the roughness is within a relative error the noise allows:
  `--within` (2) of the standard error of lumo's LM fit to its targets, over the truth
  (printed), the same threshold for both.
- Exactness, same-sample targets: targets with the fits' own samples (the fit file's
  spp and seed), time to a relative error of 1e-3. LM lands on them exactly; Adam, new
  samples at every step, cannot: a row about exactness, not accuracy.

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
import fair_adam
import mitsuba as mi
import numpy as np
from cooktorrance_common import SPHERE_FIT, load

import lumo

THRESHOLD = 1e-3  # exactness: relative error
TRUTH, START = 0.2, 0.3


def roughness_spec(resolution: int | None):
    spec = lumo.load_spec(SPHERE_FIT)
    (roughness,) = [p for p in spec.parameters if p.name == "roughness"]
    spec = spec.replace(parameters=(dataclasses.replace(roughness, init=START, truth=TRUTH),))
    if resolution:
        spec = spec.replace(scene_set={**spec.scene_set, "resolution": resolution})
    return spec


def lumo_time_to(spec, threshold):
    result = lumo.fit(spec, method="lm")
    for entry in result.history:
        if entry["errors"]["roughness"] < threshold:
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
    """roughconductor + prb + reverse-mode mi.render + mi.ad.Adam, over the five lights."""

    KEY = "mat.alpha.value"  # roughconductor's alpha is a texture

    def __init__(self, spec, target_spp: int, target_seed: int):
        values = dict(spec.scene_set)
        self.spp, self.seed = spec.render.spp, spec.render.seed
        self.scenes = [load("roughconductor", "prb", **{**values, **t.set})
                       for t in spec.targets]
        self.params = [mi.traverse(s) for s in self.scenes]
        # Targets at the truth (the scene's default roughness is the fit's truth).
        assert all(abs(p[self.KEY][0] - TRUTH) < 1e-7 for p in self.params)
        self.targets = [mi.render(s, spp=target_spp, seed=target_seed) for s in self.scenes]
        dr.eval(self.targets)

    def time_to(self, learning_rate, max_steps, threshold):
        """Seconds and steps until alpha is within `threshold` (relative) of the truth
        (None if never), and the last alpha."""
        # The loop of Mitsuba's tutorials: the optimizer holds the parameter under its
        # scene key, `params.update(opt)` hands it to every target's scene, one
        # backward pass over the summed loss gives its gradient, and every iteration
        # renders with a new seed (`mi.render` draws the reverse pass's from another).
        key = self.KEY
        opt = mi.ad.Adam(lr=learning_rate)
        opt[key] = mi.Float(START)
        for params in self.params:
            params.update(opt)
        start = time.perf_counter()
        for step in range(1, max_steps + 1):
            loss = mi.Float(0.0)
            for scene, params, target in zip(self.scenes, self.params, self.targets,
                                             strict=True):
                image = mi.render(scene, params, spp=self.spp, seed=self.seed + step)
                loss += dr.mean(dr.square(image - target), axis=None)
            dr.backward(loss)
            opt.step()
            opt[key] = dr.clip(opt[key], 0.01, 1.0)
            for params in self.params:
                params.update(opt)
            alpha = float(opt[key][0])
            if abs(alpha - TRUTH) / TRUTH < threshold:
                return time.perf_counter() - start, step, alpha
        return None, max_steps, alpha


def race(spec, args, threshold, target_spp, target_seed):
    """lumo's LM and Mitsuba's Adam at each rate, to `threshold` (relative error in
    the roughness); prints each and the ratio of the best."""
    # ---------------------------------------------------------------- lumo: LM
    lumo_time_to(spec, threshold)  # compile
    runs = [lumo_time_to(spec, threshold) for _ in range(args.repeats)]
    result = runs[0][2]
    lumo_unit = result.render_seconds
    reached = [r for r in runs if r[0] is not None]
    print(f"lumo LM (lumo_cooktorrance, lumo_whitted): status {result.status}, "
          f"{result.steps} steps, final relative error "
          f"{result.relative_errors()['roughness']:.1e}; one plain render of the "
          f"{len(spec.targets)} targets: {lumo_unit * 1e3:.1f} ms")
    if not reached:
        print(f"  {threshold:.2g} not reached")
        return
    lumo_seconds = statistics.median(r[0] for r in reached)
    print(f"  to {threshold:.2g}: {lumo_seconds:.3f} s = {lumo_seconds / lumo_unit:.0f} "
          f"render equivalents, step {statistics.median(r[1] for r in reached):.0f} "
          f"(median of {len(reached)})")

    # ------------------------------------------------ Mitsuba: prb + Adam
    mitsuba = MitsubaWorkflow(spec, target_spp, target_seed)
    mitsuba_unit = plain_render_seconds(mitsuba.scenes, spec.render.spp)
    print(f"Mitsuba (roughconductor, prb, mi.render reverse mode, mi.ad.Adam); one plain "
          f"render of the {len(spec.targets)} targets: {mitsuba_unit * 1e3:.1f} ms")
    mitsuba.time_to(0.01, 3, threshold)  # compile
    outcomes = {}
    for lr in args.rates:
        runs = [mitsuba.time_to(lr, args.adam_steps, threshold) for _ in range(args.repeats)]
        reached = [r for r in runs if r[0] is not None]
        last = abs(runs[0][2] - TRUTH) / TRUTH
        if not reached:
            print(f"  lr {lr:g}: {threshold:.2g} not reached in {args.adam_steps} steps "
                  f"(last alpha {runs[0][2]:.5f})")
            outcomes[lr] = (None, last)
            continue
        seconds = statistics.median(r[0] for r in reached)
        steps = statistics.median(r[1] for r in reached)
        print(f"  lr {lr:g}: to {threshold:.2g} in {seconds:.3f} s = "
              f"{seconds / mitsuba_unit:.0f} render equivalents, step {steps:.0f} "
              f"({len(reached)} of {len(runs)} runs)")
        outcomes[lr] = (seconds, last)
    lr = fair_adam.best_rate(outcomes)
    seconds = outcomes[lr][0]
    if seconds is None:
        print(f"Adam reached {threshold:.2g} at no learning rate tried: no ratio")
        return
    print(f"time to {threshold:.2g} in roughness, Mitsuba's best (Adam lr {lr:g}) / lumo's "
          f"LM: {seconds / lumo_seconds:.1f} (seconds), "
          f"{(seconds / mitsuba_unit) / (lumo_seconds / lumo_unit):.1f} (render equivalents)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--adam-steps", type=int, default=300)
    parser.add_argument("--resolution", type=int, help="the scene's $resolution")
    fair_adam.add_arguments(parser)
    args = parser.parse_args()
    spec = roughness_spec(args.resolution)
    print(f"variant {mi.variant()}; roughness {START} -> {TRUTH}, {len(spec.targets)} "
          f"targets, {spec.render.spp} spp; Adam's rates {', '.join(map(str, args.rates))}")

    # ---------------------------------- accuracy: targets of other samples
    other = fair_adam.other_samples(spec, args.target_spp, args.target_seed)
    reference = lumo.fit(other, method="lm")
    (se,) = fair_adam.standard_errors(reference)["roughness"]
    threshold = args.within * se / TRUTH
    print(f"\n== accuracy: targets {args.target_spp} spp, seed {args.target_seed}; "
          f"threshold {args.within:g} x lumo LM's standard error {se:.3g} / truth = "
          f"relative {threshold:.2g}")
    race(other, args, threshold, args.target_spp, args.target_seed)

    # ---------------------------------- exactness: the fit's own samples
    print(f"\n== exactness, same-sample targets (the fits' own samples): threshold "
          f"{THRESHOLD:g}")
    race(spec, args, THRESHOLD, spec.render.spp, spec.render.seed)


if __name__ == "__main__":
    main()
