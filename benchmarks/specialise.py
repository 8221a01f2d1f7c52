"""Trace once and shade, against rendering in full: a fit step's kernels and time, and
whole fits in render equivalents.

    .venv/bin/python benchmarks/specialise.py [--resolution 64] [--spp 4] [--repeats 5]
        [--part 1|2|3|4|5] [--fits FIT.toml ...]

Part 1, one Jacobian step (every target's image and Jacobian), for each case with
`specialise` off (general: `lumo_whitted.sample` traces every ray each step), on with
`freeze` off (traced: the trace cached, only the BSDFs evaluated, their Python traced
each step) and on (frozen, the default: the traced pass's kernels recorded once and
replayed where its BSDFs are called through pointers, else traced as above): the
JIT kernels launched and the sum of their operation counts (Dr.Jit's kernel history),
and the median time, with the ratios general / specialised measured in the same run.
Also a fresh frozen renderer's first two steps (its recordings; a renderer before it
compiled their kernels), the one-time trace, a plain render (`mi.render`, the unit of
render equivalents), and what a fit's step costs where its sums stay in Dr.Jit
(`lumo.render.sums.ResidualSums`: `|r|^2`, `J^T r` and `J^T J`, no image or Jacobian on
the host): its first call (the recording) and the median step.

Part 2, whole fits, each run once untimed first (no compilation in the timed runs),
then `--repeats` times with `specialise` off and on (on: traced once, and the Jacobian
pass frozen, and the sums in Dr.Jit where the scenes allow): steps, seconds, render
equivalents (the fit's seconds over one plain
render of all its targets, measured by the fit itself; the trace counts as the fit's),
and how many of those were spent in the host's evaluations of the residuals (the
Jacobians and their reduction to the solver's residuals) and by the renderer (the
Jacobians and the trace) rather than by the solver. The fits: the default Phong fit,
the Phong sphere with ks, n and kd, the Cook-Torrance sphere without and with kd; or
`--fits` (then
`--resolution` and `--spp` apply only where given, else each file's own).

Part 3, the solver alone: optimistix's LM for 21 steps on the default fit's problem,
with a renderer that returns one fixed image and Jacobian (no rendering), reduced on
the host, or whose sums are handed over as the Dr.Jit pass hands them, so what is left
is the solve's own cost per step.

Part 4, where a whole fit's seconds go (part 2's fits, or `--fits`): the trace done
once, the setup of the solver's residuals, the sums' first call (the recording) and
the others, the solver's own time, and the rest.

Part 5, the BLAS threads (part 2's fits, or `--fits`): whole fits as `lumo.fit` runs
them (NumPy's and SciPy's BLAS on one thread, `lumo.fitting.run._one_blas_thread`) and with
the BLAS libraries as they are, `--repeats` of each in a block: the median and 90th
percentile of the seconds, the median render equivalents, and the longest step (a
fit's thread that waited for a scheduler tick makes one of 4 ms or more).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import pathlib
import statistics
import time

import drjit as dr
import mitsuba as mi
import numpy as np

import lumo
from lumo.render.renderer import Renderer
from lumo.render.sums import ResidualSums

ROOT = pathlib.Path(__file__).resolve().parent.parent


def cases(resolution):
    """name -> (scene file, one `set` per target, keys)."""
    out = {
        "Phong sphere: ks, n, kd (2 lights)": (
            "phong_sphere", [{"light_x": 2, "light_y": 2, "light_z": 4},
                             {"light_x": -3, "light_y": 1, "light_z": 3}],
            ["mat.ks", "mat.n", "mat.kd"]),
        "Phong sphere, ks = 0: kd (lobe left out)": (
            "phong_sphere", [{"ks": 0.0}], ["mat.kd"]),
        "Cook-Torrance sphere: ks, roughness, eta (5 lights)": (
            "cooktorrance_sphere", [{"light_angle": a} for a in (20, 60, 100, 140, 160)],
            ["mat.ks", "mat.roughness", "mat.eta"]),
        "Cook-Torrance teapot: ks, roughness (shadow rays)": (
            "cooktorrance_teapot", [{}], ["mat.ks", "mat.roughness"]),
    }
    return {name: (f, [{"resolution": resolution, **s} for s in sets], keys)
            for name, (f, sets, keys) in out.items()}


def step(renderer, x, repeats):
    """Median seconds, kernels and operations of one uncached Jacobian step."""
    for k in range(2):  # compiles, traces once where it may, and records a frozen pass
        renderer.forget()
        renderer.render_with_jacobian(x * (1 - 0.01 * k))
    times, kernels, ops = [], [], []
    for k in range(repeats):
        renderer.forget()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        t = time.perf_counter()
        renderer.render_with_jacobian(x * (1 + 0.01 * (k + 1)))
        times.append(time.perf_counter() - t)
        history = [e for e in dr.kernel_history() if e.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        kernels.append(len(history))
        ops.append(sum(e["operation_count"] for e in history))
    return statistics.median(times), statistics.median(kernels), statistics.median(ops)


def recordings(renderer, x):
    """Seconds of a frozen renderer's first two Jacobian steps (its recordings), traced
    once beforehand."""
    for i in range(len(renderer.scenes)):
        renderer.traces.of(i)
    seconds = []
    for k in range(2):
        renderer.forget()
        t = time.perf_counter()
        renderer.render_with_jacobian(x * (1 + 0.01 * k))
        seconds.append(time.perf_counter() - t)
    return seconds


def sums_step(renderer, x, repeats):
    """A fit's sums in Dr.Jit (`ResidualSums`) against targets at 1.05 x: the seconds
    of its first call (its recording) and the median of the later ones."""
    targets = renderer.render(x * 1.05).astype(np.float64)
    sums = renderer.residual_sums(targets, np.ones_like(targets))
    t = time.perf_counter()
    sums.sums(x)
    first = time.perf_counter() - t
    times = []
    for k in range(repeats + 1):
        t = time.perf_counter()
        sums.sums(x * (1 + 0.01 * (k + 1)))
        times.append(time.perf_counter() - t)
    return first, statistics.median(times[1:])


def plain_render(renderer, repeats):
    renderer.render_all()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        renderer.render_all()
        times.append(time.perf_counter() - t)
    return min(times)


def part1(args):
    resolution, spp = args.resolution or 64, args.spp or 4
    print(f"## One Jacobian step, {resolution}x{resolution}, {spp} spp\n")
    print("General: every ray traced each step; traced: the trace cached, the shading "
          "traced in Python each step; frozen (the default): its recorded kernels "
          "replayed where the BSDFs are called through pointers, else traced.\n")
    print("| case | kernels gen / traced / frozen | operations gen / traced (ratio) | "
          "step ms gen / traced / frozen (gen / frozen) | frozen's first two steps ms "
          "(recording) | trace ms (compiled) | plain render ms | step, render equivalents "
          "gen / traced / frozen | the fit's sums: first call / step ms (RE) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, (file, sets, keys) in cases(resolution).items():
        def scenes(file=file, sets=sets):
            return [lumo.load_scene(ROOT / "scenes" / f"{file}.xml", s) for s in sets]

        general = Renderer(scenes(), keys, spp=spp, specialise=False)
        traced = Renderer(scenes(), keys, spp=spp, freeze=False)
        frozen = Renderer(scenes(), keys, spp=spp)
        assert all(traced.traceable), name
        x = general.values.current()
        t_g, k_g, o_g = step(general, x, args.repeats)
        t_t, k_t, o_t = step(traced, x, args.repeats)
        t_f, k_f, _ = step(frozen, x, args.repeats)
        traced.traces.clear()  # trace again, compiled: what a later fit's trace costs
        traced.traces.seconds = 0.0
        traced.render_with_jacobian(x * 0.9)
        render = plain_render(general, args.repeats)
        trace_seconds = traced.traces.seconds
        # A BSDF call traces every live BSDF: the recordings are timed with only their
        # own scenes alive, after a renderer before them compiled their kernels.
        del general, traced, frozen
        gc.collect()
        recordings(Renderer(scenes(), keys, spp=spp), x)
        gc.collect()
        first, second = recordings(Renderer(scenes(), keys, spp=spp), x)
        gc.collect()
        sums_first, sums = sums_step(Renderer(scenes(), keys, spp=spp), x, args.repeats)
        print(f"| {name} | {k_g:.0f} / {k_t:.0f} / {k_f:.0f} | {o_g:.0f} / {o_t:.0f} "
              f"({o_g / o_t:.1f}x) | {1e3 * t_g:.2f} / {1e3 * t_t:.2f} / {1e3 * t_f:.2f} "
              f"({t_g / t_f:.1f}x) | {1e3 * first:.2f} / {1e3 * second:.2f} | "
              f"{1e3 * trace_seconds:.2f} | {1e3 * render:.2f} | "
              f"{t_g / render:.2f} / {t_t / render:.2f} / {t_f / render:.2f} | "
              f"{1e3 * sums_first:.2f} / {1e3 * sums:.2f} ({sums / render:.2f}) |")


class Clock:
    """Wall time of a fit's solve spent outside the solver: in the host's evaluations of
    the residuals the solver asks for (the renderer's Jacobians, and their reduction to
    the solver's residuals, `Residuals.reduced`), and of that the renderer's
    (`render_with_jacobian` or the sums in Dr.Jit, `ResidualSums`, within them, and
    `coverage`: the trace done once)."""

    def __init__(self):
        from lumo.fitting.residuals import Residuals

        self.callbacks = self.renderer = 0.0
        self._inside = False
        self._timed(Residuals, "reduced", "callbacks", always=True)
        self._timed(Renderer, "coverage", "renderer", always=True)
        self._timed(Renderer, "render_with_jacobian", "renderer", always=False)
        self._timed(ResidualSums, "sums", "renderer", always=False)

    def reset(self):
        self.callbacks = self.renderer = 0.0

    def _timed(self, owner, name, total, always):
        original = getattr(owner, name)

        def timed(*args):
            counts = always or self._inside
            inside, self._inside = self._inside, True
            t = time.perf_counter()
            try:
                return original(*args)
            finally:
                self._inside = inside
                if counts:
                    setattr(self, total, getattr(self, total) + time.perf_counter() - t)

        setattr(owner, name, timed)


def fits(args):
    if args.fits:
        return {f: lumo.load_spec(f) for f in args.fits}
    phong = lumo.load_spec(ROOT / "fits" / "phong_sphere.toml")
    kd = lumo.ParameterSpec("kd", "mat.kd", (0.4, 0.4, 0.4), (0.0, 1.0), (0.2, 0.3, 0.6))
    ct = lumo.load_spec(ROOT / "fits" / "cooktorrance_sphere.toml")
    three = ct.replace(parameters=tuple(p for p in ct.parameters if p.name != "kd"))
    return {"fits/phong_sphere.toml (ks, n)": phong,
            "phong_sphere.toml with kd (ks, n, kd rgb)": phong.replace(
                parameters=phong.parameters + (kd,)),
            "cooktorrance_sphere.toml without kd (ks, roughness, eta)": three,
            "fits/cooktorrance_sphere.toml (kd rgb, ks, roughness, eta)": ct}


def settings(args, render):
    """The render settings of part 2: the arguments', else the fit file's own."""
    resolution = render.resolution if args.resolution is None else (args.resolution,) * 2
    return dataclasses.replace(render, spp=args.spp or render.spp, resolution=resolution)


def part2(args):
    own = "each file's own"
    print(f"\n## Whole fits (LM), medians of {args.repeats}, resolution "
          f"{args.resolution or own}, spp {args.spp or own}\n")
    print("Render equivalents: all of the fit's, of which in the solver's callbacks, of "
          "which the renderer's (its Jacobians and the trace); the solver's own is the "
          "rest.\n")
    print("| fit | specialise | steps | seconds | render equivalents: fit / callbacks / "
          "renderer | residuals |")
    print("|---|---|---|---|---|---|")
    clock = Clock()
    for name, spec in fits(args).items():
        for on in (False, True):
            s = spec.replace(render=dataclasses.replace(settings(args, spec.render),
                                                        specialise=on))
            lumo.fit(s)  # compiles
            rows = []
            for _ in range(args.repeats):
                clock.reset()
                result = lumo.fit(s)
                unit = result.render_seconds
                rows.append((result.seconds, result.seconds / unit, clock.callbacks / unit,
                             clock.renderer / unit, result.steps, result.residual_count,
                             result.status))
            *medians, status = (statistics.median(r[i] for r in rows) if i < 6 else rows[-1][i]
                                for i in range(7))
            seconds, re, callbacks, renderer, steps, residuals = medians
            print(f"| {name} | {'on' if on else 'off'} | {steps:.0f} | {seconds:.3f} | "
                  f"{re:.1f} / {callbacks:.1f} / {renderer:.1f} | {residuals:.0f} | ({status})")


def part3(args):
    from lumo.fitting.problem import Problem
    from lumo.fitting.residuals import Residuals
    from lumo.fitting.solvers import solve_optimistix

    problem = Problem(lumo.load_spec(ROOT / "fits" / "phong_sphere.toml"))
    x0 = problem.x_init
    image, jacobian = problem.renderer.render_with_jacobian(x0)

    class Fixed:
        """A renderer that renders nothing: an image linear in x, one Jacobian."""

        def render(self, x):
            return (image + np.tensordot(jacobian, np.asarray(x) - x0, axes=1)).astype(
                np.float32)

        def render_with_jacobian(self, x):
            return self.render(x), jacobian

    class FixedSums(Fixed):
        """The same, with its sums as the fit's Dr.Jit pass hands them over
        (`ResidualSums`): the host reduces nothing."""

        def residual_sums(self, targets, scale):
            scale = np.stack([scale[t] for t in range(len(targets))])  # per target given
            J = (scale[..., None] * jacobian).reshape(-1, jacobian.shape[-1])
            r0 = (scale * (image - targets)).reshape(-1)
            gram, g0 = J.T @ J, J.T @ r0

            class Quadratic:
                def sums(self, x):
                    d = np.asarray(x) - x0
                    return float(r0 @ r0 + 2 * g0 @ d + d @ gram @ d), g0 + gram @ d, gram

            return Quadratic()

    codes, lo, hi = problem.packing.arrays()
    u0 = problem.packing.to_unconstrained(x0)
    print(f"\n## The solver alone (LM, fixed Jacobian, {problem.masks.sum()} residuals)\n")
    for name, renderer in (("the host reducing the images and Jacobian", Fixed()),
                           ("the sums handed over", FixedSums())):
        residuals = Residuals(renderer, problem.targets, problem.sqrt_w, problem.masks)

        def solve(residuals=residuals):
            return solve_optimistix(u0, residuals.reduced, codes, lo, hi, method="lm",
                                    max_steps=21, rtol=0.0, atol=0.0)

        solve()  # compiles
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            _, _, steps = solve()
            times.append(time.perf_counter() - t)
        seconds = statistics.median(times)
        print(f"{name}: {steps} steps in {1e3 * seconds:.1f} ms, "
              f"{1e3 * seconds / steps:.2f} ms a step, "
              f"{seconds / steps / problem.plain_render_seconds():.2f} render equivalents")


def part4(args):
    """Where a whole fit's seconds go, median over `--repeats` fits after one untimed."""
    from lumo.fitting import run
    from lumo.fitting.problem import Problem
    from lumo.fitting.residuals import Residuals

    spent: dict[str, list[float]] = {}

    def timed(owner, name, label, first=None):
        original = getattr(owner, name)

        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return original(*a, **k)
            finally:
                key = label
                if first is not None:
                    key = first if first not in spent["_calls"] else label
                    spent["_calls"].add(first)
                spent[key][-1] += time.perf_counter() - t

        setattr(owner, name, wrapper)
        return original

    labels = ("Residuals (setup)", "the sums' first call (recording)", "the sums' other calls",
              "solve_optimistix")
    originals = [timed(Residuals, "__init__", labels[0]),
                 timed(ResidualSums, "sums", labels[2], first=labels[1]),
                 timed(run, "solve_optimistix", labels[3])]
    print(f"\n## Where a fit's seconds go, medians of {args.repeats}, resolution "
          f"{args.resolution}, spp {args.spp} (ms)\n")
    print("The trace (done once, counted as the fit's; its kernels may finish in the first "
          "call), the setup of the solver's residuals, the sums' first call (the "
          "recording) and the others, and the solve's own time (solve_optimistix less the "
          "sums: the solver, the callbacks and the host's reduction of the sums to P + 1 "
          "residuals); the rest of the fit is its bookkeeping.\n")
    print("| fit | steps | fit | trace | " + " | ".join(labels[:3]) + " | solver's own | rest |")
    print("|---|---|---|---|---|---|---|---|---|")
    try:
        for name, spec in fits(args).items():
            spec = spec.replace(render=settings(args, spec.render))
            rows = []
            for k in range(args.repeats + 1):
                spent.clear()
                spent.update({label: [0.0] for label in labels}, _calls=set())
                traces = []
                problem_init = Problem.__init__

                def init(self, *a, _init=problem_init, traces=traces, **kw):
                    _init(self, *a, **kw)
                    traces.append(self.renderer)

                Problem.__init__ = init
                try:
                    result = lumo.fit(spec)
                finally:
                    Problem.__init__ = problem_init
                trace = traces[0].traces.seconds
                setup, first, others, solve = (spent[label][0] for label in labels)
                own = solve - first - others
                rest = result.seconds - trace - setup - solve
                if k:  # the first run compiles
                    rows.append((result.seconds, trace, setup, first, others, own, rest))
            medians = [1e3 * statistics.median(r[i] for r in rows) for i in range(7)]
            print(f"| {name} | {result.steps} | " + " | ".join(f"{v:.1f}" for v in medians)
                  + " |")
    finally:
        Residuals.__init__, ResidualSums.sums, run.solve_optimistix = originals


def part5(args):
    from lumo.fitting import run as fitting
    from lumo.render import backend

    print(f"\n## The BLAS threads, {args.repeats} fits each, resolution {args.resolution}, "
          f"spp {args.spp}\n")
    print("The longest step: the most time between two evaluations of the fit (its "
          "history's seconds); a fit whose thread waited for a scheduler tick has one of "
          "4 ms or more.\n")
    print("| fit | BLAS | seconds, median / 90th percentile | render equivalents | "
          "longest step ms, median / max |")
    print("|---|---|---|---|---|")
    backend.ensure_variant()
    for name, spec in fits(args).items():
        spec = spec.replace(render=settings(args, spec.render))
        runs = {"one thread (lumo.fit)": lambda spec=spec: lumo.fit(spec),
                "as they are": lambda spec=spec: fitting._fit(spec, None)}
        rows = {label: [] for label in runs}
        lumo.fit(spec)  # compiles
        # In blocks, not alternately: an OpenBLAS worker that one fit woke spins into
        # the next. Each block starts after that spin has ended.
        for label, run in runs.items():
            time.sleep(0.5)
            for _ in range(args.repeats):
                result = run()
                longest = np.diff([h["seconds"] for h in result.history]).max()
                rows[label].append((result.seconds, result.seconds / result.render_seconds,
                                    longest))
        for label, values in rows.items():
            seconds, longest = [v[0] for v in values], [1e3 * v[2] for v in values]
            print(f"| {name} | {label} | {statistics.median(seconds):.4f} / "
                  f"{np.percentile(seconds, 90):.4f} | "
                  f"{statistics.median(v[1] for v in values):.1f} | "
                  f"{statistics.median(longest):.1f} / {max(longest):.1f} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int,
                        help="part 2: override the fits' resolution (default 64; with "
                             "--fits, the files')")
    parser.add_argument("--spp", type=int, help="override the spp (default 4; with --fits, "
                                                "the files')")
    parser.add_argument("--fits", nargs="+", metavar="FIT.toml", help="part 2: these fits")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--part", type=int, choices=(1, 2, 3, 4, 5), help="run one part only")
    args = parser.parse_args()
    if not args.fits:
        args.resolution = args.resolution or 64
        args.spp = args.spp or 4
    print(f"variant {mi.variant()}, {np.__name__} {np.__version__}\n")
    if args.part in (None, 1):
        part1(args)
    if args.part in (None, 2):
        part2(args)
    if args.part in (None, 3):
        part3(args)
    if args.part in (None, 4):
        part4(args)
    if args.part in (None, 5):
        part5(args)


if __name__ == "__main__":
    main()
