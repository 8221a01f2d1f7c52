"""`fit()`: a fit definition in, a `FitResult` out.

The data flow: `FitSpec` -> one scene per target (the target's `set` values applied)
-> a `Renderer` over the fitted keys -> the targets (rendered at the truth, or read
from EXR) -> the parameters packed into an unconstrained `u` -> the solver -> the
physical values, status, history and final renders.

Residuals are `sqrt(weight) * (render - target)` over the masked pixels of every
target, concatenated; the loss is half their sum of squares. Where the renderer traces
once, the pixels that no fitted material covers are left out of the masks: no
parameter moves them.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from collections.abc import Callable

import numpy as np

from lumo import backend
from lumo.analysis import analyse
from lumo.errors import SpecError
from lumo.io import read_exr
from lumo.params import Packing
from lumo.problem import Renderer
from lumo.result import FitResult
from lumo.scene import load_scene
from lumo.solvers import Outcome
from lumo.spec import FitSpec, load_spec, validate_spec


class Problem:
    """The scenes, the renderer, the targets and the packing of one fit."""

    def __init__(self, spec: FitSpec):
        self.spec = spec
        self.packing = Packing(spec.parameters)
        scenes = [load_scene(spec.scene, {**spec.scene_set, **t.set}) for t in spec.targets]
        self.renderer = Renderer(scenes, self.packing.keys, spp=spec.render.spp,
                                 seed=spec.render.seed, resolution=spec.render.resolution,
                                 reseed=spec.render.reseed, specialise=spec.render.specialise,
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
        # Pixels that no fitted material reaches are constant in every parameter: they
        # leave the residual and the Jacobian (only when the scenes are traced once).
        coverage = self.renderer.coverage()
        if coverage is not None:
            self.masks = self.masks & coverage
        self.sqrt_w = np.array([np.sqrt(t.weight) for t in spec.targets])
        self.renderer.renders = 0  # the targets' renders are not the fit's

    def _targets(self):
        spec = self.spec
        synthetic = None
        # The render at the start gives the shape, and is the one that
        # `plain_render_seconds` (and the solver's first step) would make anyway.
        shape = self.renderer.render(self.x_init).shape[1:]
        images, masks = [], []
        for i, t in enumerate(spec.targets):
            unclipped = None  # a photograph's pixels that are not clipped
            if t.synthetic:
                if synthetic is None:
                    synthetic = self._synthetic()
                image = synthetic[i]
                if t.noise > 0:
                    rng = np.random.default_rng(t.noise_seed)
                    image = image + rng.normal(0.0, t.noise, image.shape).astype(np.float32)
                images.append(image)
            elif t.reference is not None:
                from lumo.reference import render_reference

                images.append(render_reference(spec, t, shape, field=f"targets[{i}].reference"))
            elif t.image.suffix.lower() == ".png":
                # A photograph: linear, normalised by its light's intensity; clipped
                # pixels take no part (lumo.photometric).
                from lumo.photometric import read_target

                image, unclipped = read_target(t.image, shape=shape,
                                               field=f"targets[{i}].image")
                images.append(image)
            else:
                images.append(read_exr(t.image, shape=shape, field=f"targets[{i}].image"))
            if t.mask is not None:
                if t.mask.suffix.lower() == ".png":
                    from lumo.photometric import read_mask

                    mask = read_mask(t.mask)
                else:
                    mask = read_exr(t.mask, field=f"targets[{i}].mask")[..., 0] > 0
                if mask.shape != shape[:2]:
                    raise SpecError(f"mask is {mask.shape[1]}x{mask.shape[0]}, the sensor "
                                    f"{shape[1]}x{shape[0]}", file=t.mask,
                                    field=f"targets[{i}].mask")
                masks.append(np.broadcast_to(mask[..., None], shape))
            else:
                masks.append(np.ones(shape, dtype=bool))
            if unclipped is not None:
                masks[-1] = masks[-1] & unclipped[..., None]
        return np.stack(images).astype(np.float64), np.stack(masks)

    def _synthetic(self) -> np.ndarray:
        """The targets rendered at the truth, with `target_spp` and `target_seed`."""
        r, render = self.renderer, self.spec.render
        spp, seed, reseed = r.spp, r.seed, r.reseed
        r.spp = render.target_spp or spp
        r.seed = seed if render.target_seed is None else render.target_seed
        r.reseed = False
        try:
            self.renderer._assign(self.x_truth)
            return r._render_all().copy()
        finally:
            r.spp, r.seed, r.reseed = spp, seed, reseed

    def residual_numpy(self, x) -> np.ndarray:
        images = self.renderer.render(x).astype(np.float64)
        r = self.sqrt_w[:, None, None, None] * (images - self.targets)
        return r[self.masks]

    def loss(self, x) -> float:
        r = self.residual_numpy(x)
        return float(0.5 * np.sum(r * r))

    @property
    def labels(self) -> list[str]:
        """A name per component: the parameter's, with `[r]`, `[g]`, `[b]` for RGB."""
        labels = []
        for p, size in zip(self.spec.parameters, self.packing.sizes, strict=True):
            labels += [p.name] if size == 1 else [f"{p.name}[{c}]" for c in "rgb"]
        return labels

    def relative_errors(self, x) -> dict[str, float] | None:
        """Per parameter, `max |x - truth| / |truth|` over its components; None if any
        truth is unknown."""
        if any(p.truth is None for p in self.spec.parameters):
            return None
        values, truths = self.packing.unflatten(x), self.packing.unflatten(self.x_truth)
        return {name: float(np.max(np.abs(np.subtract(values[name], truths[name]))
                                   / np.maximum(np.abs(truths[name]), 1e-30)))
                for name in values}

    def plain_render_seconds(self, repeats: int = 3) -> float:
        """The time of one plain render of every target at the initial values (the
        unit of render equivalents); measured here, not counted as the fit's."""
        renders = self.renderer.renders
        self.renderer.render(self.x_init)  # compiled already by `_targets`: a cache hit
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            self.renderer._render_all()
            times.append(time.perf_counter() - t)
        self.renderer.renders = renders
        return min(times)

    def jacobian_of_residuals(self, x) -> np.ndarray:
        """`d r / d x` (m, p) in physical units."""
        _, jac = self.renderer.render_with_jacobian(x)
        return (self.sqrt_w[:, None, None, None, None] * jac)[self.masks]

    def uncertainty(self, x):
        from lumo.uncertainty import covariance

        scales = []
        for p, size in zip(self.spec.parameters, self.packing.sizes, strict=True):
            lo, hi = p.bounds
            scales += [hi - lo if np.isfinite(hi - lo) else 1.0] * size
        # Residuals against photographs or another model's renders are misfit more than
        # noise, correlated within each image: the covariance is clustered by target.
        clusters = None
        if not any(t.synthetic for t in self.spec.targets):
            index = np.arange(len(self.spec.targets))[:, None, None, None]
            clusters = np.broadcast_to(index, self.masks.shape)[self.masks]
        return covariance(self.jacobian_of_residuals(x), self.residual_numpy(x), self.labels,
                          scales=scales, clusters=clusters)

    def parameters_json(self, x, uncertainty=None) -> dict:
        values = self.packing.unflatten(x)
        inits = self.packing.unflatten(self.x_init)
        out = {}
        i = 0
        for p, size in zip(self.spec.parameters, self.packing.sizes, strict=True):
            truth = None if p.truth is None else (list(p.truth) if isinstance(p.truth, tuple)
                                                 else p.truth)
            se = None
            if uncertainty is not None:
                chunk = list(uncertainty.standard_errors[i:i + size])
                se = None if any(s is None for s in chunk) else (chunk[0] if size == 1 else chunk)
            i += size
            out[p.name] = {"value": values[p.name], "init": inits[p.name], "truth": truth,
                           "standard_error": se, "key": p.key}
        return out


