"""A fit's seconds, render equivalents and peak memory against pixels x samples x
targets, lumo (`lm`) against Mitsuba's usual workflow (`adam` with `prb`), as a table
and a log-log figure.

    .venv/bin/python benchmarks/scaling.py [--sizes 64 128 256 512] [--targets 3]
        [--spp 8] [--coarse on off] [--adam-steps 100] [--rates 0.01,0.02,0.05,0.1]
        [--target-spp 0] [--target-seed 7] [--memory-limit none 1.5GiB]
        [--phases] [--first] [-o DIR]

The job: the Cook-Torrance sphere (`scenes/cooktorrance_sphere.xml`, its kd the truth's),
`ks`, `roughness` and `eta` fitted from `fits/cooktorrance_sphere.toml`'s starts, from
synthetic targets under `--targets` lights spread from 20 to 100 degrees off the camera:
by default rendered at the truth with the fit's own samples (the error column is then
exactness, which LM reaches and Adam, new samples at every step, cannot); with
`--target-spp N` rendered with N spp and seed `--target-seed` (other samples than the
fit's), when each Adam row also prints its error in the standard errors of the LM fit
of the same film, targets and spp (|value - truth| / se, worst component; within 2 is
what the noise allows).

Each configuration runs in a process of its own (`--job`): the same fit twice, the first
untimed (the kernels, the solver's compilation, Dr.Jit's memory allocated), the second
measured, as the second fit of a batch would run; the process's peak resident set
(`ru_maxrss`) is its peak memory. lumo's seconds and render equivalents are the fit's
own (`FitResult.seconds`, over one plain render of every target). Adam (Mitsuba's
tutorial loop with `prb`: a constant learning rate, new samples at every step) runs
`--adam-steps` steps at each rate of `--rates`, and the row is the rate whose last
values are nearest the truth (printed; its time grows with the steps, its error at the
end is printed, not matched), its render equivalents over the same plain render.
`--coarse on off` runs lumo both with and without its coarse steps (`[solver] coarse`);
`--memory-limit none 1.5GiB` with the default `[render] memory_limit` and with that one
(and prints the fitted values, to compare); `--phases` the peak resident set and the
seconds of each phase of the second fit. `--first` measures the first fit instead, as a
`lumo fit` of one file runs: its seconds include compiling, and the peak is its own.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import resource
import subprocess
import sys
import time

import fair_adam
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent


def job_spec(size: int, targets: int, spp: int, method: str, coarse: bool, steps: int,
             memory_limit: int | None = None, rate: float = fair_adam.RATES[0],
             target_spp: int = 0, target_seed: int = fair_adam.TARGET_SEED):
    import lumo

    spec = lumo.load_spec(ROOT / "fits" / "cooktorrance_sphere.toml")
    angles = [20.0] if targets == 1 else [20.0 + 80.0 * k / (targets - 1)
                                          for k in range(targets)]
    parameters = tuple(p for p in spec.parameters if p.name != "kd")
    solver = dataclasses.replace(spec.solver, method=method, coarse=coarse)
    spec = spec.replace(
        scene_set={**spec.scene_set, "resolution": size},
        targets=tuple(lumo.TargetSpec(synthetic=True, set={"light_angle": a})
                      for a in angles),
        parameters=parameters, solver=solver,
        render=dataclasses.replace(spec.render, spp=spp, memory_limit=memory_limit))
    spec = fair_adam.other_samples(spec, target_spp, target_seed)
    return fair_adam.adam(spec, rate, steps, "prb") if method == "adam" else spec


# The phases of a fit whose peak memory and seconds `--phases` reports, by the function
# they run in (`lumo.fitting.run`'s, `lumo.fitting.diagnosis`'s and `Problem.uncertainty`).
PHASES = {"load_problem": "load the problem (targets, traces)", "_optimistix": "solve",
          "uncertainty": "standard errors", "diagnose": "diagnosis"}


def _phase_peaks(run_module, diagnosis_module, problem_class) -> tuple[dict, dict]:
    """Wrap the phases' functions so that a thread sampling the resident set every 10 ms
    charges each sample to the phase running: `({phase: peak MB}, {phase: seconds})`,
    filled as it runs (a phase's seconds exclude those of a phase it calls)."""
    import os
    import threading

    page = os.sysconf("SC_PAGE_SIZE") / 2**20
    peaks, seconds, current = {}, {}, ["other"]

    def sample():
        with open("/proc/self/statm") as statm:
            while True:
                statm.seek(0)
                rss = int(statm.read().split()[1]) * page
                peaks[current[0]] = max(peaks.get(current[0], 0.0), rss)
                time.sleep(0.01)

    def wrap(module, name):
        function = getattr(module, name)

        def wrapped(*a, **k):
            outer, current[0] = current[0], PHASES[name]
            seconds.setdefault(PHASES[name], 0.0)
            start = time.perf_counter()
            try:
                return function(*a, **k)
            finally:
                spent = time.perf_counter() - start
                seconds[PHASES[name]] += spent
                if outer in seconds:
                    seconds[outer] -= spent
                current[0] = outer

        setattr(module, name, wrapped)

    for name in ("load_problem", "_optimistix"):
        wrap(run_module, name)
    wrap(diagnosis_module, "diagnose")
    wrap(problem_class, "uncertainty")
    threading.Thread(target=sample, daemon=True).start()
    return peaks, seconds


def run_job(args) -> dict:
    import lumo
    import lumo.fitting.diagnosis
    import lumo.fitting.problem
    import lumo.fitting.run

    job = json.loads(args.job)
    spec = job_spec(**job)
    if not args.first:
        lumo.fit(spec)  # kernels compiled, memory allocated: as for a batch's second fit
    peaks, seconds = (_phase_peaks(lumo.fitting.run, lumo.fitting.diagnosis,
                                         lumo.fitting.problem.Problem)
                      if args.phases else ({}, {}))
    start = time.perf_counter()
    result = lumo.fit(spec)
    errors = result.relative_errors() or {}
    return {**job, "seconds": result.seconds, "render_seconds": result.render_seconds,
            "equivalents": result.seconds / result.render_seconds, "steps": result.steps,
            "status": result.status, "error": max(errors.values(), default=float("nan")),
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "values": {name: p["value"] for name, p in result.parameters.items()},
            "truths": fair_adam.truths(result),
            "standard_errors": {name: se.tolist() for name, se
                                in fair_adam.standard_errors(result).items()},
            "phases_mb": {phase: round(mb) for phase, mb in peaks.items()},
            "wall_seconds": time.perf_counter() - start,
            "phases_seconds": {phase: round(t, 2) for phase, t in seconds.items()}}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256, 512])
    parser.add_argument("--targets", type=int, nargs="+", default=[3])
    parser.add_argument("--spp", type=int, nargs="+", default=[8])
    parser.add_argument("--coarse", nargs="+", choices=("on", "off"), default=["on"])
    parser.add_argument("--adam-steps", type=int, default=0,
                        help="run Adam with prb for this many steps (0: not at all)")
    parser.add_argument("-o", "--output", type=pathlib.Path, default=None,
                        help="write scaling.json and scaling.png here")
    parser.add_argument("--phases", action="store_true",
                        help="also the peak resident set and seconds of each phase of lumo's fit")
    parser.add_argument("--memory-limit", nargs="+", default=["none"],
                        help="lumo's [render] memory_limit, such as 1.5GiB (none: the "
                             "default, half the machine's memory); several run each job "
                             "with each")
    parser.add_argument("--first", action="store_true",
                        help="measure the first fit of a fresh process, not the second")
    parser.add_argument("--job", help=argparse.SUPPRESS)
    fair_adam.add_arguments(parser, target_spp=0)
    args = parser.parse_args()
    if args.job:
        print(json.dumps(run_job(args)))
        return

    from lumo.fitting.spec import memory_size

    limits = [None if text == "none" else memory_size(text) for text in args.memory_limit]
    samples = dict(target_spp=args.target_spp, target_seed=args.target_seed)
    jobs = []
    for targets in args.targets:
        for spp in args.spp:
            for size in args.sizes:
                for coarse in args.coarse:
                    for limit in limits:
                        jobs.append(dict(size=size, targets=targets, spp=spp, method="lm",
                                         coarse=coarse == "on", steps=0, memory_limit=limit,
                                         **samples))
                if args.adam_steps:
                    jobs.append([dict(size=size, targets=targets, spp=spp, method="adam",
                                      coarse=False, steps=args.adam_steps, rate=rate,
                                      **samples) for rate in args.rates])
    targets = (f"{args.target_spp} spp, seed {args.target_seed}" if args.target_spp
               else "the fit's own samples (errors: exactness)")
    print(f"targets: {targets}; Adam at the best of rates "
          f"{', '.join(map(str, args.rates))}, 'in SE' against the LM fit of the same "
          f"film, targets and spp")
    print("| method | film | targets | spp | samples | steps | status | max rel. error "
          "| in SE | fit seconds | render equivalents | peak RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows, yardsticks = [], {}
    for job in jobs:
        row = (_best_adam([_run(j, args) for j in job], yardsticks) if isinstance(job, list)
               else _run(job, args))
        if row is None:
            continue
        rows.append(row)
        key = (row["size"], row["targets"], row["spp"])
        if row["method"] == "lm":
            yardsticks.setdefault(key, row)
        in_se = (_in_se(row, yardsticks[key]) if row["method"] == "adam"
                 and args.target_spp and key in yardsticks else float("nan"))
        name = row["method"] + (f" lr {row['rate']:g}" if row["method"] != "lm" else
                                " coarse" if row["coarse"] else " full")
        if row.get("memory_limit"):
            name += f", memory_limit {row['memory_limit'] / 2**30:.3g} GiB"
        samples = row["size"] ** 2 * row["spp"] * row["targets"]
        print(f"| {name} | {row['size']}x{row['size']} | {row['targets']} | {row['spp']} "
              f"| {samples:.2e} | {row['steps']} | {row['status']} | {row['error']:.1e} "
              f"| {in_se:.2f} | {row['seconds']:.3f} | {row['equivalents']:.1f} "
              f"| {row['peak_mb']:.0f} |",
              flush=True)
        if row["phases_mb"]:
            print("    peak MB per phase: " + ", ".join(
                f"{phase} {mb}" for phase, mb in row["phases_mb"].items()), flush=True)
            print(f"    seconds per phase (lumo.fit's wall time {row['wall_seconds']:.2f}): "
                  + ", ".join(f"{phase} {t}" for phase, t in row["phases_seconds"].items()),
                  flush=True)
        if len(limits) > 1:
            print("    values: " + ", ".join(f"{name} {value!r}"
                                            for name, value in row["values"].items()))
    if args.output is not None and rows:
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "scaling.json").write_text(json.dumps(rows, indent=1))
        _figure(rows, args.output / "scaling.png")
        print(f"wrote {args.output / 'scaling.json'} and {args.output / 'scaling.png'}")


