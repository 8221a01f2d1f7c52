"""Mitsuba's Cornell box under a path tracer: lumo's fits against targets they did not
render, over seeds, and Mitsuba's tutorial Adam on the same job.

    .venv/bin/python benchmarks/cornell_box.py [--part 1|2] [--seeds 4] [--resolution 64]

`scenes/cornell_box.xml` is `mi.cornell_box()` as XML (Gaussian pixel filter, the
independent sampler). Every fit renders at 16 spp; its targets are the scene's own
renders at the truth with 128 spp and other seeds (`target_spp`, `target_seed`), the
way a user renders a reference.

Part 1, accuracy and calibration: per job (the red wall's colour under `prb`, the large
box as rough aluminium and its GGX `alpha` under `prb` and `path`, the light's radiance
under `prb`) and fit seed, the fit with one draw of samples for residuals and Jacobian
(`[render] decorrelate = false`) and lumo's default (the Jacobian from another draw,
`lumo.fitting.run._decorrelate`): the mean and RMS over seeds and channels of the
z-scores `(value - truth) / standard error`, the worst |z|, the seconds per fit. RMS z
near 1 and mean near 0 are standard errors that hold.

Part 2, against Mitsuba's Adam as its tutorials write it (`mi.ad.Adam`, a constant
learning rate, `mi.render(..., seed=it)`: new samples every iteration, the reverse
pass decorrelated by Mitsuba's `seed_grad`; values clamped to their range), fitting the
red wall and `alpha` jointly from the tutorial's start (the wall at 0.5 gray, `alpha`
0.5), over a grid of learning rates: the error in lumo's standard errors (the worst
over the four values of `|value - truth| / se`) against time, the time each first
reaches 2, and the range over its last 50 iterations; lumo's from its history. Timings
are this machine's, in one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import tempfile
import time

import numpy as np

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "cornell_box.xml"
RED = (0.570068, 0.0430135, 0.0443706)
RADIANCE = (18.387, 13.9873, 6.75357)

JOBS = {  # name: (scene values, parameter table)
    "red wall, prb": ({}, f"""[parameters.red]
key = "red.reflectance.value"
init = [0.3, 0.3, 0.3]
bounds = [0.0, 1.0]
truth = {list(RED)}
"""),
    "alpha, prb": ({"large_box": "conductor"}, """[parameters.alpha]
key = "conductor.alpha.value"
init = 0.5
bounds = [0.01, 1.0]
truth = 0.2
"""),
    "alpha, path": ({"large_box": "conductor", "integrator": "path"}, """[parameters.alpha]
key = "conductor.alpha.value"
init = 0.5
bounds = [0.01, 1.0]
truth = 0.2
"""),
    "radiance, prb": ({}, f"""[parameters.radiance]
key = "light.emitter.radiance.value"
init = [10.0, 10.0, 10.0]
bounds = [0.0, 100.0]
truth = {list(RADIANCE)}
"""),
}


def _spec(folder: pathlib.Path, values: dict, table: str, resolution: int) -> lumo.FitSpec:
    sets = "".join(f'{k} = "{v}"\n' for k, v in values.items())
    path = folder / "fit.toml"
    path.write_text(f"""[scene]