ILL_CONDITIONED = 1e7  # condition number of the column-scaled Jacobian
# Parameters that act on the image only through a coefficient: with it 0 they do nothing.
# (`eta` too, for a BSDF with a roughness: Cook-Torrance's Fresnel multiplies ks.)
_ACTS_THROUGH = {"n": "ks", "roughness": "ks", "nt": "kt"}


def _scene_value(problem: Problem, x, key: str) -> float | None:
    """The first component of `key`'s value: fitted, else the (first) scene's."""
    fitted = dict(zip([p.key for p in problem.spec.parameters],
                      problem.packing.unflatten(x).values(), strict=True))
    if key in fitted:
        return float(np.atleast_1d(fitted[key])[0])
    scene = problem.renderer.params[0]
    if key in scene.keys():
        return float(np.asarray(scene[key]).reshape(-1)[0])
    return None


def _through_zero(problem: Problem, x) -> dict[str, str]:
    """The fitted parameters whose coefficient is 0 (`n` where `ks` is), with a reason.

    A fitted coefficient counts as 0 below 1e-4 of its range (a fit into a vanishing
    lobe may stop just short of 0), a fixed one below 1e-6. Cook-Torrance's `ks` and
    `eta`, both fitted, with `ks` at 0: the image says only that `ks F(eta)` is 0, which
    `eta = 1` gives as well, so `ks` is named too."""
    out = {}
    scene = problem.renderer.params[0]
    ranges = {p.key: p.bounds[1] - p.bounds[0] for p in problem.spec.parameters}
    fitted_keys = {p.key: p.name for p in problem.spec.parameters}
    for p in problem.spec.parameters:
        bsdf, _, leaf = p.key.rpartition(".")
        coefficient = _ACTS_THROUGH.get(leaf)
        fresnel = leaf == "eta" and f"{bsdf}.roughness" in scene.keys()
        if fresnel:
            coefficient = "ks"
        key = f"{bsdf}.{coefficient}"
        value = None if coefficient is None else _scene_value(problem, x, key)
        zero = 1e-4 * ranges[key] if key in ranges else 1e-6
        if value is None:
            continue
        if abs(value) < zero:
            out[p.name] = f"{p.name} unidentifiable: {coefficient} is 0"
            if fresnel and key in fitted_keys:
                ks = fitted_keys[key]
                out[ks] = (f"{ks} unidentifiable: it fits 0, but eta = 1 (no Fresnel "
                           f"reflection) gives the same image")
        elif fresnel and key in fitted_keys:
            # With both fitted, the lobe is weighted by ks F(eta), F(eta) from
            # ((eta - 1) / (eta + 1))^2 at normal incidence: that weight at 0 (a fit
            # on its way along ks F(eta) = 0 towards eta = 1) is ks at 0.
            eta = _scene_value(problem, x, p.key)
            weight = abs(value) * ((eta - 1.0) / (eta + 1.0)) ** 2
            if weight < zero:
                ks = fitted_keys[key]
                out[p.name] = out[ks] = (
                    f"{p.name} and {ks} unidentifiable: the lobe's weight ks F(eta) is "
                    f"{weight:.2g} at normal incidence, as if ks were 0 or eta 1")
    return out