def _run(job: dict, args) -> dict | None:
    """One job in a process of its own: its row, or None (the failure printed)."""
    out = subprocess.run([sys.executable, __file__, "--job", json.dumps(job)]
                         + ["--phases"] * args.phases + ["--first"] * args.first,
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        print(f"job {job} failed:\n{out.stderr[-2000:]}", file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def _in_se(row: dict, lm: dict) -> float:
    """`row`'s last values in the standard errors of the LM fit `lm`, worst component."""
    ses = {name: np.asarray(se, dtype=float) for name, se in lm["standard_errors"].items()}
    return fair_adam.error_in_se(row["values"], row["truths"], ses)


def _best_adam(runs: list[dict | None], yardsticks: dict) -> dict | None:
    """Of Adam's runs at each rate, the one whose last values are nearest the truth:
    in the LM fit's standard errors where there is one, else in relative error."""
    runs = [r for r in runs if r is not None]
    if not runs:
        return None
    lm = yardsticks.get((runs[0]["size"], runs[0]["targets"], runs[0]["spp"]))
    return min(runs, key=lambda r: _in_se(r, lm) if lm else r["error"])


def _figure(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    series = sorted({(r["method"], r["coarse"]) for r in rows})
    for method, coarse in series:
        mine = sorted((r for r in rows if (r["method"], r["coarse"]) == (method, coarse)),
                      key=lambda r: r["size"] ** 2 * r["spp"] * r["targets"])
        samples = [r["size"] ** 2 * r["spp"] * r["targets"] for r in mine]
        label = "adam (prb)" if method == "adam" else f"lumo lm{' coarse' if coarse else ''}"
        axes[0].loglog(samples, [r["seconds"] for r in mine], "o-", label=label)
        axes[1].loglog(samples, [r["peak_mb"] for r in mine], "o-", label=label)
    axes[0].set(xlabel="pixels x samples x targets", ylabel="fit seconds")
    axes[1].set(xlabel="pixels x samples x targets", ylabel="peak RSS (MB)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
