"""What a user waits for: `lumo fit` run once, as a command in a fresh process.

The job: a Cook-Torrance sphere, 3 targets (lights at 20, 100 and 160 degrees), 96x96,
8 spp, `ks`, `roughness` and `eta` from starts 30% or more off. Printed:

- the command's wall time, run `--runs` times in fresh processes (after one run that
  fills lumo's cache of compiled solver steps, `lumo.fitting.solvers.cache_dir()`), and
  once with an empty cache, as on a new installation;
- where a fresh process's time goes: the interpreter and `import lumo`, the problem
  (scenes, targets, the trace), readying the solver (`setup_seconds`: importing JAX,
  loading its compiled steps), the fit's own `seconds`, and the rest (standard
  errors, diagnosis, writing the result);
- a warm fit's `seconds` (the same job again in one process), and the ratio of the
  cold fit's `seconds` to it;
- with `--mitsuba`, Mitsuba's usual workflow on the same job as a command (`prb`,
  reverse mode, `mi.ad.Adam`: `lumo fit --method adam` with `adam_integrator = "prb"`),
  its wall time and error, and the ratio of the two commands' wall times.

    .venv/bin/python benchmarks/startup.py [--runs 3] [--mitsuba]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
LUMO = [sys.executable, "-m", "lumo.cli"]

JOB = """\
[scene]
file = "{scene}"
[scene.set]
resolution = 96
[[targets]]
synthetic = true
set = {{ light_angle = 20 }}
[[targets]]
synthetic = true
set = {{ light_angle = 100 }}
[[targets]]
synthetic = true
set = {{ light_angle = 160 }}
[parameters.ks]
key = "mat.ks"
init = 0.3
bounds = [0.0, 2.0]
truth = 0.6
[parameters.roughness]
key = "mat.roughness"
init = 0.3
bounds = [0.01, 1.0]
truth = 0.2
transform = "log"
[parameters.eta]
key = "mat.eta"
init = 2.2
bounds = [1.01, 4.0]
truth = 1.5
transform = "bounded"
[solver]
method = "{method}"
max_steps = {max_steps}
rtol = 1e-6
atol = 1e-6
{solver}
[render]
spp = 8
seed = 0
"""

# Run in a fresh process: the phases of one `lumo fit`, as the command runs it.
PHASES = """\
import json, sys, time
start = time.perf_counter()
import lumo
from lumo.fitting import problem, solvers
solvers.use_compilation_cache()
imported = time.perf_counter()
built = []
init = problem.Problem.__init__
def timed(self, *a, **k):
    t = time.perf_counter(); init(self, *a, **k); built.append(time.perf_counter() - t)
problem.Problem.__init__ = timed
result = lumo.fit(sys.argv[1])
fitted = time.perf_counter()
print(json.dumps({"imports": imported - start, "problem": built[0],
                  "setup": result.setup_seconds, "fit": result.seconds,
                  "total": fitted - start}))
"""


def command(job: pathlib.Path, out: pathlib.Path, env=None) -> tuple[float, dict]:
    """`lumo fit JOB -o OUT --quiet` in a fresh process: its wall time and result."""
    start = time.perf_counter()
    subprocess.run([*LUMO, "fit", str(job), "-o", str(out), "--quiet"], check=True,
                   capture_output=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - start
    return wall, json.loads((out / "result.json").read_text())


def worst(result: dict) -> float:
    return max(v for v in result["relative_errors"].values() if v is not None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--mitsuba", action="store_true",
                        help="also run Mitsuba's usual workflow (prb + Adam) as a command")
    parser.add_argument("--adam-steps", type=int, default=300)
    args = parser.parse_args()
    folder = pathlib.Path(tempfile.mkdtemp(prefix="lumo-startup-"))
    scene = ROOT / "scenes" / "cooktorrance_sphere.xml"
    job = folder / "job.toml"
    job.write_text(JOB.format(scene=scene, method="lm", max_steps=60, solver=""))

    empty = {**os.environ, "LUMO_CACHE_DIR": str(folder / "empty-cache")}
    first, _ = command(job, folder / "first", env=empty)
    command(job, folder / "fill")  # lumo's own cache, filled
    walls, results = [], []
    for k in range(args.runs):
        wall, result = command(job, folder / f"run{k}")
        walls.append(wall)
        results.append(result)
    result = results[-1]
    print("## lumo fit as a command (Cook-Torrance sphere, 3 targets, 96x96, 8 spp, "
          "ks, roughness, eta)\n")
    print(f"with an empty cache (a new installation): {first:.2f} s")
    print(f"wall, {args.runs} fresh processes: " + ", ".join(f"{w:.2f}" for w in walls)
          + f" s (median {statistics.median(walls):.2f})")
    print(f"status {result['status']}, {result['steps']} steps, worst relative error "
          f"{worst(result):.1e}")

    phases = json.loads(subprocess.run([sys.executable, "-c", PHASES, str(job)],
                                       check=True, capture_output=True, text=True,
                                       cwd=ROOT).stdout.strip().splitlines()[-1])
    rest = phases["total"] - phases["imports"] - phases["problem"] - phases["setup"] \
        - phases["fit"]
    print("\n## Where a fresh process's time goes (s)\n")
    print("| interpreter + import lumo | problem (scenes, targets, trace) | solver setup "
          "(import JAX, load its steps) | the fit's seconds | the rest |")
    print("|---|---|---|---|---|")
    print(f"| {phases['imports']:.2f} | {phases['problem']:.2f} | {phases['setup']:.2f} | "
          f"{phases['fit']:.2f} | {rest:.2f} |")

    warm = subprocess.run(
        [sys.executable, "-c", "import lumo, sys; lumo.fit(sys.argv[1]); "
         "print(lumo.fit(sys.argv[1]).seconds)", str(job)],
        check=True, capture_output=True, text=True, cwd=ROOT).stdout.strip().splitlines()[-1]
    warm = float(warm)
    cold = statistics.median(r["seconds"] for r in results)
    print(f"\nthe fit's seconds: cold {cold:.3f} (median of the commands), warm {warm:.3f}: "
          f"{cold / warm:.1f}x")

    if args.mitsuba:
        adam = folder / "adam.toml"
        adam.write_text(JOB.format(scene=scene, method="adam", max_steps=args.adam_steps,
                                   solver='adam_integrator = "prb"\nlearning_rate = 0.05'))
        wall, result = command(adam, folder / "adam")
        print(f"\nMitsuba's workflow (prb, Adam, {result['steps']} steps): {wall:.2f} s, "
              f"worst relative error {worst(result):.1e}; lumo's command is "
              f"{wall / statistics.median(walls):.1f}x faster")
    shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