# A fitted coefficient within this many standard errors of 0 is consistent with 0 (at
# about 95%): the targets do not show its lobe, so what acts through it is not identified.
ZERO_WITHIN = 2.0


def _consistent_with_zero(problem: Problem, x, uncertainty) -> dict[str, str]:
    """The fitted parameters whose fitted coefficient (`ks` for `n`) is within
    `ZERO_WITHIN` standard errors of 0 (but not 0 itself: `_through_zero`), with a
    reason. The standard errors are the uncertainty's: clustered by target for
    photographs, where the residuals are misfit more than noise."""
    errors = dict(zip(uncertainty.labels, uncertainty.standard_errors, strict=True))
    names = {p.key: p.name for p in problem.spec.parameters}
    values = problem.packing.unflatten(x)
    how = (f"clustered over {uncertainty.clusters} targets" if uncertainty.method == "clustered"
           else "from the residuals' variance")
    out = {}
    for p in problem.spec.parameters:
        bsdf, _, leaf = p.key.rpartition(".")
        coefficient = names.get(f"{bsdf}.{_ACTS_THROUGH.get(leaf)}")
        if f"{bsdf}.eta" in names:
            continue  # the lobe's weight is ks F(eta): ks's error is the trade-off's
        error = errors.get(coefficient)
        if error is None or np.ndim(values[coefficient]) != 0:
            continue
        value = float(values[coefficient])
        if abs(value) < ZERO_WITHIN * error:
            out[p.name] = (f"{p.name} unidentifiable: {coefficient} = {value:.3g} ± {error:.2g} "
                           f"is within {ZERO_WITHIN:g} standard errors of 0 ({how})")
    return out


