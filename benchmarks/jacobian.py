"""The fused forward pass against Mitsuba's `render_forward` per parameter.

    .venv/bin/python benchmarks/jacobian.py [--resolution 64] [--repeats 10]

lumo's `Renderer.render_with_jacobian` traces the radiance once per target and runs
forward mode once per parameter over the kept graph. The baseline is what Mitsuba's
API offers: a primal `mi.render`, then `integrator.render_forward` once per parameter
with that parameter's gradient set. Both run on the Phong sphere with kd (RGB), ks and
n fitted (5 columns), in the same process, after one untimed call each (compilation).
Prints the median time per Jacobian, the kernels launched per Jacobian (Dr.Jit's kernel
history) and the largest difference between the two Jacobians.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import time

import drjit as dr
import mitsuba as mi
import numpy as np

import lumo

ROOT = pathlib.Path(__file__).resolve().parent.parent
KEYS = ["mat.ks", "mat.n", "mat.kd"]
X = np.array([0.4, 40.0, 0.2, 0.3, 0.6])


def baseline(renderer: lumo.Renderer, x: np.ndarray):
    """A primal render and one `render_forward` per parameter (Mitsuba's API)."""
    scene, params = renderer.scenes[0], renderer.params[0]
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


def fused(renderer: lumo.Renderer, x: np.ndarray):
    renderer.forget()  # no cache hits: every call renders
    images, jac = renderer.render_with_jacobian(x)
    return images[0], jac[0]


def measure(fn, renderer, repeats):
    fn(renderer, X * 1.001)  # compile
    times, kernels = [], []
    for k in range(repeats):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        t = time.perf_counter()
        out = fn(renderer, X * (1 + 0.01 * (k + 1)))
        times.append(time.perf_counter() - t)
        history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        kernels.append(sum(1 for e in history if e.get("type") == dr.KernelType.JIT))
    return statistics.median(times), statistics.median(kernels), out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    scene = lumo.load_scene(ROOT / "scenes" / "phong_sphere.xml",
                            {"resolution": args.resolution})
    renderer = lumo.Renderer([scene], KEYS, spp=args.spp)
    t_base, k_base, (_, jac_base) = measure(baseline, renderer, args.repeats)
    t_fused, k_fused, (_, jac_fused) = measure(fused, renderer, args.repeats)
    print(f"Phong sphere {args.resolution}x{args.resolution}, {args.spp} spp, "
          f"{renderer.size} columns, {mi.variant()}")
    print(f"primal + render_forward per column: {t_base * 1e3:7.2f} ms, {k_base:.0f} kernels")
    print(f"lumo's fused forward pass:          {t_fused * 1e3:7.2f} ms, {k_fused:.0f} kernels")
    print(f"ratio {t_base / t_fused:.2f}x; largest difference between the Jacobians "
          f"{np.abs(jac_base - jac_fused).max():.2e} (scale {np.abs(jac_base).max():.2f})")


if __name__ == "__main__":
    main()
