"""`fit()`: a fit definition in, a `FitResult` out.

The data flow: `FitSpec` -> one scene per target (the target's `set` values applied)
-> a `Renderer` over the fitted keys -> the targets (rendered at the truth, or read
from EXR) -> the parameters packed into an unconstrained `u` -> the solver -> the
physical values, status, history and final renders.

Residuals are `sqrt(weight) * (render - target)` over the masked pixels of every
target, concatenated; the loss is half their sum of squares.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Callable

import numpy as np

from lumo import backend
from lumo.errors import SpecError
from lumo.io import read_exr
from lumo.params import Packing
from lumo.problem import Renderer
from lumo.result import FitResult
from lumo.scene import load_scene
from lumo.spec import FitSpec, load_spec


class Problem:
    """The scenes, the renderer, the targets and the packing of one fit."""

    def __init__(self, spec: FitSpec):
        self.spec = spec
        self.packing = Packing(spec.parameters)
        scenes = [load_scene(spec.scene, {**spec.scene_set, **t.set}) for t in spec.targets]
        self.renderer = Renderer(scenes, self.packing.keys, spp=spec.render.spp,
                                 seed=spec.render.seed, resolution=spec.render.resolution,
                                 source=spec.source)
        if self.renderer.size != sum(self.packing.sizes):
            for p in spec.parameters:
                width = 3 if any(c.key == p.key and c.channel is not None
                                 for c in self.renderer.components) else 1
                if width != len(np.atleast_1d(p.init)):
                    raise SpecError(
                        f"'{p.key}' has {width} components, init has "
                        f"{len(np.atleast_1d(p.init))}", file=spec.source,
                        field=f"parameters.{p.name}.init")
        scene_values = self.renderer.current_values()
        truth = []
        i = 0
        for p, size in zip(spec.parameters, self.packing.sizes, strict=True):
            truth.append(scene_values[i:i + size] if p.truth is None else p.truth)
            i += size
        self.x_truth = self.packing.flatten(truth)
        self.x_init = self.packing.flatten([p.init for p in spec.parameters])
        self.targets, self.masks = self._targets()
        self.sqrt_w = np.array([np.sqrt(t.weight) for t in spec.targets])
        self.renderer.renders = 0  # the targets' renders are not the fit's

    def _targets(self):
        spec = self.spec
        synthetic = None
        shape = self.renderer.render(self.x_truth).shape[1:]
        images, masks = [], []
        for i, t in enumerate(spec.targets):
            if t.synthetic:
                if synthetic is None:
                    synthetic = self.renderer.render(self.x_truth).copy()
                images.append(synthetic[i])
            else:
                images.append(read_exr(t.image, shape=shape, field=f"targets[{i}].image"))
            if t.mask is not None:
                mask = read_exr(t.mask, field=f"targets[{i}].mask")
                if mask.shape[:2] != shape[:2]:
                    raise SpecError(f"mask is {mask.shape[1]}x{mask.shape[0]}, the sensor "
                                    f"{shape[1]}x{shape[0]}", file=t.mask,
                                    field=f"targets[{i}].mask")
                masks.append(np.broadcast_to(mask[..., :1] > 0, shape))
            else:
                masks.append(np.ones(shape, dtype=bool))
        return np.stack(images).astype(np.float64), np.stack(masks)

    def residual_numpy(self, x) -> np.ndarray:
        images = self.renderer.render(x).astype(np.float64)
        r = self.sqrt_w[:, None, None, None] * (images - self.targets)
        return r[self.masks]

    def loss(self, x) -> float:
        r = self.residual_numpy(x)
        return float(0.5 * np.dot(r, r))

    def parameters_json(self, x) -> dict:
        values = self.packing.unflatten(x)
        inits = self.packing.unflatten(self.x_init)
        out = {}
        for p in self.spec.parameters:
            truth = None if p.truth is None else (list(p.truth) if isinstance(p.truth, tuple)
                                                 else p.truth)
            out[p.name] = {"value": values[p.name], "init": inits[p.name], "truth": truth,
                           "key": p.key}
        return out


def fit(spec: FitSpec | str | pathlib.Path, *, method: str | None = None,
        max_steps: int | None = None, variant: str | None = None,
        on_step: Callable[[dict], None] | None = None) -> FitResult:
    """Recover the parameters of `spec` from its targets.

    Arguments:
        spec: a `FitSpec`, or the path of a fit file (TOML).
        method: overrides `[solver] method` (`lm` or `adam`).
        max_steps: overrides `[solver] max_steps`.
        variant: the Mitsuba variant (default: the active one, else `LUMO_VARIANT`).
        on_step: called after every step with its history entry (for progress).

    Returns:
        A `FitResult`; a fit that does not converge says so in its `status`.

    Raises:
        SpecError, SceneError, ImageError: bad input, named by file, field and value.
    """
    if not isinstance(spec, FitSpec):
        spec = load_spec(spec)
    if method is not None or max_steps is not None:
        solver = spec.solver
        from dataclasses import replace

        spec = spec.replace(solver=replace(solver, method=method or solver.method,
                                           max_steps=max_steps or solver.max_steps))
    if spec.solver.method not in ("lm", "adam"):
        raise SpecError(f"unknown method {spec.solver.method!r}", file=spec.source,
                        field="solver.method")
    if variant is not None:
        backend.set_variant(variant)
    else:
        backend.ensure_variant()

    problem = Problem(spec)
    renderer, packing = problem.renderer, problem.packing
    u0 = packing.to_unconstrained(problem.x_init)
    start = time.perf_counter()

    def physical(u) -> np.ndarray:
        return np.array([float(v) for v in packing.to_physical(list(u), np)])

    def record(u, loss=None) -> dict:
        x = physical(u)
        return {"step": 0, "seconds": time.perf_counter() - start, "renders": renderer.renders,
                "loss": problem.loss(x) if loss is None else float(loss),
                "values": packing.unflatten(x)}

    if spec.solver.method == "adam":
        outcome = _adam(problem, u0, record, on_step)
    else:
        outcome = _least_squares(problem, u0, record, on_step)
    seconds = time.perf_counter() - start

    x = physical(outcome.u)
    images = renderer.render(x)
    return FitResult(
        status=outcome.status,
        steps=outcome.steps,
        renders=renderer.renders,
        seconds=seconds,
        parameters=problem.parameters_json(x),
        history=outcome.history,
        method=spec.solver.method,
        loss=problem.loss(x),
        images=images,
        targets=problem.targets.astype(np.float32),
        source=None if spec.source is None else str(spec.source),
    )


def _least_squares(problem: Problem, u0, record, on_step):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from lumo.bridge import jax_renderer
    from lumo.solvers import solve_least_squares

    render = jax_renderer(problem.renderer)
    targets = jnp.asarray(problem.targets)
    masks = np.asarray(problem.masks)
    sqrt_w = jnp.asarray(problem.sqrt_w)[:, None, None, None]
    packing = problem.packing

    def residual(u):
        x = jnp.stack(packing.to_physical(u, jnp))
        r = sqrt_w * (render(x) - targets)
        return r[masks]

    spec = problem.spec.solver
    return solve_least_squares(residual, u0, method=spec.method, max_steps=spec.max_steps,
                               rtol=spec.rtol, atol=spec.atol, record=record, on_step=on_step)


def _adam(problem: Problem, u0, record, on_step):
    import drjit as dr
    import mitsuba as mi

    from lumo.solvers import solve_adam

    renderer, packing = problem.renderer, problem.packing
    targets = [mi.TensorXf(t.astype(np.float32)) for t in problem.targets]
    weights = [mi.TensorXf((w * w * m).astype(np.float32))
               for w, m in zip(problem.sqrt_w, problem.masks, strict=True)]

    def loss_and_backward(u):
        components = [dr.gather(mi.Float, u, i) for i in range(renderer.size)]
        renderer.assign(packing.to_physical(components, dr))
        loss = mi.Float(0.0)
        for scene, params, target, weight in zip(renderer.scenes, renderer.params, targets,
                                                 weights, strict=True):
            image = mi.render(scene, params, spp=renderer.spp, seed=renderer.seed)
            loss += 0.5 * dr.sum(weight * dr.square(image - target), axis=None)
        dr.backward(loss)
        renderer.renders += 2 * len(renderer.scenes)  # a primal and a reverse pass each
        return float(np.asarray(loss).reshape(-1)[0])

    spec = problem.spec.solver
    return solve_adam(loss_and_backward, u0, max_steps=spec.max_steps,
                      learning_rate=spec.learning_rate, rtol=spec.rtol, atol=spec.atol,
                      record=record, on_step=on_step)