# A parameter whose column of the Jacobian lives on fewer pixels than this (its
# participation ratio, `(sum J^2)^2 / sum J^4`, over the channels) is not resolved by the
# image: a highlight smaller than a pixel, caught by a sample or two. A fit then stops
# where it started, or anywhere, and calls it converged.
MIN_PIXELS = 1.25
# The parameters of a highlight, which the test is for (eta's refraction, say, may
# rightly live on a few rim pixels).
_HIGHLIGHT = ("ks", "n", "roughness", "kt", "nt")


def _unresolved(problem: Problem, x) -> dict[str, float]:
    """The components of a highlight's parameters whose (nonzero) Jacobian column covers
    fewer than `MIN_PIXELS` pixels, with the number it covers. Uses the Jacobian at `x`
    (cached by the fit)."""
    squares = np.square(problem.jacobian_of_residuals(x).astype(np.float64))
    total, fourth = squares.sum(axis=0), np.square(squares).sum(axis=0)
    # Over all targets together: each view's pixels add to what the fit sees.
    ratio = np.divide(total * total, fourth, out=np.zeros_like(total), where=fourth > 0)
    pixels = ratio / problem.targets.shape[-1]
    leaves = [p.key.rpartition(".")[2] for p, size in
              zip(problem.spec.parameters, problem.packing.sizes, strict=True)
              for _ in range(size)]
    return {label: float(k) for label, leaf, k in zip(problem.labels, leaves, pixels,
                                                       strict=True)
            if leaf in _HIGHLIGHT and 0 < k < MIN_PIXELS}


def _misfit(problem: Problem, x) -> str | None:
    """Where every target is synthetic and rendered with the fit's own samples, the
    residual at the truth is exactly the targets' noise: a residual well above it means
    the fit stopped elsewhere (a local minimum, a start outside the basin)."""
    spec = problem.spec
    if (not all(t.synthetic for t in spec.targets) or spec.render.reseed
            or spec.render.target_spp is not None or spec.render.target_seed is not None):
        return None
    residuals = problem.residual_numpy(x)
    if residuals.size == 0:
        return None
    rms = float(np.sqrt(np.mean(np.square(residuals))))
    scale = float(np.sqrt(np.mean(np.square(problem.targets[problem.masks]))))
    noise = max(t.noise for t in spec.targets)
    if rms > max(3.0 * noise, 1e-4 * scale):
        return (f"a local minimum: the residuals' RMS is {rms:.3g} ({rms / scale:.2g} of the "
                f"targets'), but the synthetic targets' noise is {noise:g}; start nearer")
    return None


def _target_trouble(problem: Problem) -> tuple[str, str] | None:
    """A target image (read from a file) the model cannot render: constant (all black,
    say), or clipped (many pixel values at exactly its maximum)."""
    for i, t in enumerate(problem.spec.targets):
        if t.synthetic:
            continue
        values = problem.targets[i][problem.masks[i]]
        if values.size == 0:
            continue
        top = float(values.max())
        if top == float(values.min()):
            return "constant_target", (f"target {i} is constant ({top:g} everywhere): it "
                                       f"shows no shading, so the fitted values do not "
                                       f"describe the material")
        count = int(np.count_nonzero(values == top))
        if top > 0 and count >= max(8, 0.002 * values.size):
            return "clipped_target", (f"target {i} has {count} pixel values at exactly its "
                                      f"maximum {top:g}, as if clipped: the fit is biased; "
                                      f"mask them out")
    return None


