"""One fit's problem: the scenes, the renderer, the targets and the packing.

Residuals are `sqrt(weight) * (render - target)` over the masked pixels of every
target, concatenated; the loss is half their sum of squares. Where the renderer traces
once, the pixels that no fitted material covers are left out of the masks: no
parameter moves them.
"""

from __future__ import annotations

import contextlib
import pathlib
import time
from collections.abc import Mapping

import numpy as np

from lumo.errors import SpecError
from lumo.fitting.params import Packing, components
from lumo.fitting.photometric import check_photographs, photograph, read_mask
from lumo.fitting.reference import render_reference
from lumo.fitting.result import relative_error
from lumo.fitting.spec import FitSpec, default_memory_limit
from lumo.fitting.uncertainty import Rows, covariance, own_noise
from lumo.io import read_exr
from lumo.render.analysis import sample_reach
from lumo.render.renderer import Renderer
from lumo.render.scene import check_samples, load_scene, outside_domain

# The float32 steps of a parameter's value below which a Gauss-Newton step is not
# judged (`Problem.gauss_newton_excess`): renders in float32 resolve no finer.
FLOAT32_STEPS = 4


class Problem:
    """The scenes, the renderer, the targets and the packing of one fit of scalar
    parameters: its vector `x` is the packing's, and it linearises into the sums of a
    few parameters (`lumo.fitting.residuals.Residuals`).

    A problem kind that fits more (`lumo.fitting.texture_fit.TexelProblem`) puts its
    own entries before the packing's, `texel_count` of them, and says how it
    linearises (`structure`, which chooses the solve: `lumo.fitting.run.KINDS`)."""

    # How the residuals linearise: `dense`, the sums of a few parameters.
    structure = "dense"
    texel_count = 0  # the entries of `x` before the packing's

    def __init__(self, spec: FitSpec, scenes=None):
        self.spec = spec
        scenes = load_scenes(spec) if scenes is None else scenes
        for spp, name in ((spec.render.spp, "spp"), (spec.render.target_spp, "target_spp")):
            check_samples(scenes[0], spp, spec.render.resolution, file=spec.source,
                          field=f"render.{name}")
        self.packing = Packing(self._scalar_parameters(scenes))
        self.memory_limit = spec.render.memory_limit or default_memory_limit()
        self.renderer = Renderer(scenes, self.packing.keys, spp=spec.render.spp,
                                 seed=spec.render.seed, resolution=spec.render.resolution,
                                 reseed=spec.render.reseed, specialise=spec.render.specialise,
                                 sampler=spec.render.fit_sampler(spec.solver.method),
                                 source=spec.source,
                                 memory_limit=self.memory_limit,
                                 scopes=[p.target for p in self.packing.parameters])
        if self.renderer.size != sum(self.packing.sizes):
            for p in self.packing.parameters:
                width = 3 if any(c.key == p.key and c.channel is not None
                                 for c in self.renderer.values.components) else 1
                if width != components(p.init):
                    raise SpecError(
                        f"'{p.key}' has {width} components, init has "
                        f"{components(p.init)}", file=spec.source,
                        field=f"{p.field}.init")
        check_domains(spec, self.renderer.values.params[0])
        scene_values = self.renderer.values.current()
        truth = []
        i = 0
        for p, size in zip(self.packing.parameters, self.packing.sizes, strict=True):
            truth.append(scene_values[i:i + size] if p.truth is None else p.truth)
            i += size
        self.x_truth = self.packing.flatten(truth)
        self.x_init = self.packing.flatten([p.init for p in self.packing.parameters])
        self._prepare()
        # Per image target, how it was read: `result.json`'s `settings.photographs`.
        self.photographs: list[dict] = []
        self.targets, self.masks = self._targets()
        # Pixels that no fitted material reaches are constant in every parameter: they
        # leave the residual and the Jacobian (only when the scenes are traced once).
        coverage = self.renderer.coverage([p.key for p in spec.parameters])
        if coverage is not None:
            self.masks = self.masks & coverage
        self.sqrt_w = np.array([np.sqrt(t.weight) for t in spec.targets])
        self.renderer.renders = 0  # the targets' renders are not the fit's

    def _scalar_parameters(self, scenes) -> tuple:
        """The parameters the renderer holds (every one; a texel fit's scalars).

        Raises:
            SpecError: one whose init or truth is an image.
        """
        return check_scalars(self.spec, self.spec.parameters)

    def _prepare(self) -> None:
        """What a subclass readies before the targets are rendered."""

    def ready(self, method: str) -> None:
        """What the solve by `method` needs before its clock starts."""

    def render(self, x) -> np.ndarray:
        """The images at the fit's vector `x`."""
        return self.renderer.render(x)

    # ------------------------------------------------- the vector and its coordinates
    def values(self, x) -> dict[str, float | list[float]]:
        """The packing's parameters' values in `x`, by name."""
        return self.packing.unflatten(x[self.texel_count:])

    def physical(self, u) -> np.ndarray:
        """The fit's vector `x` of the unconstrained `u` (NumPy, float64)."""
        return np.array([float(v) for v in
                         self.packing.to_physical(list(u[self.texel_count:]), np)])

    def unconstrained(self, x) -> np.ndarray:
        """`u` of the fit's vector `x`: the inverse of `physical`."""
        return self.packing.to_unconstrained(x)

    def adam_pass(self, targets: list, weights: list, integrator):
        """`(u, step) -> loss` for `lumo.fitting.solvers.solve_adam`: the scenes
        rendered by `mi.render` (with `integrator`, else each scene's own) at the
        physical values of `u` (a `mi.Float` with its gradient enabled), with the
        samples of seed `seed + step` (Mitsuba's workflow), the loss `0.5 sum w (image -
        target)^2` and its reverse pass. `targets` and `weights`: per target, a
        `mi.TensorXf` of the image's shape."""
        import drjit as dr
        import mitsuba as mi

        renderer, packing = self.renderer, self.packing

        def loss_and_backward(u, step):
            components = [dr.gather(mi.Float, u, i) for i in range(renderer.size)]
            renderer.values.assign(packing.to_physical(components, dr))
            loss = mi.Float(0.0)
            # A new draw of the samples at every step, as in Mitsuba's tutorials;
            # `mi.render` decorrelates the reverse pass's from them (`seed_grad`).
            seed = renderer.seed + step
            for scene, params, target, weight in zip(renderer.scenes, renderer.values.params,
                                                     targets, weights, strict=True):
                image = mi.render(scene, params, spp=renderer.spp, seed=seed,
                                  integrator=integrator)
                loss += 0.5 * dr.sum(weight * dr.square(image - target), axis=None)
            dr.backward(loss)
            renderer.renders += 2 * len(renderer.scenes)  # a primal and a reverse pass each
            return float(np.asarray(loss).reshape(-1)[0])

        return loss_and_backward

    def after_adam(self) -> None:
        """The scenes' values plain again, off Adam's graph, where a kind needs it."""

    def assign(self, x) -> None:
        """Write the fit's vector `x` into every scene."""
        self.renderer.values.assign_vector(x)

    def _targets(self):
        spec = self.spec
        synthetic = None
        # The render at the start gives the shape, and is the one that
        # `plain_render_seconds` (and the solver's first step) would make anyway.
        shape = self.render(self.x_init).shape[1:]
        # In float32, as read and rendered (each difference with a render is taken in
        # float64, exact for two float32 values), filled target by target: no list of
        # decoded images besides.
        images = np.empty((len(spec.targets),) + shape, np.float32)
        masks = []
        # The image files first, from their headers: a fit whose targets would be read
        # in silently different ways is refused before a pixel is decoded.
        photographs = {i: photograph(t.image, transfer=t.transfer, intensity=t.intensity,
                                     clip=t.clip, field=f"targets[{i}]")
                       for i, t in enumerate(spec.targets) if t.image is not None}
        check_photographs(photographs)
        for i, t in enumerate(spec.targets):
            unclipped = None  # a photograph's pixels that are not clipped
            if t.synthetic:
                if synthetic is None:
                    synthetic = self._synthetic()
                images[i] = synthetic[i]
                if t.noise > 0:
                    rng = np.random.default_rng(t.noise_seed)
                    images[i] += rng.normal(0.0, t.noise, shape).astype(np.float32)
            elif t.reference is not None:
                images[i] = render_reference(spec, t, shape, field=f"targets[{i}].reference")
            else:
                # An image file: linear Rec. 709, normalised by its light's intensity,
                # clipped pixels taking no part, the same rules for every format
                # (lumo.fitting.photometric.Photograph).
                images[i], unclipped = photographs[i].read(shape=shape,
                                                           field=f"targets[{i}].image")
            if t.mask is not None:
                if t.mask.suffix.lower() == ".png":
                    mask = read_mask(t.mask)
                else:  # as a PNG's: the pixels where any channel is above 0
                    mask = np.any(read_exr(t.mask, field=f"targets[{i}].mask") > 0, axis=-1)
                if mask.shape != shape[:2]:
                    raise SpecError(f"mask is {mask.shape[1]}x{mask.shape[0]}, the sensor "
                                    f"{shape[1]}x{shape[0]}", file=t.mask,
                                    field=f"targets[{i}].mask")
                if not mask.any():
                    raise SpecError("mask keeps no pixel (none is above 0)", file=t.mask,
                                    field=f"targets[{i}].mask")
                masks.append(np.broadcast_to(mask[..., None], shape))
            else:
                masks.append(np.ones(shape, dtype=bool))
            if unclipped is not None:
                clipped = int((masks[-1][..., 0] & ~unclipped).sum())
                masks[-1] = masks[-1] & unclipped[..., None]
                self.photographs.append({"target": i, **photographs[i].to_json(clipped)})
        return images, np.stack(masks)

    def _synthetic(self) -> np.ndarray:
        """The targets rendered at the truth: with the fit's own samples, or, given
        `target_spp` or `target_seed`, with those, by the scene's own sampler."""
        r, render = self.renderer, self.spec.render
        self.assign(self.x_truth)
        if render.own_samples:
            return r.render_all()
        return r.render_all(spp=render.target_spp or r.spp,
                            seed=r.seed if render.target_seed is None else render.target_seed)

    def residual_numpy(self, x) -> np.ndarray:
        images = self.render(x)
        # Target by target: no float64 copy of every image at once.
        return np.concatenate([w * (image[mask].astype(np.float64) - target[mask])
                               for w, image, target, mask in
                               zip(self.sqrt_w, images, self.targets, self.masks,
                                   strict=True)])

    def loss(self, x) -> float:
        """Half the sum of squares of the residuals."""
        return 0.5 * self.squares(x)[0]

    def squares(self, x) -> tuple[float, float, int]:
        """`(|r|^2, |targets|^2, m)` over the masked pixels at `x`, target by target (no
        float64 copy of every residual at once)."""
        images = self.render(x)
        residuals = targets = 0.0
        count = 0
        for w, image, target, mask in zip(self.sqrt_w, images, self.targets, self.masks,
                                          strict=True):
            r = w * (image[mask].astype(np.float64) - target[mask])
            residuals += float(r @ r)
            kept = target[mask].astype(np.float64)
            targets += float(kept @ kept)
            count += r.size
        return residuals, targets, count

    @property
    def labels(self) -> list[str]:
        """A name per component of the packing: the parameter's, with `[r]`, `[g]`,
        `[b]` for RGB and `[x]`, `[y]`, `[z]` for a point."""
        labels = []
        for p, axes in zip(self.packing.parameters, self.axes, strict=True):
            labels += [p.name] if axes is None else [f"{p.name}[{c}]" for c in axes]
        return labels

    @property
    def axes(self) -> list[str | None]:
        """Per parameter of the packing, the names of its components (`rgb`, or `xyz`
        for a point), None for one value."""
        axes, i = [], 0
        for size in self.packing.sizes:
            axes.append(None if size == 1 else self.renderer.values.components[i].axes)
            i += size
        return axes

    def relative_errors(self, x) -> Mapping[str, float | None] | None:
        """Per parameter, `max |x - truth| / |truth|` over its components (a point's:
        `|x - truth| / |truth|`, the vectors' lengths); None if any truth is unknown."""
        return self.scalar_errors(x, self.x_truth)

    def scalar_errors(self, x, x_truth) -> dict[str, float] | None:
        """`relative_errors` of the packing's parameters, `x` and `x_truth` theirs."""
        if any(p.truth is None for p in self.packing.parameters):
            return None
        values, truths = self.packing.unflatten(x), self.packing.unflatten(x_truth)
        return {p.name: relative_error(values[p.name], truths[p.name], axes)
                for p, axes in zip(self.packing.parameters, self.axes, strict=True)}

    def plain_render_seconds(self, repeats: int = 3) -> float:
        """The time of one plain render of every target at the initial values (the
        unit of render equivalents); measured here, not counted as the fit's."""
        renders = self.renderer.renders
        self.render(self.x_init)  # compiled already by `_targets`
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            self.renderer.render_all()
            times.append(time.perf_counter() - t)
        self.renderer.renders = renders
        return min(times)

    def gauss_newton_step(self, x, g, gram) -> tuple[np.ndarray, np.ndarray]:
        """The Gauss-Newton step from `x` (`g = J^T r`, `gram = J^T J`) within the bounds,
        and which components it takes to a bound: the component whose step reaches its
        bound first stops there, the others take the step of the problem with that move
        fixed, and so on (the minimum on the bounds it meets)."""
        lo, hi = self.packing.bounds().T
        step, target = np.zeros(len(x)), np.zeros(len(x))
        pinned = np.zeros(len(x), dtype=bool)
        for _ in range(len(x) + 1):
            free = ~pinned
            step[pinned] = target[pinned] - x[pinned]
            rhs = g[free] + gram[np.ix_(free, pinned)] @ step[pinned]
            step[free] = -np.linalg.lstsq(gram[np.ix_(free, free)], rhs, rcond=None)[0]
            bound = np.where(step < 0, lo, hi)
            crossing = free & ((x + step < lo) | (x + step > hi))
            if not crossing.any():
                break
            # The share of its step at which each crossing component meets its bound.
            share = np.where(crossing, (bound - x) / np.where(crossing, step, 1.0), np.inf)
            first = int(np.argmin(share))
            target[first], pinned[first] = bound[first], True
        return step, pinned

    def gauss_newton_excess(self, x, g, gram) -> np.ndarray:
        """How far the Gauss-Newton step from `x` (`gauss_newton_step`) moves each
        value, in the solver's tolerances: `atol + rtol |u|` of the unconstrained value,
        or, for a component it takes to a bound (which a transform reaches only in the
        limit), `atol + rtol |x|`; and never less than `FLOAT32_STEPS` float32 steps of
        the value (what the renders resolve of a parameter). At most 1 at the minimum,
        to that tolerance."""
        solver = self.spec.solver
        step, pinned = self.gauss_newton_step(x, g, gram)
        lo, hi = self.packing.bounds().T
        resolved = FLOAT32_STEPS * np.spacing(np.abs(x).astype(np.float32)).astype(np.float64)
        u = self.packing.to_unconstrained(x)
        moved = self.packing.to_unconstrained(x + step)
        du = np.abs(self.packing.to_unconstrained(np.clip(x + resolved, lo, hi)) - u)
        excess = np.abs(moved - u) / np.maximum(solver.atol + solver.rtol * np.abs(u), du)
        bound = np.abs(step) / np.maximum(solver.atol + solver.rtol * np.abs(x), resolved)
        return np.where(pinned, bound, excess)

    @property
    def streamed(self) -> bool:
        """Whether the analysis renders each target's Jacobian when it uses it (`rows`):
        the renderer's images and Jacobian of every target would take more than a
        quarter of the fit's `memory_limit` (and its samples are fixed)."""
        size = 4 * int(np.prod(self.masks.shape)) * (self.renderer.size + 1)
        return size > self.memory_limit // 4 and not self.renderer.reseed

    @property
    def decorrelated(self) -> bool:
        """Whether the fit's answer is the root of `J_B^T r_A`, its Jacobian from
        another draw of its samples than its residuals (`lumo.fitting.run`): where its
        samples are fixed and some target does not share them (an image, another
        scene's render, a synthetic target of other spp or seed). With one draw for
        both, the loss's expectation holds the render's variance, which the
        parameters move (a path tracer's sharper lobe is noisier), and its minimum
        is pulled off the truth; a target that shares the samples has no such pull."""
        render = self.spec.render
        return render.decorrelate and not render.reseed and not (render.own_samples
                                          and all(t.synthetic for t in self.spec.targets))

    @property
    def jacobian_seed(self) -> int:
        """The seed of the decorrelated Jacobian's draw (`decorrelated`)."""
        return (self.renderer.seed + JACOBIAN_SEED) % 2**32

    @contextlib.contextmanager
    def _drawn(self, seed: int):
        """The renderer draws the samples of `seed` within (its last point's images
        and Jacobian forgotten on the way in and out; the traces are kept per seed)."""
        renderer, own = self.renderer, self.renderer.seed
        renderer.forget()
        renderer.seed = seed
        try:
            yield
        finally:
            renderer.forget()
            renderer.seed = own

    def rows(self, x) -> Rows:
        """The Jacobian of the residuals at `x` and the residuals, target by target
        (`Rows`: each target's in float64 only while it is used), clustered by pixel
        and, where no target is synthetic, by target; where the fit is `decorrelated`,
        the Jacobian of the other draw, with the residuals' own as the `sensitivity`.
        The renderer's images and Jacobian of every target are rendered once and kept,
        unless they would take more than a quarter of the fit's `memory_limit`: then
        each target's is rendered whenever its rows are used (`Renderer.jacobian_of`),
        at the cost of a render per target and use."""
        shape = self.masks.shape
        renderer = self.renderer
        if not self.streamed:
            images, jac = renderer.render_with_jacobian(x)
            other = None
            if self.decorrelated:
                with self._drawn(self.jacobian_seed):
                    other = renderer.render_with_jacobian(x)[1]

            def rendered(t):
                return images[t], jac[t], None if other is None else other[t]
        else:
            def rendered(t):
                image, jacobian = renderer.jacobian_of(t, x)
                if not self.decorrelated:
                    return image, jacobian, None
                with self._drawn(self.jacobian_seed):
                    return image, jacobian, renderer.jacobian_of(t, x)[1]

        own: dict[int, np.ndarray] = {}  # block -> the residuals' own draw's Jacobian

        def make(t):
            mask, w = self.masks[t], self.sqrt_w[t]
            image, jacobian, other = rendered(t)
            residuals = w * (image[mask].astype(np.float64) - self.targets[t][mask])
            if other is None:
                return w * jacobian[mask].astype(np.float64), residuals
            own.clear()
            own[t] = w * jacobian[mask].astype(np.float64)
            return w * other[mask].astype(np.float64), residuals

        def sensitivity(t):
            if t not in own:
                make(t)
            return own[t]

        # Pixels that share camera samples (a filter wider than a box splats each into
        # its neighbours) share their noise: the clusters are square tiles of the
        # filter's reach (`sample_reach`). Measured on a prb scene with Mitsuba's
        # default Gaussian filter, against targets with other samples: RMS z 2.0 by
        # pixel and 1.5 by tiles of twice the reach (8 fits each), 1.48 by tiles of the
        # reach (16 fits).
        reach = sample_reach(self.renderer.scenes[0])
        y, x_ = np.meshgrid(np.arange(shape[1]) // reach, np.arange(shape[2]) // reach,
                            indexing="ij")
        tiles = y * (shape[2] + 1) + x_

        def pixels(t):
            return np.broadcast_to(tiles[..., None], shape[1:])[self.masks[t]]

        clusters = {"pixels": pixels}
        if not any(t.synthetic for t in self.spec.targets):
            clusters = {"targets": lambda t: np.zeros(int(self.masks[t].sum()), np.intp),
                        **clusters}
        return Rows(len(self.targets), make, clusters,
                    sensitivity if self.decorrelated else None)

    def uncertainty(self, x):
        lo, hi = self.packing.bounds().T
        scales = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        # Residuals against photographs or another model's renders are misfit more than
        # noise, correlated within each image: the covariance is clustered by target
        # where there are enough; else, and for synthetic targets, by pixel (Monte
        # Carlo noise, heteroscedastic: `lumo.fitting.uncertainty`).
        result = covariance(self.rows(x), None, self.labels, scales=scales, values=x)
        render = self.spec.render
        if render.reseed or (all(t.synthetic for t in self.spec.targets)
                             and render.own_samples):
            # New samples at every evaluation: no fixed draw to measure; targets
            # rendered with the fit's own samples: its noise is theirs, and cancels.
            return result
        # The fit's own noise: its residuals' change to another draw of its samples.
        rows = self.rows(x)
        images = self.renderer.render(x)  # cached by the Jacobian's pass, unless streamed
        redrawn = self.redrawn(x)

        def difference(t):
            J, _ = rows.make(t)
            mask = self.masks[t]
            return J, self.sqrt_w[t] * (redrawn[t][mask] - images[t][mask]).astype(np.float64)

        return own_noise(result, Rows(rows.count, difference,
                                      {"pixels": rows.clusters["pixels"]},
                                      rows.sensitivity), scales)

    def redrawn(self, x) -> np.ndarray:
        """The images at `x` from another draw of the fit's samples (neither the
        residuals' nor the Jacobian's): their difference from `render(x)` is twice the
        variance of the fit's own Monte Carlo noise."""
        return self.renderer.render_redrawn(x, seed=_other_seed(self.renderer.seed))

    def parameters_json(self, x, analysis=None) -> dict:
        """`result.json`'s parameters at `x`: per name its value, init, truth, standard
        error (from `analysis`, where it has them) and key."""
        uncertainty = None if analysis is None else analysis.uncertainty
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
            if p.target is not None:
                out[p.name]["target"] = p.target
            if self.axes[len(out) - 1] == "xyz":
                out[p.name]["axes"] = "xyz"
        return out


