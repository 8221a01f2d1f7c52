"""The Jacobian's paths, compared two at a time where they differ in one thing only.

    .venv/bin/python benchmarks/jacobian.py [--resolution 64] [--spp 4] [--repeats 10]

Every path gives the image and the Jacobian of the Phong sphere with kd (RGB), ks and n
fitted (5 columns) at the same samples (seed 0). The paths:

- Mitsuba's API: a primal `mi.render`, then `integrator.render_forward` once per
  parameter with that parameter's gradient set (every ray traced each pass);
- lumo's pass per parameter: `render_with_jacobian`'s pass with one parameter's leaf
  attached at a time, rendered in full (`specialise=False`) or shading the cached trace
  (`specialise=True`); every pass gives the image and one column;
- lumo's fused pass (`Renderer.render_with_jacobian`): the radiance evaluated once with
  every leaf attached and forward mode run once per leaf over the kept graph, rendered
  in full or shading the cached trace, the pass traced each call (`freeze=False`) or
  recorded once and replayed (`freeze=True`).

The comparisons (the ratio is the baseline's median time over the path's):

- (a) fused against a pass per parameter, both with the trace cache, and both without:
  what evaluating the radiance once for every column saves;
- (b) the trace cache on against off, both fused, neither frozen: what tracing the
  camera rays, their hits and the shadow rays once per seed saves;
- (c) frozen against traced, both fused with the trace cache: what replaying the
  recorded kernels saves. `freeze` applies only where shading calls its BSDFs through
  pointers, so (c) is measured on the sphere in front of a diffuse backdrop (two BSDFs
  at the first hits); on the sphere alone its one BSDF is called directly and a pass
  is never frozen;
- (d) Mitsuba's API against lumo's pass per parameter in full, both one pass per
  parameter without the cache: lumo's pass against Mitsuba's `render_forward` (the
  API's image needs its own primal render besides).

The paths run in one process, each on a renderer and scene of its own, after two untimed
calls each (compilation, the trace, a frozen pass's recording), then in turns (one call
of every path per repeat, so that load on the machine falls on all of them alike).
Prints, per path, the median time per Jacobian and the JIT kernels launched per
Jacobian (Dr.Jit's kernel history), then each comparison with its ratio and the
largest difference between its two Jacobians (at the last repeat's point).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import statistics
import tempfile
import time
from collections.abc import Callable

import drjit as dr
import mitsuba as mi
import numpy as np

import lumo
from lumo.render.film import split_channels
from lumo.render.passes import forward_pass, shade_forward

ROOT = pathlib.Path(__file__).resolve().parent.parent
KEYS = ["mat.ks", "mat.n", "mat.kd"]
X = np.array([0.4, 40.0, 0.2, 0.3, 0.6])
BACKDROP = ('    <shape type="rectangle" id="backdrop">\n'
            '        <transform name="to_world"><scale x="3" y="3"/>'
            '<translate z="-2"/></transform>\n'
            '        <bsdf type="diffuse"/>\n    </shape>\n</scene>')


# --------------------------------------------------------------------------------------
# The paths: (renderer, x) -> (image (height, width, 3), Jacobian (..., 3, len(x)))
# --------------------------------------------------------------------------------------


def mitsuba_api(renderer: lumo.Renderer, x: np.ndarray):
    """A primal render and one `render_forward` per parameter (Mitsuba's API)."""
    scene, params = renderer.scenes[0], renderer.values.params[0]
    renderer.values.assign_vector(x)
    image = np.asarray(mi.render(scene, spp=renderer.spp, seed=renderer.seed))
    columns = []
    for i in range(renderer.size):
        leaf = renderer.values.assign_vector(x, grad_index=i)
        dr.set_grad(leaf, 1.0)
        grad = scene.integrator().render_forward(scene, params, seed=renderer.seed,
                                                 spp=renderer.spp)
        columns.append(np.asarray(grad))
    renderer.values.assign_vector(x)
    return image, np.stack(columns, axis=-1)


def per_parameter(renderer: lumo.Renderer, x: np.ndarray):
    """`render_with_jacobian`'s pass once per parameter, with that parameter's leaf
    alone attached: the cached trace shaded where the renderer has one, else a full
    forward pass. Every pass gives the image; the last one's is returned. The passes
    are the renderer's own (`lumo.render.passes`), so that this path and the fused one
    run the same code and differ in the leaves attached per pass alone."""
    scene = renderer.scenes[0]
    traced = renderer.traces.of(0) if renderer.traceable[0] else None
    columns = []
    for k in range(renderer.size):
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        leaf = mi.Float(values[k])
        dr.enable_grad(leaf)
        values[k] = leaf
        renderer.values.assign(values, only=0)
        if traced is not None:
            developed = shade_forward(scene, traced, [leaf])
        else:
            developed = forward_pass(scene, [leaf], renderer.seed, renderer.spp)
        image, column = split_channels(developed, 1)
        columns.append(column[..., 0])
    renderer.values.assign([dr.opaque(mi.Float, float(v)) for v in x], only=0)
    return image, np.stack(columns, axis=-1)


def fused(renderer: lumo.Renderer, x: np.ndarray):
    """`render_with_jacobian`: one pass with every leaf attached."""
    renderer.forget()  # no hit in the renderer's cache of its last point: every call renders
    images, jacobian = renderer.render_with_jacobian(x)
    return images[0], jacobian[0]


@dataclasses.dataclass
class Path:
    """One way to the Jacobian, on a renderer of its own, and what it measured."""

    label: str
    run: Callable[[lumo.Renderer, np.ndarray], tuple[np.ndarray, np.ndarray]]
    renderer: lumo.Renderer
    times: list[float] = dataclasses.field(default_factory=list)
    kernels: list[int] = dataclasses.field(default_factory=list)
    jacobian: np.ndarray | None = None

    def call(self, x: np.ndarray) -> None:
        """One timed call at `x`, with its JIT kernels counted."""
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        start = time.perf_counter()
        _, self.jacobian = self.run(self.renderer, x)
        self.times.append(time.perf_counter() - start)
        history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        self.kernels.append(sum(1 for e in history if e.get("type") == dr.KernelType.JIT))

    @property
    def seconds(self) -> float:
        return statistics.median(self.times)


# --------------------------------------------------------------------------------------
# The comparisons
# --------------------------------------------------------------------------------------

# (what it compares, the baseline's path, the path): one difference between the two.
COMPARISONS = [
    ("(a) fused vs a pass per parameter, both with the trace cache",
     "per parameter, cached", "fused, cached"),
    ("(a) fused vs a pass per parameter, both without the trace cache",
     "per parameter, in full", "fused, in full"),
    ("(b) the trace cache on vs off, both fused, not frozen",
     "fused, in full", "fused, cached"),
    ("(c) frozen vs not frozen, both fused with the trace cache (sphere + backdrop)",
     "fused, cached, backdrop", "fused, cached, frozen, backdrop"),
    ("(d) lumo's pass vs Mitsuba's render_forward, both one per parameter, no cache",
     "Mitsuba's API", "per parameter, in full"),
]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    sphere = ROOT / "scenes" / "phong_sphere.xml"
    with tempfile.TemporaryDirectory() as tmp:
        backdrop = pathlib.Path(tmp) / "phong_backdrop.xml"
        backdrop.write_text(sphere.read_text().replace("</scene>", BACKDROP))

        def renderer(path, **options):
            scene = lumo.load_scene(path, {"resolution": args.resolution})
            return lumo.Renderer([scene], KEYS, spp=args.spp, **options)

        paths = [
            Path("Mitsuba's API", mitsuba_api, renderer(sphere, specialise=False)),
            Path("per parameter, in full", per_parameter, renderer(sphere, specialise=False)),
            Path("fused, in full", fused, renderer(sphere, specialise=False)),
            Path("per parameter, cached", per_parameter,
                 renderer(sphere, specialise=True, freeze=False)),
            Path("fused, cached", fused, renderer(sphere, specialise=True, freeze=False)),
            Path("fused, cached, backdrop", fused,
                 renderer(backdrop, specialise=True, freeze=False)),
            Path("fused, cached, frozen, backdrop", fused,
                 renderer(backdrop, specialise=True, freeze=True)),
        ]
        for path in paths:
            for k in range(2):  # compile, trace, record
                path.run(path.renderer, X * (1.001 + 0.001 * k))
        for k in range(args.repeats):
            for path in paths:
                path.call(X * (1 + 0.01 * (k + 1)))
    by_label = {p.label: p for p in paths}
    # Each path is what its label says: cached where it says so, frozen only there.
    for p in paths:
        if all(p.renderer.traceable) != ("cached" in p.label):
            raise RuntimeError(f"{p.label}: traceable {p.renderer.traceable}")
        if bool(p.renderer.jacobians.frozen) != ("frozen" in p.label):
            raise RuntimeError(f"{p.label}: frozen passes {list(p.renderer.jacobians.frozen)}")

    print(f"Phong sphere (kd, ks, n: {paths[0].renderer.size} columns), "
          f"{args.resolution}x{args.resolution}, {args.spp} spp, {mi.variant()}; "
          f"median of {args.repeats} per Jacobian")
    width = max(len(p.label) for p in paths)
    for p in paths:
        print(f"  {p.label:{width}s}  {p.seconds * 1e3:8.2f} ms  "
              f"{statistics.median(p.kernels):4.0f} kernels")
    print("comparisons (baseline's time / path's time, measured in this run):")
    for words, base, path in COMPARISONS:
        b, p = by_label[base], by_label[path]
        difference = np.abs(b.jacobian - p.jacobian).max()
        print(f"  {words}\n      {b.seconds / p.seconds:6.2f}x  "
              f"({base} {b.seconds * 1e3:.2f} ms -> {path} {p.seconds * 1e3:.2f} ms; "
              f"Jacobians differ by {difference:.2e}, scale {np.abs(b.jacobian).max():.2f})")


if __name__ == "__main__":
    main()