file = "{SCENE}"
[scene.set]
resolution = {resolution}
{sets}[[targets]]
synthetic = true
{table}[render]
spp = 16
target_spp = 128
""")
    return lumo.load_spec(path)


def _z(result) -> np.ndarray:
    out = []
    for p in result.parameters.values():
        value, truth, se = (np.atleast_1d(np.asarray(p[k], dtype=float))
                            for k in ("value", "truth", "standard_error"))
        out.extend((value - truth) / se)
    return np.array(out)


def part1(seeds: int, resolution: int) -> None:
    print(f"Part 1: {resolution}x{resolution}, 16 spp, targets 128 spp of other seeds, "
          f"{seeds} fit seeds")
    print(f"{'job':16} {'Jacobian':12} {'mean z':>7} {'RMS z':>6} {'max |z|':>7} "
          f"{'s / fit':>7}  statuses")
    with tempfile.TemporaryDirectory() as tmp:
        for name, (values, table) in JOBS.items():
            base = _spec(pathlib.Path(tmp), values, table, resolution)
            for decorrelate in (False, True):
                zs, seconds, statuses = [], 0.0, set()
                for k in range(seeds):
                    render = dataclasses.replace(base.render, seed=k, target_seed=100 + k,
                                                 decorrelate=decorrelate)
                    start = time.perf_counter()
                    result = lumo.fit(base.replace(render=render))
                    seconds += time.perf_counter() - start
                    zs.append(_z(result))
                    statuses.add(result.status)
                z = np.concatenate(zs)
                label = "other draw" if decorrelate else "same draw"
                print(f"{name:16} {label:12} {z.mean():7.2f} {np.sqrt(np.mean(z * z)):6.2f} "
                      f"{np.abs(z).max():7.2f} {seconds / seeds:7.1f}  "
                      f"{', '.join(sorted(statuses))}", flush=True)


def _tutorial_adam(resolution: int, lr: float, iterations: int, target: np.ndarray, error):
    """Mitsuba's tutorial loop on the red wall and `alpha`: (seconds, `error` of the
    values `[r, g, b, alpha]`) per iteration."""
    import drjit as dr
    import mitsuba as mi

    scene = mi.load_file(str(SCENE), resolution=resolution, large_box="conductor")
    params = mi.traverse(scene)
    keys = ("red.reflectance.value", "conductor.alpha.value")
    reference = mi.TensorXf(target)
    opt = mi.ad.Adam(lr=lr)
    opt[keys[0]] = mi.Color3f(0.5, 0.5, 0.5)
    opt[keys[1]] = mi.Float(0.5)
    params.update(opt)
    trace, start = [], time.perf_counter()
    for it in range(iterations):
        image = mi.render(scene, params, spp=16, seed=it)
        loss = dr.mean(dr.square(image - reference), axis=None)
        dr.backward(loss)
        opt.step()
        opt[keys[0]] = dr.clip(opt[keys[0]], 0.0, 1.0)
        opt[keys[1]] = dr.clip(opt[keys[1]], 0.01, 1.0)
        params.update(opt)
        red = np.asarray(opt[keys[0]]).reshape(-1)
        alpha = float(np.asarray(opt[keys[1]]).reshape(-1)[0])
        trace.append((time.perf_counter() - start, error(np.array([*red, alpha]))))
    return trace


def part2(resolution: int, iterations: int, rates: list[float]) -> None:
    print(f"\nPart 2: the red wall and alpha jointly, {resolution}x{resolution}, 16 spp, "
          f"targets 128 spp seed 100")
    with tempfile.TemporaryDirectory() as tmp:
        table = JOBS["red wall, prb"][1].replace("init = [0.3, 0.3, 0.3]",
                                                 "init = [0.5, 0.5, 0.5]")
        spec = _spec(pathlib.Path(tmp), {"large_box": "conductor"},
                     table + JOBS["alpha, prb"][1], resolution)
        spec = spec.replace(render=dataclasses.replace(spec.render, target_seed=100))
        start = time.perf_counter()
        result = lumo.fit(spec)
        seconds = time.perf_counter() - start
        target = np.asarray(result.targets[0], dtype=np.float32)
    values = [v for p in result.parameters.values() for v in np.atleast_1d(p["value"])]
    truths = np.array([*RED, 0.2])
    ses = np.array([v for p in result.parameters.values()
                    for v in np.atleast_1d(p["standard_error"])])

    def error(v) -> float:  # the worst |value - truth| in lumo's standard errors
        return float(np.max(np.abs(np.asarray(v, dtype=float) - truths) / ses))

    steps = [(e["seconds"], error([x for v in e["values"].values() for x in np.atleast_1d(v)]))
             for e in result.history]
    reached = next((s for s, e in steps if e <= 2), None)
    print(f"lumo lm: {result.status}, {result.steps} steps in {seconds:.1f} s; standard "
          f"errors {', '.join(f'{s:.3g}' for s in ses)} (r, g, b, alpha); error "
          f"{error(values):.2f} SE at the end, first within 2 SE at "
          f"{'never' if reached is None else f'{reached:.1f} s'}")
    print(f"{'Adam lr':>8} {'SE at 25%':>10} {'50%':>8} {'100%':>8} {'s':>6} "
          f"{'s to 2 SE':>9} {'last 50 iterations, SE':>24}")
    for lr in rates:
        trace = _tutorial_adam(resolution, lr, iterations, target, error)
        errors = np.array([e for _, e in trace])
        reached = next((s for s, e in trace if e <= 2), None)
        tail = errors[-50:]
        print(f"{lr:8.3g} {errors[len(errors) // 4 - 1]:10.3g} {errors[len(errors) // 2 - 1]:8.3g} "
              f"{errors[-1]:8.3g} {trace[-1][0]:6.1f} "
              f"{'never' if reached is None else f'{reached:.1f}':>9} "
              f"{tail.min():14.3g} to {tail.max():.3g}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", type=int, choices=(1, 2))
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--rates", default="0.01,0.02,0.05,0.1")
    args = parser.parse_args()
    if args.part in (None, 1):
        part1(args.seeds, args.resolution)
    if args.part in (None, 2):
        part2(args.resolution, args.iterations, [float(r) for r in args.rates.split(",")])


if __name__ == "__main__":
    main()