def check_scalars(spec: FitSpec, parameters) -> tuple:
    """`parameters`, none of which may take an image for its init or truth, or a
    smoothness (only a bitmap's texels do).

    Raises:
        SpecError: naming the parameter's field.
    """
    for p in parameters:
        if p.smoothness:
            raise SpecError(f"'{p.key}' is one value, not a bitmap texture's texels: it "
                            f"takes no smoothness", file=spec.source,
                            field=f"{p.field}.smoothness")
        for label in ("init", "truth"):
            if isinstance(getattr(p, label), pathlib.Path):
                raise SpecError(f"'{p.key}' takes a number, not an image: it is not a "
                                f"bitmap texture's texels", file=spec.source,
                                field=f"{p.field}.{label}")
    return tuple(parameters)


def load_scenes(spec: FitSpec) -> list:
    """One scene per target, its `set` values applied."""
    return [load_scene(spec.scene, {**spec.scene_set, **t.set}) for t in spec.targets]


# The decorrelated Jacobian's seed, as an offset from the fit's (`Problem.jacobian_seed`).
JACOBIAN_SEED = 0x6A09E667


def _other_seed(seed: int) -> int:
    """A seed for another draw of a fit's samples, far from the fit's and its
    targets' (which count up from small numbers)."""
    return (seed + 0x9E3779B9) % 2**32


def check_domains(spec: FitSpec, params) -> None:
    """Refuse a fitted parameter whose bounds leave the domain its BSDF declares
    (`lumo.plugins.protocol.Domain`: a negative exponent, a roughness or `eta` of 0):
    every value a fit tries lies within the bounds, and so do its init and truth.

    Raises:
        SpecError: naming the file, the parameter's bounds and the domain.
    """
    for p in spec.parameters:
        lo, hi = p.bounds
        why = outside_domain(params, p.key, [lo, hi])
        if why is not None:
            raise SpecError(f"[{lo:g}, {hi:g}] leaves the domain of '{p.key}': {why}",
                            file=spec.source, field=f"{p.field}.bounds")
