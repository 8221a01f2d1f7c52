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
"""

from __future__ import annotations

import dataclasses
import os
import time
import weakref
from collections.abc import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.errors import SceneError
from lumo.plugins.protocol import TraceOnce, sampled_pixels, seeded
from lumo.plugins.scene import local_only
from lumo.render.analysis import (
    fitted_bsdf,
    fixed_tree,
    image_scale,
    moved_light,
    scaled_light,
    trace_once,
)
from lumo.render.arrays import frozen_call, isolated, new_scope, unrecordable
from lumo.render.film import (
    develop,
    develop_tangents,
    develop_with_tangents,
    let_go,
    splat,
    split_channels,
)
from lumo.render.scene import load_scene, set_resolution
from lumo.render.sums import ResidualSums
from lumo.render.values import Component, SceneValues

__all__ = ["Component", "Renderer", "Traces", "own_sampler", "render_drawn_by"]


class Traces:
    """The cached traces of a fit's scenes (`lumo.plugins.protocol.TraceOnce`), per
    scene, seed and spp, drawn by `sampler` (None: each scene's own); `seconds` is the
    time spent tracing.

    `budget`: the bytes the cached traces may hold (None: no bound). The traces of the
    scenes that fit in it are kept; any other is traced each time it is asked for and
    dropped after (the last one asked for is held until the next, so that a render
    that asks several times traces once).
    """

    def __init__(self, scenes: Sequence[mi.Scene], traceable: Sequence[bool],
                 sampler: mi.Sampler | None = None, trees: Sequence[bool] | None = None,
                 budget: int | None = None, scaled: Sequence[dict] | None = None,
                 moved: Sequence[tuple] | None = None):
        self.scenes = scenes
        self.traceable = traceable
        self.sampler = sampler
        # Per scene, whether its tree of mirror and refracted rays is traced once too,
        # and the fitted keys that scale a light, `{key: (index, name)}`
        # (`lumo.render.analysis.scaled_light`), which a trace holds at 1.
        self.trees = [False] * len(scenes) if trees is None else trees
        self.scaled = [{} for _ in scenes] if scaled is None else scaled
        # Per scene, the emitters a fitted key places (`moved_light`), lit anew at each
        # shading.
        self.moved = [() for _ in scenes] if moved is None else moved
        self.budget = budget
        self._cache: dict[tuple[int, int, int], object] = {}
        self._held = 0  # the bytes the cache holds
        self._last: tuple | None = None  # (key, trace) of the last trace not cached
        self._per_sample: float | None = None  # bytes per camera sample, once measured
        self.seconds = 0.0

    def cached(self, i: int, seed: int, spp: int) -> bool:
        """Whether scene `i`'s trace is kept (traced already, within the budget)."""
        return (i, seed, spp) in self._cache

    def get(self, i: int, seed: int, spp: int):
        """Scene `i`'s trace for `seed` and `spp`, traced now if not yet: with every
        other traceable scene not traced yet whose trace fits in the budget, evaluated
        together in one kernel."""
        key = (i, seed, spp)
        if key in self._cache:
            return self._cache[key]
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        start = time.perf_counter()
        pending = [i] + [j for j in range(len(self.scenes)) if j != i and self.traceable[j]
                         and (j, seed, spp) not in self._cache]
        if self.budget is not None:  # as many as fit, by the bytes a sample takes
            room, fits = self.budget - self._held, []
            for j in pending:
                size = self._samples(j, spp) * (self._per_sample or _TRACE_BYTES)
                if size <= room:
                    fits.append(j)
                    room -= size
            pending = fits if i in fits else [i]
        held = {j: _at_one(self.scenes[j], self.scaled[j]) for j in pending}
        try:
            scheduled = {j: self.scenes[j].integrator().schedule_trace(
                self.scenes[j], self.scenes[j].sensors()[0], seed, spp, self.sampler,
                tree=self.trees[j], scaled=tuple(self.scaled[j].values()),
                moved=self.moved[j]) for j in pending}
            self._last = None  # freed before the new ones are evaluated
            dr.eval()
        finally:
            for j, values in held.items():  # the lights' own values back
                _at_one(self.scenes[j], self.scaled[j], values)
        for j, traced in scheduled.items():
            traced = self.scenes[j].integrator().finish_trace(self.scenes[j], traced)
            size = trace_bytes(traced)
            self._per_sample = max(self._per_sample or 0.0,
                                   size / max(dr.width(traced.valid), 1))
            if self.budget is None or self._held + size <= self.budget:
                self._cache[j, seed, spp] = traced
                self._held += size
            elif j == i:
                self._last = (key, traced)
        self.seconds += time.perf_counter() - start
        return self._cache[key] if key in self._cache else self._last[1]

    def _samples(self, i: int, spp: int) -> int:
        """The camera samples of scene `i`'s trace at `spp` (its film and border)."""
        return sampled_pixels(self.scenes[i].sensors()[0].film()) * spp

    def forget(self, seed: int) -> None:
        """Forget the traces of `seed`."""
        for key in [k for k in self._cache if k[1] == seed]:
            self._held -= trace_bytes(self._cache.pop(key))
        if self._last is not None and self._last[0][1] == seed:
            self._last = None

    def clear(self) -> None:
        """Forget every trace: the next `get` traces again."""
        self._cache.clear()
        self._held, self._last = 0, None


def _at_one(scene: mi.Scene, scaled: dict, values: dict | None = None) -> dict:
    """Set the keys `scaled` (`Traces.scaled`) of `scene` to 1 (or to `values`), and
    return what they held."""
    if not scaled:
        return {}
    params = mi.traverse(scene)
    held = {key: type(params[key])(params[key]) for key in scaled}
    for key in scaled:
        params[key] = values[key] if values is not None else type(params[key])(1.0)
    params.update()
    return held


# The bytes a camera sample's trace is taken to hold until one is measured: above what
# lumo's BSDFs keep under a few lights (52 measured under one, 28 more per light).
_TRACE_BYTES = 256


def trace_bytes(traced) -> int:
    """The bytes of the arrays a trace holds (each array once; literals and arrays of
    one entry, which stand for every sample, count nothing)."""
    seen: set[int] = set()

    def size(value) -> int:
        if isinstance(value, list | tuple):
            return sum(size(v) for v in value)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return sum(size(getattr(value, f.name)) for f in dataclasses.fields(value))
        struct = getattr(type(value), "DRJIT_STRUCT", None)
        if struct is not None:
            return sum(size(getattr(value, name)) for name in struct)
        if not dr.is_array_v(value):
            return 0
        if dr.depth_v(value) > 1:
            return sum(size(value[k]) for k in range(len(value)))
        if value.index in seen or dr.width(value) <= 1 or value.state == dr.VarState.Literal:
            return 0
        seen.add(value.index)
        return dr.width(value) * dr.itemsize_v(value)

    return size(tuple(traced))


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
            _differentiable(scene, any_integrator=True, file=source)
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
            for params in self.params:
                set_resolution(params, resolution, source)
        sizes = {tuple(s.sensors()[0].film().size()) for s in self.scenes}
        if len(sizes) != 1:
            raise SceneError(f"the targets' scenes have different film sizes: {sorted(sizes)}",
                             file=source)
        self.traceable = [specialise and not self.reseed
                          and trace_once(s, self.scene_keys(i), p) is None
                          for i, (s, p) in enumerate(zip(self.scenes, self.params,
                                                         strict=True))]
        # The fitted values opaque from the start, as every pass leaves them: a literal
        # there at a frozen pass's first call and an array at the next would record it
        # again.
        self.values.assign([dr.opaque(mi.Float, v) for v in self.values.current()])
        self.freeze = bool(freeze)
        self._frozen: dict[tuple, object] = {}  # (scene, capacities) -> its Jacobian pass
        self._capacities: dict[int, tuple] = {}  # scene -> its tree's, `capacities`
        self._sums_allowed: dict[tuple, bool] = {}  # (seed, spp) -> `residual_sums` applies
        self._one_by_one: set[int] = set()  # scenes whose tangents take a pass each
        self._unfrozen: set[int] = set()  # scenes whose Jacobian pass cannot be recorded
        self.traces = Traces(self.scenes, self.traceable, self.sampler,
                             [t and fixed_tree(s, self.scene_keys(i), p) for i, (t, s, p) in
                              enumerate(zip(self.traceable, self.scenes, self.params,
                                            strict=True))],
                             budget=None if memory_limit is None else memory_limit // 2,
                             scaled=[{key: scaled_light(s, key) for key in self.scene_keys(i)
                                      if scaled_light(s, key) is not None}
                                     for i, s in enumerate(self.scenes)],
                             moved=[tuple(sorted({moved_light(s, key)
                                                  for key in self.scene_keys(i)} - {None}))
                                    for i, s in enumerate(self.scenes)])
        # Passes through the integrator, per target: a primal render, a reverse pass, or
        # a forward pass that gives the image and every tangent at once; shading cached
        # hits counts as one too.
        self.renders = 0
        self._cache_x: np.ndarray | None = None
        self._cache_images: np.ndarray | None = None
        self._cache_jacobian: np.ndarray | None = None

    # ------------------------------------------------------------------ the parameters
    @property
    def params(self) -> list[mi.SceneParameters]:
        """Each scene's `mi.traverse`."""
        return self.values.params

    @property
    def components(self) -> list[Component]:
        return self.values.components

    @property
    def size(self) -> int:
        """The length of the parameter vector."""
        return self.values.size

    def scene_keys(self, i: int) -> list[str]:
        """The fitted keys that apply to scene `i` (`SceneValues.scene_keys`)."""
        return self.values.scene_keys(i)


    def current_values(self) -> np.ndarray:
        """The parameter vector as the (first) scene holds it now."""
        return self.values.current()

    def assign(self, values, only: int | None = None) -> None:
        """Write Dr.Jit `mi.Float` values (one per component) into every scene (or
        into scene `only`)."""
        self.values.assign(values, only)

    def next_seed(self):
        """The seed of the next evaluation: fixed, or (reseed) a new opaque one."""
        if not self.reseed:
            return self.seed
        self._evaluations += 1
        return dr.opaque(mi.UInt32, self.seed + self._evaluations)

    # -------------------------------------------------------------------- the traces
    @property
    def trace_seconds(self) -> float:
        """The time spent tracing once."""
        return self.traces.seconds

    def kept(self, i: int) -> bool:
        """Whether the renderer keeps scene `i`'s trace for the current seed and spp
        (traced, within `memory_limit`; else it traces it again each time it is asked
        for)."""
        return self.traces.cached(i, self.seed, self.spp)

    def traced(self, i: int):
        """The cached trace of scene `i` for the current seed and spp (traced now if
        not yet)."""
        return self.traces.get(i, self.seed, self.spp)

    def capacities(self, i: int) -> tuple[int, ...] | None:
        """The rays per level that scene `i`'s frozen passes make room for in a tree of
        mirror and refracted rays traced anew (`lumo_whitted.shade_within`): the
        widths at the values of the first call, with a quarter more and 64 to spare;
        None without such a tree."""
        if self.traced(i).draws is None:
            return None
        if i not in self._capacities:
            scene = self.scenes[i]
            self._capacities[i] = _room(scene.integrator().tree_widths(scene,
                                                                      self.traced(i)))
        return self._capacities[i]

    def overflows(self, i: int, counts) -> bool:
        """Whether a pass of scene `i` had more rays in a level of its tree than
        `capacities(i)` (its `counts`, from `shade_within`): then it must `grow` and run
        again."""
        capacities, counts = self._capacities[i], [int(c) for c in np.asarray(counts)]
        past = counts[len(capacities)] if len(counts) > len(capacities) else 0
        return past > 0 or any(n > c for n, c in zip(counts, capacities, strict=False))

    def grow(self, i: int) -> None:
        """Make room in scene `i`'s capacities for its tree at the values it holds (the
        counts of a level below one that overflowed are short: the widths are traced)."""
        scene, capacities = self.scenes[i], self._capacities[i]
        widths = scene.integrator().tree_widths(scene, self.traced(i))
        room = _room(widths)
        grown = tuple(max(room[k] if k < len(room) else 0,
                          capacities[k] if k < len(capacities) else 0)
                      for k in range(max(len(room), len(capacities))))
        if grown == capacities:
            raise RuntimeError(f"lumo: the ray tree of target {i} outgrew its capacities "
                               f"{capacities}, and its traced widths {widths} do not")
        self._capacities[i] = grown

    def coverage(self, keys: Sequence[str] | None = None) -> np.ndarray | None:
        """Per target, the pixels `(targets, height, width, channels)` that some camera
        sample reaches through the first hit of a material that a fitted parameter
        (`keys`, default the renderer's) belongs to: the only pixels they move. None
        unless every scene is traced once and its pixels depend on their first hits
        alone (`lumo.plugins.scene.local_only`)."""
        if (not all(self.traceable) or not all(local_only(s) for s in self.scenes)
                or any(self.traces.scaled) or any(self.traces.moved)
                or any(image_scale(s, p, key) for s, p in zip(self.scenes, self.params,
                                                               strict=True)
                       for key in self.keys)):
            # A light's intensity or place moves every pixel it lights, the image's
            # scale every pixel.
            return None
        masks = []
        for i, (scene, params) in enumerate(zip(self.scenes, self.params, strict=True)):
            traced = self.traced(i)
            fitted = [fitted_bsdf(scene, params, key)
                      for key in (self.scene_keys(i) if keys is None else keys)]
            with dr.suspend_grad():
                hits = mi.Bool(False)
                for bsdf in fitted:
                    hits |= traced.valid & (traced.bsdf == dr.opaque(mi.BSDFPtr, bsdf))
                value = dr.select(hits, mi.Spectrum(1.0), mi.Spectrum(0.0))
                image = develop(scene, value, traced)
            masks.append(np.asarray(image) > 0)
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
        images = [self._image(i, seed, self.traced(i) if specialised and self.traceable[i]
                              else None, other) for i in range(len(self.scenes))]
        self.renders += len(self.scenes)
        return np.stack(images)

    def _image(self, i: int, seed, traced, spp: int | None) -> np.ndarray:
        """Scene `i`'s image: `traced` shaded; else in full, with the renderer's own
        samples (`spp` None) or with `spp` drawn by the scene's own sampler."""
        scene = self.scenes[i]
        if traced is not None:
            with dr.suspend_grad():
                image = develop(scene, scene.integrator().shade(scene, traced), traced)
        elif spp is None and self.sampler is not None:
            image = render_drawn_by(scene, seed, self.spp, self.sampler)
        else:
            image = mi.render(scene, spp=self.spp if spp is None else spp, seed=seed)
            let_go(scene.sensors()[0].film())  # the image keeps what it read
        return np.asarray(image, dtype=np.float32)

    def render(self, x) -> np.ndarray:
        """The images `(targets, height, width, channels)` at parameter values `x`."""
        new_scope()
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if self._cache_x is not None and np.array_equal(x, self._cache_x):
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
        images = [self._image(i, seed, self.traces.get(i, seed, self.spp)
                              if self.traceable[i] else None, None)
                  for i in range(len(self.scenes))]
        self.traces.forget(seed)
        self.renders += len(self.scenes)
        self.forget()
        return np.stack(images)

    def forget(self) -> None:
        """Drop the last point's images and Jacobian (and free them): the next call
        renders."""
        self._cache_x = self._cache_images = self._cache_jacobian = None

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
            return self._cache_images, self._cache_jacobian
        # The last point's arrays go before the new ones are made.
        self._cache_x = self._cache_images = self._cache_jacobian = None
        self.values.write_back()  # a frozen pass's scene is one of its inputs
        images = jacobians = None  # filled target by target: no list of them to stack
        seed = self.next_seed()
        for i in range(len(self.scenes)):
            image, jacobian = self._with_jacobian(i, x, seed)
            if images is None:
                count = len(self.scenes)
                images = np.empty((count,) + image.shape, np.float32)
                jacobians = np.empty((count,) + jacobian.shape, np.float32)
            images[i], jacobians[i] = image, jacobian
        self.renders += len(self.scenes)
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
            return self._cache_images[i], self._cache_jacobian[i]
        self.values.write_back()
        self.renders += 1
        return self._with_jacobian(i, x, self.seed)

    def _with_jacobian(self, i: int, x: np.ndarray, seed) -> tuple[np.ndarray, np.ndarray]:
        """Scene `i`'s image and Jacobian over every component (0 for the components of
        other scenes) at `x`, from one pass (`render_with_jacobian`)."""
        scene = self.scenes[i]
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        traced = self.traced(i) if self.traceable[i] else None
        frozen = (traced is not None and self.freeze and i not in self._unfrozen
                  and not isinstance(traced.shader, mi.BSDF))
        if traced is None and not isinstance(scene.integrator(), TraceOnce):
            developed = self._render_forward(i, x, seed)
        elif i in self._one_by_one:
            developed = self._tangents_one_by_one(i, x, seed, traced)
        else:
            try:
                if frozen:
                    while True:
                        developed, counts = frozen_call(
                            self._frozen_pass(i, self.capacities(i)), values,
                            traced.packed(), scene, keep=self.values.replaced(i))
                        if counts is None or not self.overflows(i, counts):
                            break
                        self.values.assign(values, only=i)
                        self.grow(i)
                else:
                    developed = self._fused(i, values, seed, traced)
            except RuntimeError as exc:
                if frozen and unrecordable(exc):
                    # A BSDF that reads a fitted value on the host when it changes
                    # (roughplastic's `alpha`, for its transmittance table): the pass
                    # runs as it is, traced at every call.
                    self._unfrozen.add(i)
                    self.values.assign(values, only=i)
                    return self._with_jacobian(i, x, seed)
                if not isolated(exc):
                    raise
                # A pass whose BSDF calls are isolated from edges to what the scene
                # derives from a fitted value when it is updated (roughplastic's
                # sampling weight from its diffuse reflectance; a textured BSDF
                # called through a pointer): a pass per component instead.
                self._one_by_one.add(i)
                developed = self._tangents_one_by_one(i, x, seed, traced)
        # The scene keeps plain values (a frozen pass left those of its recording), and
        # its film no image (a frozen pass keeps it, `let_go`).
        self.values.assign(values, only=i)
        let_go(scene.sensors()[0].film())
        image, own = split_channels(developed, len(self.values.local[i]))
        del developed
        jacobian = np.zeros(image.shape + (self.size,), np.float32)
        jacobian[..., self.values.local[i]] = own
        return image, jacobian

    def _fused(self, i: int, values, seed, traced):
        """Scene `i`'s image and every tangent from one pass with every component
        attached (`develop_with_tangents`): the trace shaded, or rendered in full."""
        scene = self.scenes[i]
        leaves = self.values.attach(values, i)
        if traced is not None:
            return _shade_forward(scene, traced, leaves)[0]
        return _forward_pass(scene, leaves, seed, self.spp, self.sampler)

    def _tangents_one_by_one(self, i: int, x: np.ndarray, seed, traced):
        """Scene `i`'s image and tangents from one pass per component, each with its
        tangent carried into the scene before the pass (`SceneValues.assign_tangent`):
        the trace shaded, or the camera samples of `seed` rendered."""
        scene, integrator = self.scenes[i], self.scenes[i].integrator()
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        sensor = scene.sensors()[0]
        if traced is None:
            with dr.suspend_grad():
                sampler, spp = seeded(sensor, seed, self.spp, self.sampler)
                ray, weight, pos = integrator.sample_rays(scene, sensor, sampler)
            valid, wavelengths = None, ray.wavelengths
        else:
            weight, pos, wavelengths, spp = traced.weight, traced.pos, traced.wavelengths, \
                traced.spp
        grads = []
        for k in self.values.local[i]:
            self.values.assign_tangent(values, i, k)
            with dr.resume_grad():
                if traced is not None:
                    L, valid = integrator.shade(scene, traced), traced.valid
                else:
                    L, valid, _, _ = integrator.sample(
                        mode=dr.ADMode.Forward, scene=scene, sampler=sampler.clone(),
                        ray=ray, active=mi.Bool(True))
                dr.forward_to(L)
                grads.append(dr.grad(L))
                L = dr.detach(L)
        self.values.assign(values, only=i)
        self.renders += len(self.values.local[i]) - 1
        with dr.suspend_grad():
            return develop_tangents(sensor.film(), L, grads, valid, weight, pos,
                                    wavelengths, spp)

    def _render_forward(self, i: int, x: np.ndarray, seed) -> np.ndarray:
        """Scene `i`'s image and tangents, laid out as `develop_with_tangents` lays
        them, through its integrator's own `render_forward` (Mitsuba's integrators:
        `prb`'s replay of the paths, naive forward AD through `path` and `direct`): a
        primal render, then one forward render per component, whose key's value
        carries the tangent of that component alone."""
        scene, integrator = self.scenes[i], self.scenes[i].integrator()
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        self.values.assign(values, only=i)
        with dr.suspend_grad():
            channels = [np.asarray(mi.render(scene, spp=self.spp, seed=seed))]
        for k in self.values.local[i]:
            self.values.assign_tangent(values, i, k)
            channels.append(np.asarray(integrator.render_forward(
                scene, params=self.params[i], seed=seed, spp=self.spp)))
        self.values.assign(values, only=i)
        self.renders += len(self.values.local[i])
        return np.concatenate(channels, axis=-1)

    def _frozen_pass(self, i: int, capacities):
        """Scene `i`'s Jacobian pass from its cached trace, frozen: `(values, traced
        fields, scene) -> (developed, counts)` (`develop_with_tangents`; `counts` those
        of a tree traced anew in buffers of `capacities`, `shade_within`). The scene is
        an input, so that the BSDFs' other parameters are read, not baked in; the
        leaves are made inside, so that the fitted ones are derived from the values."""
        if (i, capacities) not in self._frozen:
            # Held weakly: a cycle renderer -> frozen function -> renderer would keep the
            # scenes alive past the fit, and a BSDF call traces every live BSDF.
            values, traced = weakref.ref(self.values), type(self.traced(i))

            def jacobian(x, fields, scene):
                leaves = values().attach(x, i)
                return _shade_forward(scene, traced.unpacked(fields), leaves, capacities)

            self._frozen[i, capacities] = dr.freeze(jacobian)
        return self._frozen[i, capacities]

    def residual_sums(self, targets: np.ndarray, scale):
        """A fit's sums over its residual `r = scale (image - targets)` (`scale[i]`
        target `i`'s weights) and their Jacobian, computed in Dr.Jit
        (`lumo.render.sums.ResidualSums`); None unless every scene allows it."""
        key = (self.seed, self.spp)  # what the traces are of
        if key not in self._sums_allowed:
            self._sums_allowed[key] = all(ResidualSums.allowed(self, i)
                                          for i in range(len(self.scenes)))
        if targets.shape[-1] != 3 or not self._sums_allowed[key]:
            return None
        return ResidualSums(self, targets, scale)


def _shade_forward(scene: mi.Scene, traced, leaves, capacities=None):
    """`(developed, counts)`: `develop_with_tangents` from the cached trace, the BSDFs
    alone attached, and the counts of a tree traced anew in buffers of `capacities`
    (`lumo_whitted.shade_within`; None without)."""
    with dr.resume_grad():
        L, counts = scene.integrator().shade_within(scene, traced, capacities)
        return develop_with_tangents(scene.sensors()[0].film(), L, leaves, traced.valid,
                                     traced.weight, traced.pos, traced.wavelengths,
                                     traced.spp), counts


def _room(widths) -> tuple[int, ...]:
    """Capacities for a tree's levels of `widths` rays (`Renderer.capacities`)."""
    return tuple(int(w) + int(w) // 4 + 64 for w in widths)


def _differentiable(scene: mi.Scene, *, any_integrator: bool = False, file=None):
    """The scene's integrator, which must be one of Mitsuba's `ADIntegrator`s, or any
    `SamplingIntegrator` (whose `render_forward` is naive forward AD) where
    `any_integrator`."""
    from mitsuba.python.ad.integrators.common import ADIntegrator

    integrator = scene.integrator()
    kinds = mi.SamplingIntegrator if any_integrator else ADIntegrator
    if not isinstance(integrator, kinds):
        raise SceneError(f"lumo fits need a differentiable integrator (lumo_whitted, prb, "
                         f"prb_projective, direct_projective, direct, path); the scene has "
                         f"{integrator.class_name()}", file=file)
    return integrator


def own_sampler(scenes: Sequence[mi.Scene], name: str | None, spp: int) -> mi.Sampler | None:
    """The sampler that draws a renderer's own samples in `scenes`: Mitsuba's sampler
    plugin `name` with `spp` samples per pixel (which it may round), where every scene's
    integrator is lumo's (`TraceOnce`; Mitsuba's draw from the sensor's sampler), else
    None: each scene's own.

    Raises:
        ValueError: Mitsuba has no such sampler.
    """
    if name is None or not all(isinstance(s.integrator(), TraceOnce) for s in scenes):
        return None
    try:
        return mi.load_dict({"type": name, "sample_count": spp})
    except RuntimeError as exc:
        raise ValueError(f"Mitsuba has no sampler {name!r}") from exc


def render_drawn_by(scene: mi.Scene, seed, spp: int, sampler: mi.Sampler) -> mi.TensorXf:
    """A full render of `scene` whose camera samples `sampler` draws: the steps of
    Mitsuba's `ADIntegrator.render`, with the sampler given."""
    integrator = _differentiable(scene)
    sensor = scene.sensors()[0]
    with dr.suspend_grad():
        sampler, spp = seeded(sensor, seed, spp, sampler)
        ray, weight, pos = integrator.sample_rays(scene, sensor, sampler)
        L, valid, _, _ = integrator.sample(mode=dr.ADMode.Primal, scene=scene,
                                           sampler=sampler, ray=ray, δL=None, state_in=None,
                                           active=mi.Bool(True))
        film = sensor.film()
        film.prepare([])
        return splat(film, L, valid, [], weight, pos, ray.wavelengths, spp)


def _forward_pass(scene: mi.Scene, leaves, seed: int, spp: int,
                  sampler: mi.Sampler | None = None):
    """`develop_with_tangents` of a full render of `scene`, whose camera samples
    `sampler` draws (None: the sensor's).

    The steps of Mitsuba's `ADIntegrator.render_forward`, once for all leaves: the
    rays are generated without gradients, the integrator's `sample` runs with the
    leaves attached, one forward traversal per leaf (keeping the graph's edges) gives
    the samples' `d L / d leaf`, and one splat develops the radiance and the tangents.
    """
    integrator = _differentiable(scene)
    sensor = scene.sensors()[0]
    with dr.suspend_grad():
        sampler, spp = seeded(sensor, seed, spp, sampler)
        ray, weight, pos = integrator.sample_rays(scene, sensor, sampler)
    with dr.resume_grad():
        L, valid, _, _ = integrator.sample(mode=dr.ADMode.Forward, scene=scene,
                                           sampler=sampler, ray=ray, active=mi.Bool(True))
        return develop_with_tangents(sensor.film(), L, leaves, valid, weight, pos,
                                     ray.wavelengths, spp)
