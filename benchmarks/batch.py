"""Batch throughput: fits per minute with 1 and 2 workers, as local worker processes and
on a Dask LocalCluster (on loopback), over the Phong grid suite.

    .venv/bin/python benchmarks/batch.py [--suite fits/phong_grid.toml] [--copies 2]
                                         [--resolution N] [--repeat 2]

Each configuration runs the same fits (the suite's cases, `--copies` times over) into a
fresh results folder, end to end: the workers' start-up (importing Mitsuba and JAX, the
first JIT compilations) is included, since every local batch pays it. A LocalCluster is
started before the clock starts, as an existing cluster would be, and measured twice:
`cold`, its first batch, which starts a fit process in each Dask worker thread, and
`warm`, a second batch on the same cluster, whose fit processes are already up (they
stay between batches, JIT caches and all). Also printed: the
fits' own time summed (`FitResult.seconds`: the solves, without scene loading), to show
what the rest costs. One unreported run warms the file cache first; each configuration
then runs `--repeat` times and prints the mean (and the range). Figures are printed, not
asserted: they belong to this machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from lumo.batch import run_batch  # noqa: E402
from lumo.fitting.suite import load_cases  # noqa: E402


def run(cases, **options) -> tuple[float, float, set]:
    with tempfile.TemporaryDirectory(prefix="lumo-bench-") as out:
        start = time.perf_counter()
        report = run_batch(cases, out, quiet=True, **options)
        wall = time.perf_counter() - start
    return wall, sum(r["seconds"] or 0.0 for r in report.rows), {r["status"] for r in report.rows}


def measure(label: str, cases, repeat: int, runs=None, **options) -> dict:
    runs = runs or [run(cases, **options) for _ in range(repeat)]
    rates = [60 * len(cases) / wall for wall, _, _ in runs]
    return {"label": label, "fits": len(cases), "wall": sum(w for w, _, _ in runs) / repeat,
            "per_minute": sum(rates) / repeat, "low": min(rates), "high": max(rates),
            "fit_seconds": sum(f for _, f, _ in runs) / repeat,
            "statuses": ", ".join(sorted(set().union(*(s for _, _, s in runs))))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default=str(ROOT / "fits" / "phong_grid.toml"))
    parser.add_argument("--copies", type=int, default=2,
                        help="run each case this many times (more fits, steadier figures)")
    parser.add_argument("--resolution", type=int,
                        help="render at N x N instead of the suite's resolution")
    parser.add_argument("--repeat", type=int, default=2, help="runs per configuration")
    args = parser.parse_args()

    base = load_cases(args.suite)
    if args.resolution:
        base = [dataclasses.replace(c, spec=c.spec.replace(
            scene_set={**c.spec.scene_set, "resolution": args.resolution})) for c in base]
    cases = [dataclasses.replace(c, name=f"{c.name}-{k}") for k in range(args.copies)
             for c in base]
    size = args.resolution or base[0].spec.scene_set.get("resolution")
    print(f"{len(cases)} fits ({args.suite} x{args.copies}, {size}x{size}), "
          f"{os.cpu_count()} cores, mean of {args.repeat} runs")
    run(cases[:2], workers=1)  # warm the file cache: the first import reads from disk

    rows = [measure("local, 1 worker", cases, args.repeat, workers=1),
            measure("local, 2 workers", cases, args.repeat, workers=2)]
    from distributed import LocalCluster

    for n in (1, 2):
        cold, warm = [], []
        for _ in range(args.repeat):
            with LocalCluster(n_workers=n, threads_per_worker=1, host="127.0.0.1",
                              dashboard_address=None, processes=True) as cluster:
                cold.append(run(cases, scheduler=cluster.scheduler_address))
                warm.append(run(cases, scheduler=cluster.scheduler_address))
        label = f"LocalCluster, {n} worker{'s' if n > 1 else ''}"
        rows.append(measure(f"{label}, cold", cases, args.repeat, runs=cold))
        rows.append(measure(f"{label}, warm", cases, args.repeat, runs=warm))

    print(f"{'configuration':<32}{'fits':>5}{'wall s':>9}{'fits/min':>10}{'(range)':>15}"
          f"{'fit s (sum)':>13}  statuses")
    for r in rows:
        spread = f"({r['low']:.0f}-{r['high']:.0f})"
        print(f"{r['label']:<32}{r['fits']:>5}{r['wall']:>9.1f}{r['per_minute']:>10.1f}"
              f"{spread:>15}{r['fit_seconds']:>13.1f}  {r['statuses']}")
    for kind in ("local", "cold", "warm"):
        one, two = (r for r in rows if r["label"].startswith(kind) or r["label"].endswith(kind))
        print(f"{one['label']} -> 2 workers: {two['per_minute'] / one['per_minute']:.2f}x "
              f"the fits per minute")


if __name__ == "__main__":
    main()
