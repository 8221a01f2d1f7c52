"""Texture maps: time to an accuracy on the observed texels that the noise allows, and
to exactness on targets of the fit's own samples, lumo's `lm` (the sparse Jacobian and
its normal equations, `lumo.fitting.sparse`) against Mitsuba's usual workflow (`adam`
with `prb`, reverse mode, at the best of a grid of learning rates), on the same job, in
one run; with peak memory, and a step's cost in render equivalents against a fit of the
same scene's constants.

    .venv/bin/python benchmarks/textures.py [--sizes 64 256 512] [--adam-seconds 300]
        [--rates 0.01,0.02,0.05,0.1] [--target-spp 64] [--target-seed 7] [--within 2]

The job, at each texture size S: `scenes/phong_textured_plane.xml` (a square filling
the view, S x S pixels, 4 spp), a kd map (RGB) and a ks map of S x S texels with one
exponent n (truth 12), `scenes/textures/make_maps.py`'s maps at that size; three point
lights (targets rendered at the truth); every texel starts flat (kd 0.3, ks 0.4), n at
8. Unknowns: 4 S^2 + 1 (16 385, 262 145 and 1 048 577). Two races per size:

- Accuracy (the claim): targets of other samples (`--target-spp` spp, seed
  `--target-seed`), time until the RMS relative error of kd and of ks on the observed
  texels is within `--within` (2) times the same RMS of the standard errors of lumo's
  LM fit (RMS of the texels' standard errors over RMS of the truth, printed per map).
- Exactness, same-sample targets: targets with the fit's own samples, time to an RMS
  relative error of 1e-3. LM lands on these exactly; Adam, new samples at every step as
  Mitsuba's tutorials do, cannot: this race is exactness, not accuracy.

- lumo: `method = "lm"` (the fit's sampler, multijitter).
- Adam: `method = "adam"`, `adam_integrator = "prb"`, the scene's sampler, a constant
  learning rate; its rate is the best of `--rates` at the smallest size, per race (each
  run for `--adam-seconds` at most), then that rate at the larger sizes. A run that does
  not reach the threshold within `--adam-seconds` gives a bound: its ratio is "> x".

Each job runs in a process of its own (`--job`), after one untimed warm-up fit at a
small size in that process (Dr.Jit's kernels); its peak memory is that process's peak
resident set (`ru_maxrss`), printed with the peak of a process that only loaded the
scene and targets (`--job base`), the difference being the fit's own.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import pathlib
import resource
import subprocess
import sys
import tempfile

import fair_adam
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLD = 1e-3


def _maps(size: int) -> dict[str, np.ndarray]:
    spec = importlib.util.spec_from_file_location(
        "make_maps", ROOT / "scenes" / "textures" / "make_maps.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.maps(size)


def job_spec(size: int, directory: pathlib.Path, method: str, learning_rate: float = 0.05,
             max_steps: int = 100, constants: bool = False, target_spp: int = 0,
             target_seed: int = fair_adam.TARGET_SEED):
    import lumo
    from lumo.io import write_exr

    paths = {}
    for name, texels in _maps(size).items():
        if name.startswith("phong_"):
            paths[name] = write_exr(directory / f"{name}_{size}.exr", texels)
    kd, ks = paths["phong_kd"], paths["phong_ks"]
    n = lumo.ParameterSpec("n", "mat.n", 8.0, (1.0, 1000.0), 12.0)
    scene = ROOT / "scenes" / "phong_textured_plane.xml"
    if constants:  # the same scene with constants: kd (RGB), ks and n, optimistix's lm
        xml = scene.read_text()
        start, end = xml.index('        <texture type="bitmap" name="kd">'), xml.index(
            '        <float name="n"')
        scene = directory / "constants.xml"
        scene.write_text(xml[:start] + '        <rgb name="kd" value="0.2, 0.3, 0.4"/>\n'
                         '        <float name="ks" value="0.5"/>\n' + xml[end:])
        parameters = (lumo.ParameterSpec("kd", "mat.kd", (0.3,) * 3, (0.0, 1.0),
                                         (0.2, 0.3, 0.4)),
                      lumo.ParameterSpec("ks", "mat.ks", 0.4, (0.0, 1.0), 0.5), n)
    else:
        parameters = (lumo.ParameterSpec("kd", "mat.kd.data", 0.3, (0.0, 1.0), kd),
                      lumo.ParameterSpec("ks", "mat.ks.data", 0.4, (0.0, 1.0), ks), n)
    lights = ({"light_x": 1, "light_y": 1}, {"light_x": -1, "light_y": 0.5},
              {"light_x": 0, "light_y": -1})
    return fair_adam.other_samples(lumo.FitSpec(
        scene=scene,
        targets=tuple(lumo.TargetSpec(synthetic=True, set=dict(light)) for light in lights),
        parameters=parameters,
        scene_set={"resolution": size, "n": 12,
                   **({} if constants else {"kd_map": str(kd), "ks_map": str(ks)})},
        solver=lumo.fitting.spec.SolverSpec(method=method, max_steps=max_steps,
                                            learning_rate=learning_rate,
                                            adam_integrator="prb" if method == "adam" else None),
        render=lumo.fitting.spec.RenderSpec(spp=4)), target_spp, target_seed)


def reached(row: dict, thresholds: dict[str, float]) -> dict:
    """`row` (a job's) with the first entry of its trace whose maps are all within
    their `thresholds`: its seconds, step and errors (None, None and the last errors
    where none is)."""
    found = next(((seconds, step, errors) for seconds, step, errors in row["trace"]
                  if all(errors.get(name) is not None and errors[name] <= threshold
                         for name, threshold in thresholds.items())),
                 (None, None, row["trace"][-1][2]))
    return row | {"thresholds": thresholds, "reached_seconds": found[0],
                  "reached_step": found[1], "errors": found[2]}


def run_job(args) -> dict:
    import lumo
    from lumo.fitting.run import load_problem

    with tempfile.TemporaryDirectory() as tmp:
        directory = pathlib.Path(tmp)
        if args.job == "base":
            load_problem(job_spec(args.size, directory, "lm"))
            return {"peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
        samples = dict(target_spp=args.target_spp, target_seed=args.target_seed)
        lumo.fit(job_spec(16, directory, args.job, args.learning_rate, max_steps=3,
                          constants=args.constants, **samples))  # warm
        spec = job_spec(args.size, directory, args.job, args.learning_rate,
                        max_steps=args.max_steps, constants=args.constants, **samples)
        if args.job == "adam":
            spec = _capped(spec, args.adam_seconds)
        result = lumo.fit(spec)
    return {"method": args.job, "size": args.size, "status": result.status,
            "noise": _noise(result, args.size),
            "trace": [(e["seconds"], e["step"], e["errors"] or {}) for e in result.history],
            "steps": result.steps, "seconds": result.seconds,
            "render_seconds": result.render_seconds,
            "final_errors": result.history[-1]["errors"],
            "render_equivalents_per_step": result.seconds / result.render_seconds
            / max(result.steps, 1),
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _noise(result, size: int) -> dict[str, float] | None:
    """Per map, the RMS of its observed texels' standard errors over the RMS of the
    truth there: the relative error the noise allows, in the units of the fit's error
    (None where the fit gave no standard errors)."""
    truths = {"kd": _maps(size)["phong_kd"], "ks": _maps(size)["phong_ks"]}
    out = {}
    for name, truth in truths.items():
        entry = result.maps.get(name) or {}
        std, observed = entry.get("std"), entry.get("observed")
        if std is None or observed is None or not observed.any():
            return None
        t = np.asarray(truth, dtype=float).reshape(std.shape)[observed]
        out[name] = float(np.sqrt(np.mean(std[observed] ** 2)) / np.sqrt(np.mean(t * t)))
    return out


def _capped(spec, seconds: float):
    """Adam's steps within `seconds`: as many as its pace allows, measured on a short
    run of the same job past its first steps (which compile its kernels)."""
    import lumo

    probe = lumo.fit(dataclasses.replace(spec, solver=dataclasses.replace(
        spec.solver, max_steps=12)))
    history = probe.history
    pace = (history[-1]["seconds"] - history[2]["seconds"]) / (len(history) - 3)
    steps = max(10, int(seconds / pace))
    return spec.replace(solver=dataclasses.replace(spec.solver, max_steps=steps))


def _subprocess(*argv) -> dict:
    out = subprocess.run([sys.executable, __file__, *map(str, argv)], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 512])
    parser.add_argument("--adam-seconds", type=float, default=300.0)
    parser.add_argument("--job", choices=["lm", "adam", "base"])
    parser.add_argument("--size", type=int)
    parser.add_argument("--learning-rate", type=float, default=0.05)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--constants", action="store_true")
    fair_adam.add_arguments(parser, target_spp=64)
    args = parser.parse_args()
    if args.job:
        print(json.dumps(run_job(args)))
        return
    races = {"accuracy": ([], args.target_spp), "exactness": ([], 0)}
    best_rate: dict[str, float] = {}
    for size in args.sizes:
        base = _subprocess("--job", "base", "--size", size)["peak_mb"]
        constants = _subprocess("--job", "lm", "--size", size, "--constants",
                                "--target-spp", 0)
        for race, (rows, target_spp) in races.items():
            samples = ("--target-spp", target_spp, "--target-seed", args.target_seed)
            lm = _subprocess("--job", "lm", "--size", size, *samples)
            if race == "accuracy":
                if lm["noise"] is None:
                    print(f"S {size}: lumo's fit gave no standard errors: no accuracy race")
                    continue
                thresholds = {k: args.within * v for k, v in lm["noise"].items()}
            else:
                thresholds = {"kd": THRESHOLD, "ks": THRESHOLD}
            lm = reached(lm, thresholds)
            rates = [best_rate[race]] if race in best_rate else args.rates
            adams = [reached(_subprocess("--job", "adam", "--size", size, "--learning-rate",
                                         rate, "--max-steps", 100000, "--adam-seconds",
                                         args.adam_seconds, *samples), thresholds)
                     | {"learning_rate": rate} for rate in rates]
            adam = min(adams, key=lambda a: (a["reached_seconds"] is None,
                                             a["reached_seconds"] or 0.0,
                                             max(v for v in a["final_errors"].values()
                                                 if v is not None)))
            best_rate[race] = adam["learning_rate"]
            rows.append((size, base, lm, adam, constants))
            _print(race, rows, args, target_spp)


def _print(race, rows, args, target_spp) -> None:
    if race == "accuracy":
        print(f"\naccuracy: targets {target_spp} spp, seed {args.target_seed}; time to an "
              f"RMS relative error on the observed texels within {args.within:g} x that of "
              f"lumo's standard errors, per map")
    else:
        print(f"\nexactness, same-sample targets (the fit's own samples): time to RMS "
              f"relative error {THRESHOLD:g} on the observed texels of kd and ks")
    print(f"(plane, S x S texels and pixels, 3 lights, 4 spp; Adam capped at "
          f"{args.adam_seconds:g} s, its rate the best of {', '.join(map(str, args.rates))} "
          f"at the smallest size)")
    head = ("S", "unknowns", "threshold kd, ks", "lm s", "lm steps", "adam s (lr)",
            "adam steps", "ratio",
            "lm peak MB", "adam peak MB", "base MB", "RE/step lm", "RE/step const")
    print(" | ".join(head))
    for size, base, lm, adam, constants in rows:
        if adam["reached_seconds"] is None:
            worst = max(v for v in adam["final_errors"].values() if v is not None)
            adam_s = f"> {adam['seconds']:.1f} (err {worst:.2g}; lr {adam['learning_rate']:g})"
            ratio = (f"> {adam['seconds'] / lm['reached_seconds']:.0f}x"
                     if lm["reached_seconds"] else "-")
        else:
            adam_s = f"{adam['reached_seconds']:.1f} (lr {adam['learning_rate']:g})"
            ratio = (f"{adam['reached_seconds'] / lm['reached_seconds']:.0f}x"
                     if lm["reached_seconds"] else "-")
        lm_s = (f"not reached (err {max(v for v in lm['final_errors'].values() if v):.2g})"
                if lm["reached_seconds"] is None else f"{lm['reached_seconds']:.2f}")
        threshold = ", ".join(f"{lm['thresholds'][k]:.2g}" for k in ("kd", "ks"))
        print(" | ".join(str(v) for v in (
            size, 4 * size * size + 1, threshold, lm_s, lm["reached_step"], adam_s,
            adam["steps"], ratio,
            f"{lm['peak_mb']:.0f}", f"{adam['peak_mb']:.0f}", f"{base:.0f}",
            f"{lm['render_equivalents_per_step']:.1f}",
            f"{constants['render_equivalents_per_step']:.1f}")))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