def disclaim(uncertainty, names):
    """`uncertainty` with the parameters `names` (or their components) unidentifiable
    too: no standard error, no correlations."""
    labels = uncertainty.labels
    drop = {i for i, label in enumerate(labels) if label in names or label.split("[")[0] in names}
    extra = tuple(labels[i] for i in sorted(drop) if labels[i] not in uncertainty.unidentifiable)
    if not extra:
        return uncertainty
    return dataclasses.replace(
        uncertainty, unidentifiable=tuple(uncertainty.unidentifiable) + extra,
        standard_errors=tuple(None if i in drop else se
                              for i, se in enumerate(uncertainty.standard_errors)),
        correlations=tuple(tuple(None if i in drop or j in drop else c
                                 for j, c in enumerate(row))
                           for i, row in enumerate(uncertainty.correlations)))


def diagnose(status: str, problem: Problem, x, uncertainty) -> tuple[str, str, list[str]]:
    """The fit's status, a sentence saying why, and the parameters it names
    unidentifiable, where the solver's own status would claim more than the targets
    support.

    A solver can report `successful` on a parameter the targets say nothing about (it
    stopped moving because nothing moves it): that fit is `unidentifiable`, naming
    the parameters and, where lumo knows it, the reason ("n unidentifiable: ks is 0",
    also when `ks` ends at 0 and the Jacobian still has a sliver of `n`, or when `ks`
    is within `ZERO_WITHIN` standard errors of 0 in a converged fit, which for
    photographs are clustered by target (`lumo.uncertainty`); "the highlight
    covers no pixel" where a parameter's column of the Jacobian spans under
    `MIN_PIXELS` pixels, a highlight smaller than a pixel). A nearly
    singular Jacobian makes it `ill_conditioned`. A target image that the model cannot
    render makes it `constant_target` (an image with one value everywhere, all black
    included) or `clipped_target` (many values at exactly the image's maximum); the
    reasons for unidentifiable parameters follow. A `successful` fit to noise-free
    synthetic targets that ends with residuals above their noise is a `local_minimum`.
    """
    through_zero = _through_zero(problem, x)
    unresolved = _unresolved(problem, x)
    # The covariance describes the estimate at a minimum only: a fit stopped short
    # has residuals, and standard errors, that say where it stopped.
    near_zero = _consistent_with_zero(problem, x, uncertainty) \
        if status == "successful" else {}
    names = list(uncertainty.unidentifiable)
    names += [name for name in [*through_zero, *unresolved, *near_zero] if name not in names]
    reasons = []
    for name in names:
        p = next(p for p in problem.spec.parameters if name.split("[")[0] == p.name)
        bsdf = p.key.rpartition(".")[0]
        eta = _scene_value(problem, x, f"{bsdf}.eta")
        if p.name in through_zero:
            reasons.append(through_zero[p.name])
        elif p.name in near_zero:
            reasons.append(near_zero[p.name])
        elif name in unresolved:
            reasons.append(f"{name} unidentifiable: the targets see it in about "
                           f"{unresolved[name]:.1f} pixels (the highlight covers no pixel); "
                           f"raise the resolution or spp")
        elif p.key.rpartition(".")[2] in _ACTS_THROUGH:
            reasons.append(f"{name} unidentifiable: the highlight covers no pixel, or "
                           f"the targets do not depend on it")
        elif (p.key.endswith(".ks") and eta is not None and abs(eta - 1) < 1e-3
              and _scene_value(problem, x, f"{bsdf}.roughness") is not None):
            reasons.append(f"{name} unidentifiable: eta is 1, so Fresnel reflects nothing")
        else:
            reasons.append(f"{name} unidentifiable: the targets do not depend on it")
    reasons = list(dict.fromkeys(reasons))  # one sentence may name two parameters
    trouble = _target_trouble(problem)
    if trouble is not None:
        return trouble[0], "; ".join([trouble[1]] + reasons), names
    if names:
        return "unidentifiable", "; ".join(reasons), names
    misfit = _misfit(problem, x) if status == "successful" else None
    if misfit is not None:
        return "local_minimum", misfit, names
    if uncertainty.condition > ILL_CONDITIONED:
        return "ill_conditioned", (f"ill-conditioned: the Jacobian's condition number is "
                                   f"{uncertainty.condition:.2g}"), names
    messages = {
        "successful": "converged within the solver's tolerance",
        "max_steps_reached": "stopped at max_steps before converging",
        "nonlinear_divergence": "the solver diverged",
        "nonfinite": "non-finite values appeared during the solve",
    }
    return status, messages.get(status, status), names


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
    else:
        validate_spec(spec)  # built in Python: the checks a fit file gets
    if method is not None or max_steps is not None:
        solver = spec.solver
        from dataclasses import replace

        spec = spec.replace(solver=replace(solver, method=method or solver.method,
                                           max_steps=max_steps or solver.max_steps))
    from lumo.solvers import METHODS

    if spec.solver.method not in METHODS:
        raise SpecError(f"unknown method {spec.solver.method!r}", file=spec.source,
                        field="solver.method")
    if variant is not None:
        backend.set_variant(variant)
    else:
        backend.ensure_variant()
    with _one_blas_thread():
        return _fit(spec, on_step)


