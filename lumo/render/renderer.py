"""Images and their Jacobians from Dr.Jit, for a set of fitted scene parameters.

A `Renderer` holds one or more scenes (one per target: the same scene under other
lights or views) and a list of `mi.traverse` keys. It maps a flat vector `x` of
*physical* parameter values (a Color3f key takes three entries) to the stacked images
`(targets, height, width, channels)`, and in forward mode to their Jacobian
`(targets, height, width, channels, len(x))`: one pass per target that traces the
radiance once and runs forward mode once per entry of `x` over the kept graph.

Parameter values reach the kernels as opaque variables (`dr.opaque`), never as
literals, so a new `x` reuses the kernels compiled for the first one: a fit compiles
on its first step only (tested with Dr.Jit's kernel history).

Trace once (`specialise`, the default): where the scene's integrator splits tracing from
shading (`lumo_whitted`) and every fitted key is a BSDF's, a light's intensity (which a
trace holds at 1 and shading scales by), a light's place (a point light's position, a
directional light's direction: shading lights the cached hits anew, its shadow rays
traced again) or the integrator's exposure, white balance or ambient term, the camera
samples, their first hits, the light directions and the shadow rays' blockers are traced
once per seed, and every later render or Jacobian evaluates the BSDFs there: the same
images, from the same sampler draws. The tree of mirror and refracted rays is traced
with them where no fitted key bends a ray (`lumo.render.analysis.fixed_tree`), else anew
at every render (`eta` moves it). `coverage()` gives the pixels a fitted material
reaches where pixels depend on their first hits alone; the others are constant in every
parameter. The pass that shades the trace and gives the Jacobian is frozen (`dr.freeze`,
`freeze`) where it calls the BSDFs through pointers (a tree traced anew laid out in
buffers of fixed sizes, `capacities`): recorded on its first calls, then replayed
without tracing its Python or traversing its derivative graph. A fit's sums
(`lumo.render.sums.ResidualSums`) are frozen wherever they apply.

A `Renderer` is composed of parts with one job each: the traces and their memory
(`lumo.render.traces.Traces`: the cache within its budget, the room for a tree traced
anew), the Jacobian passes and their freezing (`lumo.render.jacobians.JacobianPasses`),
the passes through the integrator (`lumo.render.passes`) and the fitted values in the
scenes (`lumo.render.values.SceneValues`); a fit's sums see the first two and the
count of passes alone (`lumo.render.sums.SumsView`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.errors import SceneError
from lumo.plugins.scene import local_only
from lumo.render.analysis import fitted_bsdf, image_scale, trace_once
from lumo.render.arrays import new_scope
from lumo.render.film import develop
from lumo.render.jacobians import JacobianPasses
from lumo.render.passes import Passes, differentiable, image, own_sampler
from lumo.render.scene import load_scene, set_resolution
from lumo.render.sums import ResidualSums, SumsView
from lumo.render.traces import Traces
from lumo.render.values import SceneValues

__all__ = ["Renderer"]


class Renderer:
    """Render scenes at given values of their fitted parameters, with Jacobians.

    Arguments:
        scenes: the scenes (`mi.Scene`, or paths of scene files, loaded with
            `lumo.load_scene`), all with the same film size.
        keys: `mi.traverse` keys of Float, Color3f or Point3f parameters, or a
            directional light's `theta` and `phi`, a spot light's `position`
            (`lumo.render.values.TRANSFORMED`).
        scopes: per key, the index of the one scene it applies to (a target's own
            light), or None for every scene (the default for all keys).
        spp: samples per pixel; seed: the sampler's seed (the same every render, so
            that successive renders differ only through the parameters).
        sampler: the Mitsuba sampler plugin that draws the renderer's own samples
            (`multijitter`, `ldsampler`, ...; see `lumo.fitting.spec.RenderSpec`), in
            place of the one each scene declares, where every scene's integrator is
            lumo's (`TraceOnce`; Mitsuba's own draw from the sensor's sampler); None:
            the scenes' own. A render with other samples (`render_all(spp=, seed=)`)
            takes the scene's own. `sampler_name` is the one that draws them.
        reseed: draw new samples for every new parameter vector instead (the seed
            goes up by one each time, as an opaque value, so nothing recompiles).
        memory_limit: bytes (None: no bound); the traces kept take half of it at most
            (`Traces`), the rest is for the pass that shades one and for a trace made
            again each time it is needed.
        specialise: trace what no fitted parameter moves once and reuse it (see the
            module's docstring; a scene that does not allow it is rendered in full).
        freeze: record a traced-once scene's Jacobian pass (`dr.freeze`) and replay
            its kernels at every later parameter vector, without tracing its Python or
            traversing its derivative graph again (where its BSDFs are called through
            pointers; a tree traced anew, which changes size with `eta`, in buffers
            of `capacities`), and a fit's sums (`ResidualSums`).

    Its parts, for what they offer beyond the renderer's methods: `values` (the fitted
    values in the scenes: `values.current()`, `values.params`, `values.components`),
    `traces` (the cached traces: `traces.of(i)`, `traces.seconds`) and `jacobians`
    (the Jacobian passes: `jacobians.frozen`). `renders` counts the passes through the
    integrator, per target.
    """

    def __init__(self, scenes: Sequence[mi.Scene] | mi.Scene, keys: Sequence[str], *,
                 spp: int = 4, seed: int = 0, resolution: tuple[int, int] | None = None,
                 reseed: bool = False, specialise: bool = True, freeze: bool = True,
                 sampler: str | None = None, source=None, memory_limit: int | None = None,
                 scopes: Sequence[int | None] | None = None):
        scenes = [scenes] if isinstance(scenes, mi.Scene | str | os.PathLike) else scenes
        self.scenes = [load_scene(s) if isinstance(s, str | os.PathLike) else s
                       for s in scenes]
        if not self.scenes:
            raise ValueError("Renderer needs at least one scene")
        for s in self.scenes:
            if not isinstance(s, mi.Scene):
                raise TypeError(f"Renderer takes mi.Scene objects or scene file paths, "
                                f"got {type(s).__name__}")
        for scene in self.scenes:
            differentiable(scene, any_integrator=True, file=source)
        self.keys = list(keys)
        self.spp = int(spp)
        self.seed = int(seed)
        self.reseed = bool(reseed)
        self.sampler = own_sampler(self.scenes, sampler, self.spp)
        if self.sampler is not None:
            # A sampler that takes squares (ldsampler, stratified) draws more samples.
            self.spp = self.sampler.sample_count()
        self.sampler_name = sampler if self.sampler is not None else None
        self._evaluations = 0
        self.values = SceneValues(self.scenes, self.keys, source, scopes)
        if resolution is not None:
            for params in self.values.params:
                set_resolution(params, resolution, source)
        sizes = {tuple(s.sensors()[0].film().size()) for s in self.scenes}
        if len(sizes) != 1:
            raise SceneError(f"the targets' scenes have different film sizes: {sorted(sizes)}",
                             file=source)
        self.traceable = [specialise and not self.reseed
                          and trace_once(s, self.values.scene_keys(i), p) is None
                          for i, (s, p) in enumerate(zip(self.scenes, self.values.params,
                                                         strict=True))]
        # The fitted values opaque from the start, as every pass leaves them: a literal
        # there at a frozen pass's first call and an array at the next would record it
        # again.
        self.values.assign([dr.opaque(mi.Float, v) for v in self.values.current()])
        self.passes = Passes()
        self.traces = Traces.fitted(self.scenes, self.values, self.traceable, self.seed,
                                    self.spp, self.sampler,
                                    None if memory_limit is None else memory_limit // 2)
        self.jacobians = JacobianPasses(self.traces, self.values, self.passes, spp=self.spp,
                                        sampler=self.sampler, freeze=bool(freeze))
        # What a fit's sums use of the renderer (`residual_sums`), made once: its passes
        # hold it weakly.
        self._sums_view = SumsView(self.traces, self.values, self.passes)
        self._sums_allowed: dict[tuple, bool] = {}  # (seed, spp) -> `residual_sums` applies
        self._cache_x: np.ndarray | None = None
        self._cache_images: np.ndarray | None = None
        self._cache_jacobian: np.ndarray | None = None

    @property
    def size(self) -> int:
        """The length of the parameter vector."""
        return self.values.size

    @property
    def renders(self) -> int:
        """The passes through the integrator, per target, since the count was last set:
        a primal render, a reverse pass, or a forward pass that gives the image and every
        tangent at once; shading cached hits counts as one too."""
        return self.passes.count

    @renders.setter
    def renders(self, count: int) -> None:
        self.passes.count = count

    def next_seed(self):
        """The seed of the next evaluation: fixed, or (reseed) a new opaque one."""
        if not self.reseed:
            return self.seed
        self._evaluations += 1
        return dr.opaque(mi.UInt32, self.seed + self._evaluations)

    def coverage(self, keys: Sequence[str] | None = None) -> np.ndarray | None:
        """Per target, the pixels `(targets, height, width, channels)` that some camera
        sample reaches through the first hit of a material that a fitted parameter
        (`keys`, default the renderer's) belongs to: the only pixels they move. None
        unless every scene is traced once and its pixels depend on their first hits
        alone (`lumo.plugins.scene.local_only`)."""
        if (not all(self.traceable) or not all(local_only(s) for s in self.scenes)
                or any(self.traces.scaled) or any(self.traces.moved)
                or any(image_scale(s, p, key) for s, p in zip(self.scenes, self.values.params,
                                                               strict=True)
                       for key in self.keys)):
            # A light's intensity or place moves every pixel it lights, the image's
            # scale every pixel.
            return None
        masks = []
        for i, (scene, params) in enumerate(zip(self.scenes, self.values.params, strict=True)):
            traced = self.traces.of(i)
            fitted = [fitted_bsdf(scene, params, key)
                      for key in (self.values.scene_keys(i) if keys is None else keys)]
            with dr.suspend_grad():
                hits = mi.Bool(False)
                for bsdf in fitted:
                    hits |= traced.valid & (traced.bsdf == dr.opaque(mi.BSDFPtr, bsdf))
                value = dr.select(hits, mi.Spectrum(1.0), mi.Spectrum(0.0))
                developed = develop(scene, value, traced)
            masks.append(np.asarray(developed) > 0)
        return np.stack(masks)

    # --------------------------------------------------------------------- rendering
    def render_all(self, *, specialised: bool = False, spp: int | None = None,
                   seed: int | None = None) -> np.ndarray:
        """Every target's image at the values assigned: in full, or, `specialised`, by
        shading the cached trace where there is one, with the renderer's own samples.
        `spp` or `seed` render in full with those samples instead, drawn by the scene's
        own sampler (`mi.render`): the scene as it declares itself."""
        self.values.write_back()
        other = None if spp is None and seed is None else spp or self.spp
        seed = self.next_seed() if seed is None else seed
        images = [image(scene, seed, self.spp if other is None else other,
                        self.traces.of(i) if specialised and self.traceable[i] else None,
                        self.sampler if other is None else None)
                  for i, scene in enumerate(self.scenes)]
        self.renders += len(self.scenes)
        return np.stack(images)

    def render(self, x) -> np.ndarray:
        """The images `(targets, height, width, channels)` at parameter values `x`."""
        new_scope()
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if self._cache_x is not None and np.array_equal(x, self._cache_x):
            assert self._cache_images is not None  # cached with `_cache_x`
            return self._cache_images
        self.values.assign_vector(x)
        images = self.render_all(specialised=True)
        self._cache_x, self._cache_images, self._cache_jacobian = x.copy(), images, None
        return images

    def render_redrawn(self, x, seed: int) -> np.ndarray:
        """The images at `x` from another draw of the renderer's own samples: its
        sampler and spp, with `seed` (the trace of that seed is traced, used and
        forgotten). Its difference from `render(x)` is twice the variance of the
        renderer's own Monte Carlo noise."""
        new_scope()
        self.values.assign_vector(np.asarray(x, dtype=np.float64).reshape(-1))
        self.values.write_back()
        images = [image(scene, seed, self.spp, self.traces.get(i, seed, self.spp)
                        if self.traceable[i] else None, self.sampler)
                  for i, scene in enumerate(self.scenes)]
        self.traces.forget(seed)
        self.renders += len(self.scenes)
        self.forget()
        return np.stack(images)

    def forget(self) -> None:
        """Drop the last point's images and Jacobian (and free them): the next call
        renders."""
        self._cache_x = self._cache_images = self._cache_jacobian = None

    # ------------------------------------------------------------------ Jacobians
    def render_with_jacobian(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The images and their Jacobian `(targets, height, width, channels, len(x))`.

        One pass through the integrator per target gives the image and every tangent:
        the radiance is traced once with all parameters attached, forward mode runs
        once per parameter over the kept graph (edges are not cleared), the radiance
        and its tangents are splatted together as the channels of one film, and one
        `dr.eval` launches the lot. A traced-once scene whose shading calls its BSDFs
        through pointers has its pass frozen (`freeze`): from the second step on, its
        recorded kernels are replayed. Where one BSDF is called directly, tracing the
        pass costs less than traversing a frozen pass's inputs (the scene and the
        trace) at every call, and it is traced.
        """
        new_scope()
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if (self._cache_x is not None and np.array_equal(x, self._cache_x)
                and self._cache_jacobian is not None):
            assert self._cache_images is not None  # cached with `_cache_x`
            return self._cache_images, self._cache_jacobian
        # The last point's arrays go before the new ones are made.
        self._cache_x = self._cache_images = self._cache_jacobian = None
        self.values.write_back()  # a frozen pass's scene is one of its inputs
        # Filled target by target: no list of them to stack.
        images: np.ndarray | None = None
        jacobians: np.ndarray | None = None
        seed = self.next_seed()
        for i in range(len(self.scenes)):
            image, jacobian = self.jacobians.of(i, x, seed)
            if images is None or jacobians is None:
                count = len(self.scenes)
                images = np.empty((count,) + image.shape, np.float32)
                jacobians = np.empty((count,) + jacobian.shape, np.float32)
            images[i], jacobians[i] = image, jacobian
        self.renders += len(self.scenes)
        assert images is not None and jacobians is not None  # a renderer has a scene
        self._cache_x = x.copy()
        self._cache_images = images
        self._cache_jacobian = jacobians
        return self._cache_images, self._cache_jacobian

    def jacobian_of(self, i: int, x) -> tuple[np.ndarray, np.ndarray]:
        """Target `i`'s image `(height, width, channels)` and Jacobian `(..., len(x))`
        at `x`, as `render_with_jacobian` gives them, without rendering or keeping the
        other targets' (not with `reseed`, whose samples change at every call)."""
        if self.reseed:
            raise ValueError("Renderer.jacobian_of: new samples at every call (reseed)")
        new_scope()
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if (self._cache_x is not None and np.array_equal(x, self._cache_x)
                and self._cache_jacobian is not None):
            assert self._cache_images is not None  # cached with `_cache_x`
            return self._cache_images[i], self._cache_jacobian[i]
        self.values.write_back()
        self.renders += 1
        return self.jacobians.of(i, x, self.seed)

    def residual_sums(self, targets: np.ndarray, scale):
        """A fit's sums over its residual `r = scale (image - targets)` (`scale[i]`
        target `i`'s weights) and their Jacobian, computed in Dr.Jit
        (`lumo.render.sums.ResidualSums`); None unless every scene allows it."""
        key = (self.seed, self.spp)  # what the traces are of
        if key not in self._sums_allowed:
            # Frozen, as its passes are: none where the renderer traces every pass.
            self._sums_allowed[key] = self.jacobians.freeze and all(
                ResidualSums.allowed(self._sums_view, i) for i in range(len(self.scenes)))
        if targets.shape[-1] != 3 or not self._sums_allowed[key]:
            return None
        return ResidualSums(self._sums_view, targets, scale)