def _one_blas_thread():
    """The BLAS libraries (NumPy's, and SciPy's under JAX's LAPACK calls) on one thread
    while a fit runs. Its matrices have a few rows or columns, and an OpenBLAS worker
    that ran once spins for about 0.1 s after: on a machine with few cores it took a
    core from Dr.Jit's kernels, and the fit's thread waited for the next scheduler tick
    (4 ms) about once a fit (`benchmarks/specialise.py --part 5`). A library loaded
    during a fit (SciPy's, at JAX's first LAPACK call) is held from the next fit on."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _fit(spec: FitSpec, on_step) -> FitResult:
    problem = Problem(spec)
    renderer, packing = problem.renderer, problem.packing
    u0 = packing.to_unconstrained(problem.x_init)
    render_seconds = problem.plain_render_seconds()
    # The trace done once (when the problem found the covered pixels) is the fit's.
    start = time.perf_counter() - renderer.trace_seconds

    def physical(u) -> np.ndarray:
        return np.array([float(v) for v in packing.to_physical(list(u), np)])

    def record(u, loss=None, x=None, at=None) -> dict:
        """The history entry at `u` (or `x`), as of now or of `at` (a time and the
        renders then)."""
        now, renders = (time.perf_counter(), renderer.renders) if at is None else at
        seconds = now - start
        x = physical(u) if x is None else np.asarray(x, dtype=np.float64)
        return {"step": 0, "seconds": seconds, "render_equivalents": seconds / render_seconds,
                "renders": renders,
                "loss": problem.loss(x) if loss is None else float(loss),
                "values": packing.unflatten(x),
                "errors": problem.relative_errors(x)}

    if spec.solver.method == "adam":
        outcome = _adam(problem, u0, record, on_step)
    else:
        outcome = _optimistix(problem, u0, record, on_step)
    seconds = time.perf_counter() - start

    x = physical(outcome.u)
    images = renderer.render(x)
    renders = renderer.renders
    # The analysis at the solution costs one Jacobian; it is not part of the solve's
    # seconds and renders.
    uncertainty = problem.uncertainty(x)
    status, reason, unidentifiable = diagnose(outcome.status, problem, x, uncertainty)
    # What the diagnosis names unidentifiable gets no standard error either.
    uncertainty = disclaim(uncertainty, unidentifiable)
    return FitResult(
        status=status,
        reason=reason,
        steps=outcome.steps,
        renders=renders,
        seconds=seconds,
        render_seconds=render_seconds,
        settings={"spp": spec.render.spp, "seed": spec.render.seed,
                  "resolution": [int(problem.targets.shape[2]), int(problem.targets.shape[1])],
                  "targets": len(spec.targets)},
        residual_count=int(problem.masks.sum()),
        parameters=problem.parameters_json(x, uncertainty),
        uncertainty=uncertainty.to_json(),
        history=outcome.history,
        method=spec.solver.method,
        loss=problem.loss(x),
        images=images,
        targets=problem.targets.astype(np.float32),
        source=None if spec.source is None else str(spec.source),
        analysis=tuple(analyse(renderer.scenes[0], packing.keys).lines()),
    )


def _optimistix(problem: Problem, u0, record, on_step):
    from lumo import bridge
    from lumo.solvers import solve_optimistix

    history: list[dict] = []
    steps: list[tuple] = []  # (x, loss, (time, renders)) of the steps not recorded yet

    def hook(x, loss):
        # Once per Jacobian, i.e. once per solver step, at the point it evaluates. The
        # entries are made after the solve, unless a caller watches the steps.
        steps.append((np.array(x, dtype=np.float64), loss,
                      (time.perf_counter(), problem.renderer.renders)))
        if on_step:
            entries()
            on_step(history[-1])

    def entries():
        for x, loss, at in steps:
            history.append(record(None, loss, x=x, at=at))
            history[-1]["step"] = len(history) - 1
        steps.clear()

    kinds, lo, hi = problem.packing.arrays()
    rid = bridge.register(bridge.Residuals(problem.renderer, problem.targets, problem.sqrt_w,
                                           problem.masks, hook))
    try:
        # NumPy arrays: the compiled solve takes them as they are (each `jnp.asarray`
        # dispatched a conversion of its own).
        args = (np.asarray(rid, dtype=np.int32), np.asarray(kinds), np.asarray(lo),
                np.asarray(hi))
        spec = problem.spec.solver
        u, status, count = solve_optimistix(u0, args, method=spec.method,
                                            max_steps=spec.max_steps, rtol=spec.rtol,
                                            atol=spec.atol)
    finally:
        bridge.unregister(rid)
    entries()
    return Outcome(u, status, count, history)


def _adam(problem: Problem, u0, record, on_step):
    import drjit as dr
    import mitsuba as mi

    from lumo.problem import owned
    from lumo.solvers import solve_adam

    renderer, packing = problem.renderer, problem.packing
    targets = [owned(t.astype(np.float32), mi.TensorXf) for t in problem.targets]
    weights = [owned((w * w * m).astype(np.float32), mi.TensorXf)
               for w, m in zip(problem.sqrt_w, problem.masks, strict=True)]

    name = problem.spec.solver.adam_integrator
    try:
        # Mitsuba's usual workflow renders with its own integrator (`prb`).
        integrator = None if name is None else mi.load_dict({"type": name})
    except RuntimeError as exc:
        raise SpecError(f"Mitsuba has no integrator {name!r}", file=problem.spec.source,
                        field="solver.adam_integrator") from exc

    def loss_and_backward(u):
        components = [dr.gather(mi.Float, u, i) for i in range(renderer.size)]
        renderer.assign(packing.to_physical(components, dr))
        loss = mi.Float(0.0)
        seed = renderer.next_seed()
        for scene, params, target, weight in zip(renderer.scenes, renderer.params, targets,
                                                 weights, strict=True):
            image = mi.render(scene, params, spp=renderer.spp, seed=seed, integrator=integrator)
            loss += 0.5 * dr.sum(weight * dr.square(image - target), axis=None)
        dr.backward(loss)
        renderer.renders += 2 * len(renderer.scenes)  # a primal and a reverse pass each
        return float(np.asarray(loss).reshape(-1)[0])

    spec = problem.spec.solver
    return solve_adam(loss_and_backward, u0, max_steps=spec.max_steps,
                      learning_rate=spec.learning_rate, rtol=spec.rtol, atol=spec.atol,
                      record=record, on_step=on_step)
