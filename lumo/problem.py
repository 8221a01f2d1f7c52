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

Trace once (`specialise`, the default): where the scene's integrator splits tracing
from shading (`lumo_whitted`) and every fitted key is a BSDF's, the camera samples,
their first hits, the light directions and the shadow rays' blockers are traced once
per seed, and every later render or Jacobian evaluates the BSDFs there (and traces
anew only the mirror and refracted rays, which `eta` moves): the same images, from
the same sampler draws. `coverage()` gives the pixels a fitted material reaches where
pixels depend on their first hits alone; the others are constant in every parameter.
Without mirror or refracted rays, the pass that shades the trace and gives the
Jacobian is frozen (`dr.freeze`, `freeze`) where it calls the BSDFs through pointers:
recorded on its first calls, then replayed without tracing its Python or traversing
its derivative graph. A fit's sums (`ResidualSums`) are frozen wherever they apply.
"""

from __future__ import annotations

import dataclasses
import gc
import time
import weakref
from collections.abc import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.errors import SceneError
from lumo.scene import check_key


@dataclasses.dataclass(frozen=True)
class Component:
    """One entry of the parameter vector: a scene key and, for colours, a channel."""

    key: str
    channel: int | None  # None for a Float parameter, 0..2 for a Color3f one

    @property
    def label(self) -> str:
        return self.key if self.channel is None else f"{self.key}[{'rgb'[self.channel]}]"


class Renderer:
    """Render scenes at given values of their fitted parameters, with Jacobians.

    Arguments:
        scenes: the scenes (`mi.Scene`), all with the same film size.
        keys: `mi.traverse` keys of Float or Color3f parameters, present in every scene.
        spp: samples per pixel; seed: the sampler's seed (the same every render, so
            that successive renders differ only through the parameters).
        reseed: draw new samples for every new parameter vector instead (the seed
            goes up by one each time, as an opaque value, so nothing recompiles).
        specialise: trace what no fitted parameter moves once and reuse it (see the
            module's docstring; a scene that does not allow it is rendered in full).
        freeze: record a traced-once scene's Jacobian pass (`dr.freeze`) and replay
            its kernels at every later parameter vector, without tracing its Python or
            traversing its derivative graph again (where its BSDFs are called through
            pointers; not for a scene with mirror or refracted rays, whose ray tree
            changes size with `eta`), and a fit's sums (`ResidualSums`).
    """

    def __init__(self, scenes: Sequence[mi.Scene] | mi.Scene, keys: Sequence[str], *,
                 spp: int = 4, seed: int = 0, resolution: tuple[int, int] | None = None,
                 reseed: bool = False, specialise: bool = True, freeze: bool = True,
                 source=None):
        self.scenes = [scenes] if isinstance(scenes, mi.Scene) else list(scenes)
        if not self.scenes:
            raise ValueError("Renderer needs at least one scene")
        self.keys = list(keys)
        self.spp = int(spp)
        self.seed = int(seed)
        self.reseed = bool(reseed)
        self._evaluations = 0
        self.params = [mi.traverse(s) for s in self.scenes]
        self.components: list[Component] = []
        for key in self.keys:
            for params in self.params:
                check_key(params, key, file=source)
            value = self.params[0][key]
            if isinstance(value, mi.Color3f):
                self.components += [Component(key, c) for c in range(3)]
            elif isinstance(value, mi.Float) and dr.width(value) == 1:
                self.components.append(Component(key, None))
            else:
                raise SceneError(
                    f"parameter '{key}' is a {type(value).__name__} of width "
                    f"{dr.width(value)}; lumo fits Float and Color3f values", file=source)
        if resolution is not None:
            for params in self.params:
                set_resolution(params, resolution, source)
        sizes = {tuple(s.sensors()[0].film().size()) for s in self.scenes}
        if len(sizes) != 1:
            raise SceneError(f"the targets' scenes have different film sizes: {sorted(sizes)}",
                             file=source)
        self.traceable = [specialise and not self.reseed and self._traceable(s, p)
                          for s, p in zip(self.scenes, self.params, strict=True)]
        # The fitted keys alone, for `assign`: an update schedules every key it holds.
        self._fitted = []
        for params in self.params:
            fitted = params.copy()
            fitted.keep(self.keys)
            self._fitted.append(fitted)
        # Scenes whose fitted values a frozen pass left as its recording's leaves, and
        # the values of its last call, written back before the scenes are next read.
        self._unsettled: dict[int, list] = {}
        # The fitted values opaque from the start, as every pass leaves them: a literal
        # there at a frozen pass's first call and an array at the next would record it
        # again.
        self.assign([dr.opaque(mi.Float, v) for v in self.current_values()])
        self.freeze = bool(freeze)
        self._frozen: dict[int, object] = {}  # scene -> its frozen Jacobian pass
        self._traced: dict[tuple[int, int, int], object] = {}  # (scene, seed, spp) ->
        self.trace_seconds = 0.0  # spent tracing once
        # Passes through the integrator, per target: a primal render, a reverse pass, or
        # a forward pass that gives the image and every tangent at once; shading cached
        # hits counts as one too.
        self.renders = 0
        self._cache_x: np.ndarray | None = None
        self._cache_images: np.ndarray | None = None
        self._cache_jacobian: np.ndarray | None = None

    def _traceable(self, scene: mi.Scene, params: mi.SceneParameters) -> bool:
        """Whether the scene's integrator can trace once for this fit
        (`lumo.analysis.trace_once`)."""
        from lumo.analysis import trace_once

        return trace_once(scene, self.keys, params) is None

    def traced(self, i: int):
        """The cached trace of scene `i` for the current seed and spp (traced now if
        not yet)."""
        key = (i, self.seed, self.spp)
        if key not in self._traced:
            # Every traceable scene at once: their traces are evaluated together, in one
            # kernel.
            start = time.perf_counter()
            pending = {}
            for j, scene in enumerate(self.scenes):
                if (self.traceable[j] or j == i) and (j, self.seed, self.spp) not in self._traced:
                    pending[j] = scene.integrator().schedule_trace(
                        scene, scene.sensors()[0], self.seed, self.spp)
            dr.eval()
            for j, traced in pending.items():
                self._traced[j, self.seed, self.spp] = self.scenes[j].integrator().settle(
                    self.scenes[j], traced)
            self.trace_seconds += time.perf_counter() - start
        return self._traced[key]

    def coverage(self) -> np.ndarray | None:
        """Per target, the pixels `(targets, height, width, channels)` that some camera
        sample reaches through a fitted material's first hit: the only pixels any
        fitted parameter moves. None unless every scene is traced once and its pixels
        depend on their first hits alone (`lumo.analysis.local_only`)."""
        from lumo.analysis import local_only

        if not all(self.traceable) or not all(local_only(s) for s in self.scenes):
            return None
        masks = []
        for i, (scene, params) in enumerate(zip(self.scenes, self.params, strict=True)):
            traced = self.traced(i)
            fitted = [params.properties[key][2] for key in self.keys]
            with dr.suspend_grad():
                hits = mi.Bool(False)
                for bsdf in fitted:
                    hits |= traced.valid & (traced.bsdf == dr.opaque(mi.BSDFPtr, bsdf))
                value = dr.select(hits, mi.Spectrum(1.0), mi.Spectrum(0.0))
                image = _develop(scene, value, traced)
            masks.append(np.asarray(image) > 0)
        return np.stack(masks)

    def next_seed(self):
        """The seed of the next evaluation: fixed, or (reseed) a new opaque one."""
        if not self.reseed:
            return self.seed
        self._evaluations += 1
        return dr.opaque(mi.UInt32, self.seed + self._evaluations)

    @property
    def size(self) -> int:
        """The length of the parameter vector."""
        return len(self.components)

    def current_values(self) -> np.ndarray:
        """The parameter vector as the (first) scene holds it now."""
        self._settle_values()
        x = []
        for comp in self.components:
            value = np.array(self.params[0][comp.key], dtype=np.float64).reshape(-1)
            x.append(value[0] if comp.channel is None else value[comp.channel])
        return np.array(x)

    # ------------------------------------------------------------------ setting values
    def assign(self, values, only: int | None = None) -> None:
        """Write Dr.Jit `mi.Float` values (one per component) into every scene (or
        into scene `only`)."""
        if len(values) != self.size:
            raise ValueError(f"expected {self.size} parameter values, got {len(values)}")
        by_key: dict[str, list] = {}
        for comp, v in zip(self.components, values, strict=True):
            by_key.setdefault(comp.key, []).append(v)
        for i in range(len(self.scenes)) if only is None else [only]:
            params = self._fitted[i]
            for key, vs in by_key.items():
                params[key] = mi.Color3f(*vs) if len(vs) == 3 else vs[0]
            params.update()
            self._unsettled.pop(i, None)

    def _leave_unsettled(self, i: int, values) -> None:
        """Scene `i` holds a replayed pass's leaves (those of its recording), not
        `values`: they are written back only when the scene is next read
        (`_settle_values`), not at every step of a fit."""
        self._unsettled[i] = values

    def _settle_values(self) -> None:
        for i, values in list(self._unsettled.items()):
            self.assign(values, only=i)

    def _attached(self, values, i: int) -> list:
        """Fresh leaves with gradients from `values`, written into scene `i` only: the
        graph of one scene's pass, whose edges are kept, must not reach into
        another's."""
        leaves = [mi.Float(v) for v in values]
        for leaf in leaves:
            dr.enable_grad(leaf)
        self.assign(leaves, only=i)
        return leaves

    def _assign(self, x: np.ndarray, grad_index: int | None = None):
        """Write `x` into every scene as opaque values; enable the gradient of one."""
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if x.shape != (self.size,):
            raise ValueError(f"expected {self.size} parameter values, got shape {x.shape}")
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        if grad_index is not None:
            dr.enable_grad(values[grad_index])
        self.assign(values)
        return None if grad_index is None else values[grad_index]

    # --------------------------------------------------------------------- rendering
    def _render_all(self, specialised: bool = False) -> np.ndarray:
        """Every target's image at the values assigned: in full (`mi.render`), or,
        `specialised`, by shading the cached trace where there is one."""
        self._settle_values()
        seed = self.next_seed()
        images = []
        for i, scene in enumerate(self.scenes):
            if specialised and self.traceable[i]:
                traced = self.traced(i)
                with dr.suspend_grad():
                    image = _develop(scene, scene.integrator().shade(scene, traced), traced)
            else:
                image = mi.render(scene, spp=self.spp, seed=seed)
            images.append(np.asarray(image, dtype=np.float32))
        self.renders += len(self.scenes)
        return np.stack(images)

    def render(self, x) -> np.ndarray:
        """The images `(targets, height, width, channels)` at parameter values `x`."""
        _new_scope()
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if self._cache_x is not None and np.array_equal(x, self._cache_x):
            return self._cache_images
        self._assign(x)
        images = self._render_all(specialised=True)
        self._cache_x, self._cache_images, self._cache_jacobian = x.copy(), images, None
        return images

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
        _new_scope()
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if (self._cache_x is not None and np.array_equal(x, self._cache_x)
                and self._cache_jacobian is not None):
            return self._cache_images, self._cache_jacobian
        self._settle_values()  # a frozen pass's scene is one of its inputs
        images, jacobians = [], []
        seed = self.next_seed()
        for i, scene in enumerate(self.scenes):
            values = [dr.opaque(mi.Float, float(v)) for v in x]
            traced = self.traced(i) if self.traceable[i] else None
            if (traced is not None and self.freeze and traced.sampler is None
                    and not isinstance(traced.shader, mi.BSDF)):
                developed = self._replay(i, values, traced)
            else:
                leaves = self._attached(values, i)
                if traced is not None:
                    developed = _shade_forward(scene, traced, leaves)
                else:
                    developed = _forward_pass(scene, leaves, seed, self.spp)
                del leaves
            # The scene keeps plain values (a frozen pass left those of its recording).
            self.assign(values, only=i)
            image, jacobian = _split(developed, self.size)
            images.append(image)
            jacobians.append(jacobian)
        self.renders += len(self.scenes)
        self._cache_x = x.copy()
        self._cache_images = np.stack(images)
        self._cache_jacobian = np.stack(jacobians)
        return self._cache_images, self._cache_jacobian

    def _replay(self, i: int, values, traced):
        """Scene `i`'s frozen pass at `values` (recorded on the first calls)."""
        return self._frozen_call(i, self._frozen_pass(i), values, traced.packed(), self.scenes[i])

    def _frozen_call(self, i: int, function, *args):
        """`function(*args)`, a frozen pass of scene `i`."""
        # While a pass records, nothing made before it may be freed: Dr.Jit cannot
        # record the release of that memory and aborts the process (`lumo stress
        # --full` did, in `enqueue_host_func`). So the values the pass replaces stay
        # referenced, and the garbage collector waits.
        replaced = [self.params[i][key] for key in self.keys]
        collecting = gc.isenabled()
        gc.disable()
        try:
            return function(*args)
        finally:
            if collecting:
                gc.enable()
            del replaced

    def residual_sums(self, targets: np.ndarray, scale: np.ndarray):
        """A fit's sums over its residual `r = scale (image - targets)` and their
        Jacobian, computed in Dr.Jit (`ResidualSums`); None unless every scene allows
        it (`ResidualSums.allowed`)."""
        if targets.shape[-1] != 3 or not all(ResidualSums.allowed(self, i)
                                             for i in range(len(self.scenes))):
            return None
        return ResidualSums(self, targets, scale)

    def _frozen_pass(self, i: int):
        """Scene `i`'s Jacobian pass from its cached trace, frozen: `(values, traced
        fields, scene) -> developed` (`_develop_with_tangents`). The scene is an input,
        so that the BSDFs' other parameters are read, not baked in; the leaves are made
        inside, so that the fitted ones are derived from the values."""
        if i not in self._frozen:
            # Held weakly: a cycle renderer -> frozen function -> renderer would keep the
            # scenes alive past the fit, and a BSDF call traces every live BSDF.
            renderer, traced = weakref.ref(self), type(self.traced(i))

            def jacobian(values, fields, scene):
                leaves = renderer()._attached(values, i)
                return _shade_forward(scene, traced.unpacked(fields), leaves)

            self._frozen[i] = dr.freeze(jacobian)
        return self._frozen[i]


class ResidualSums:
    """`|r|^2`, `g = J^T r` and `J^T J` of a fit's weighted residual `r = scale (image -
    targets)` (per target, pixel and channel; a scale of 0 leaves a pixel out), from
    the scenes' cached traces, without the images or the Jacobian leaving Dr.Jit.

    One frozen pass (`dr.freeze`, recorded on its first call) for all targets where
    they shade alike (`_groups`: the same BSDF parameters, called directly, and the same
    integrator; their traces joined end to end), else one per target: the BSDFs at the
    cached hits and forward mode per parameter give each camera sample's radiance and
    tangents; each pixel's value is the mean of its samples (the film's, with a box
    filter: a camera sample's pixel is the one it falls in, and the samples of a pixel
    are consecutive); then every sum's terms per pixel, in Float64, and their sums per
    image row. The host adds the rows (NumPy), so that the sums do not depend on
    Dr.Jit's thread count (its reductions over long blocks do). Pixels that no weight
    keeps (masked, or reached by no fitted material) are left out with their samples,
    which the pass gathers from the trace as it shades them.
    """

    def __init__(self, renderer: Renderer, targets: np.ndarray, scale: np.ndarray):
        self.renderer = renderer
        self.width = int(targets.shape[2])
        self.groups = _groups(renderer)
        self._data, self._fields, self._direct = [], [], []
        for group in self.groups:
            integrator = renderer.scenes[group[0]].integrator()
            traces = [renderer.traced(i) for i in group]
            traced = integrator.join(traces) if len(traces) > 1 else traces[0]
            # (pixels, channels), the group's targets end to end. (NumPy's operations
            # along rows of three, `any(axis=1)` and `[kept]`, cost several times these.)
            weight = np.concatenate([scale[i].reshape(-1, 3) for i in group])
            target = np.concatenate([targets[i].reshape(-1, 3) for i in group])
            target *= weight
            # A pixel that no weight keeps (masked, or reached by no fitted material) adds
            # nothing to any sum: it leaves, with its samples, which stay consecutive.
            keep = weight[:, 0] != 0
            keep |= weight[:, 1] != 0
            keep |= weight[:, 2] != 0
            kept = np.flatnonzero(keep)
            if 0 < len(kept) < len(weight) and not traced.filters[0]:
                # Padded with weightless copies of a kept pixel to whole rows (the sums
                # are per row).
                padding = (-len(kept)) % self.width
                weight = np.concatenate([weight.take(kept, axis=0), np.zeros((padding, 3))])
                target = np.concatenate([target.take(kept, axis=0), np.zeros((padding, 3))])
                kept = np.concatenate([kept, np.full(padding, kept[0])]).astype(np.uint32)
                spp = traced.spp
                samples = (np.repeat(kept * np.uint32(spp), spp)
                           + np.tile(np.arange(spp, dtype=np.uint32), len(kept)))
                index = owned(samples, mi.UInt32)
            else:
                index = None
            self._data.append(([owned(weight[:, c]) for c in range(3)],
                               [owned(target[:, c]) for c in range(3)], index))
            self._fields.append(self._inputs(traced))
            self._direct.append(isinstance(traced.shader, mi.BSDF))
        self._owners = [self._owner(group[0]) for group in self.groups]
        self._passes = [self._pass(group[0]) for group in self.groups]
        self._upper = np.triu_indices(renderer.size)

    @staticmethod
    def allowed(renderer: Renderer, i: int) -> bool:
        """Whether scene `i` is traced once, frozen, without mirror or refracted rays,
        and developed by an RGB film with a box filter whose pixels get their samples
        in order."""
        from lumo.analysis import pixel_means

        if not (renderer.traceable[i] and renderer.freeze):
            return False
        film = renderer.scenes[i].sensors()[0].film()
        if pixel_means(renderer.scenes[i]) is not None:
            return False
        traced = renderer.traced(i)
        if traced.sampler is not None:
            return False
        with dr.suspend_grad():
            width = film.crop_size()[0]
            pixel = dr.arange(mi.UInt32, dr.width(traced.pos)) // traced.spp
            expected = mi.Vector2i(mi.Int32(pixel % width), mi.Int32(pixel // width))
            at = mi.Vector2i(dr.floor(traced.pos)) - mi.Vector2i(film.crop_offset())
            return bool(dr.all((at.x == expected.x) & (at.y == expected.y)))

    def _pass(self, i: int):
        """The frozen pass of the group whose first scene is `i` (it is shaded with
        that scene's integrator and BSDF)."""
        renderer = weakref.ref(self.renderer)
        traced, width = type(self.renderer.traced(i)), self.width

        def sums(values, fields, owner, scale, target, index):
            scene = renderer().scenes[i]
            leaves = renderer()._attached(values, i)
            with dr.resume_grad():
                cached = traced.unpacked(fields)
                if cached.shader is None:  # the BSDF called directly (`_inputs`)
                    cached = cached._replace(shader=renderer().traced(i).shader)
                if index is not None:  # the samples of the pixels kept
                    cached = scene.integrator().select(cached, index)
                L = scene.integrator().shade(scene, cached)
                tangents = _tangents(L, leaves)
            with dr.suspend_grad():
                return _normal_sums(dr.detach(L), tangents, cached.weight, cached.spp,
                                    scale, target, width)

        return dr.freeze(sums)

    @staticmethod
    def _inputs(traced) -> tuple:
        """The trace as its pass's input (`Traced.packed`), less the BSDF called
        directly and the pointers, which shading does not use then: as inputs, they
        would be traversed at every call (the pointers cost as much as the rest), and
        the BSDF's fitted values with them, which are the recording's leaves after a
        replay (see `_owner`)."""
        if isinstance(traced.shader, mi.BSDF):
            traced = traced._replace(shader=None, bsdf=None)
        return traced.packed()

    def _owner(self, i: int):
        """`() ->` what holds scene `i`'s BSDF parameters that are not fitted, an input
        of its pass so that they are read at each call, not baked in: the values of the
        BSDF called directly (the BSDF itself is no input, `_inputs`, and the pass
        replaces its fitted values), else the scene."""
        shader = self.renderer.traced(i).shader
        if not isinstance(shader, mi.BSDF):
            renderer = weakref.ref(self.renderer)
            return lambda: renderer().scenes[i]
        params = mi.traverse(shader)  # assignments change its values in place
        scene = self.renderer.params[i]
        fitted = {key.rsplit(".", 1)[-1] for key in self.renderer.keys
                  if scene.properties[key][2] is shader}
        others = [key for key in params.keys() if key not in fitted]

        def values():
            values = [params[key] for key in others]
            dr.eval(values)  # a frozen function's inputs must be evaluated (or literals)
            return values

        return values

    def __call__(self, x) -> tuple[float, np.ndarray, np.ndarray]:
        """`(|r|^2, g, J^T J)` at the parameter values `x`."""
        _new_scope()
        r = self.renderer
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        p = r.size
        terms = 1 + p + p * (p + 1) // 2  # |r|^2, J^T r, the upper triangle of J^T J
        total = 0.0
        for group, passed, fields, owner, direct, (scale, target, index) in zip(
                self.groups, self._passes, self._fields, self._owners, self._direct,
                self._data, strict=True):
            rows = r._frozen_call(group[0], passed, values, fields, owner(), scale, target,
                                  index)
            total = total + np.asarray(rows).reshape(terms, -1).sum(axis=1)
            # The scene a pass assigns holds its recording's leaves after a replay. Where
            # the scene is the pass's input (shading through pointers), it gets its
            # values back now, or the next call would see another layout and record
            # again; else when it is next read. The other scenes are not read before a
            # render assigns them anew.
            if direct:
                r._leave_unsettled(group[0], values)
            else:
                r.assign(values, only=group[0])
        r.renders += len(r.scenes)
        g = total[1:1 + p]
        gram = np.empty((p, p))
        gram[self._upper] = gram.T[self._upper] = total[1 + p:]
        return float(total[0]), g, gram


def _groups(renderer: Renderer) -> list[list[int]]:
    """The scenes that `ResidualSums` shades in one pass: all, where each calls one BSDF
    directly, with the same type and parameter values, under the same integrator,
    without filtered shadow rays; else each alone."""
    def shading(i):
        traced = renderer.traced(i)
        if not isinstance(traced.shader, mi.BSDF) or traced.filters[0]:
            return None
        params = mi.traverse(traced.shader)
        values = tuple((key, np.asarray(params[key]).tobytes()) for key in params.keys())
        return (type(traced.shader), str(traced.shader),
                str(renderer.scenes[i].integrator()), values)

    count = len(renderer.scenes)
    first = shading(0)
    if count > 1 and first is not None and all(shading(i) == first for i in range(1, count)):
        return [list(range(count))]
    return [[i] for i in range(count)]


def owned(values: np.ndarray, kind=None):
    """`values` as a Dr.Jit array (`kind`, by default `mi.Float64`; or a tensor type)
    whose memory is aligned to 128 bytes. An array made from NumPy's maps its memory,
    aligned or not by chance, and a kernel reading it is compiled for that alignment:
    anew in about one fit out of two (`tests/test_specialise.py` checks that a second
    fit compiles nothing)."""
    values = np.asarray(values)
    buffer = np.empty(values.size + 128 // values.itemsize, dtype=values.dtype)
    start = (-buffer.ctypes.data % 128) // values.itemsize
    aligned = buffer[start:start + values.size].reshape(values.shape)
    aligned[...] = values
    return (mi.Float64 if kind is None else kind)(aligned)


def _normal_sums(L, tangents, weight, spp, scale, target, width):
    """Per image row, the sums of `r^2`, `r u_k` and `u_j u_k` (j <= k) over its pixels
    and channels, `r = scale P - target` and `u_k = scale D_k`, with `P` and `D_k` the
    pixel means of the samples' radiance `L` and tangents (times the sensor's weight)."""
    samples = [L[c] * weight[c] for c in range(3)]
    samples += [t[c] * weight[c] for t in tangents for c in range(3)]
    dr.eval(samples)
    pixels = dr.width(samples[0]) // spp
    first = dr.arange(mi.UInt32, pixels) * spp

    def mean(v):  # accumulated in float32, as the film does
        total = dr.gather(mi.Float, v, first)
        for k in range(1, spp):
            total += dr.gather(mi.Float, v, first + k)
        return mi.Float64(total) * (1.0 / spp)

    r = [scale[c] * mean(samples[c]) - target[c] for c in range(3)]
    u = [[scale[c] * mean(samples[3 + 3 * k + c]) for c in range(3)]
         for k in range(len(tangents))]

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    terms = [dot(r, r)] + [dot(r, uk) for uk in u]
    terms += [dot(u[j], u[k]) for j in range(len(u)) for k in range(j, len(u))]
    # One array, one read on the host. Scattered into it as they are computed, in the
    # kernel of the means (evaluated first, the terms took a kernel more to copy).
    rows = dr.block_sum(dr.concat(terms), width)
    dr.eval(rows)
    return rows


def _new_scope() -> None:
    """A new Dr.Jit scope: solvers call the renderer from threads of their own (JAX's
    callbacks), and a thread must open one before it uses arrays another thread made
    (Dr.Jit refuses to compile the kernel otherwise)."""
    dr.detail.new_scope(dr.backend_v(mi.Float))


def set_resolution(params: mi.SceneParameters, resolution, source=None) -> None:
    """Give the scene's one film the size `resolution` (width, height)."""
    # The film's key carries the sensor's id (`object_<address>` without one).
    sizes = [k for k in params.keys() if k.endswith("film.size")]
    if len(sizes) != 1:
        raise SceneError(f"cannot set the resolution: the scene has {len(sizes)} films",
                         file=source)
    params[sizes[0]] = mi.ScalarVector2u(*resolution)
    params.update()


def _develop(scene: mi.Scene, L, traced):
    """The film's image of the radiance `L` of the camera samples of `traced`."""
    film = scene.sensors()[0].film()
    film.prepare(scene.integrator().aov_names())
    return _splat(film, L, traced.valid, [], traced.weight, traced.pos,
                  traced.wavelengths, traced.spp)


def _splat(film, L, valid, aovs, weight, pos, wavelengths, spp):
    """Mitsuba's `ADIntegrator` splatting of camera samples, developed."""
    from mitsuba.python.ad.integrators.common import ADIntegrator

    block = film.create_block()
    block.set_coalesce(block.coalesce() and spp >= 4)
    ADIntegrator._splat_to_block(block, film, pos, value=L * weight, weight=1.0,
                                 alpha=dr.select(valid, mi.Float(1), mi.Float(0)),
                                 aovs=aovs, wavelengths=wavelengths)
    film.put_block(block)
    return film.develop()


def _tangents(L, leaves):
    """`d L / d leaf` of the samples' radiance for each leaf, by forward mode over the
    kept graph (no film in it)."""
    grads = []
    # Keep the edges for the next leaf, and free the graph after the last one; a
    # radiance that does not depend on a leaf (ks = 0 makes it independent of n) has a
    # zero derivative, not an error.
    keep_edges = dr.ADFlag.ClearInterior | dr.ADFlag.ClearInput | dr.ADFlag.AllowNoGrad
    for k, leaf in enumerate(leaves):
        dr.set_grad(leaf, 1.0)
        last = k == len(leaves) - 1
        dr.forward_to(L, flags=keep_edges | (dr.ADFlag.ClearEdges if last else 0))
        grads.append(dr.grad(L))
        dr.clear_grad(L)
    # A leaf the radiance does not depend on keeps the gradient it was given: no later
    # traversal may find it pending.
    for leaf in leaves:
        dr.clear_grad(leaf)
    return grads


def _develop_with_tangents(film, L, leaves, valid, weight, pos, wavelengths, spp):
    """The developed image of the samples' radiance `L` with its tangents as extra
    channels `(height, width, 3 + 3 len(leaves))` (`_split` parts them): the tangents
    per sample (`_tangents`), then one splat that carries them (the film's map from
    samples to pixels is linear and no parameter moves it), and one `dr.eval` that
    launches the lot."""
    tangents = _tangents(L, leaves)
    film.prepare([f"d{k}.{c}" for k in range(len(leaves)) for c in "RGB"])
    with dr.suspend_grad():
        # The sensor's weight scales the radiance before the splat; the channels get it
        # here.
        channels = [c for t in tangents for c in dr.detach(t * weight)]
        image = _splat(film, dr.detach(L), valid, channels, weight, pos, wavelengths, spp)
    dr.eval(image)
    return image


def _split(developed, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The image `(height, width, 3)` and Jacobian `(height, width, 3, size)` of a
    `_develop_with_tangents` tensor."""
    a = np.asarray(developed, dtype=np.float32)
    tangents = a[..., 3:3 + 3 * size].reshape(a.shape[:2] + (size, 3))
    return a[..., :3], np.moveaxis(tangents, -2, -1)


def _shade_forward(scene: mi.Scene, traced, leaves):
    """`_develop_with_tangents` from the cached trace: the BSDFs alone, attached."""
    with dr.resume_grad():
        L = scene.integrator().shade(scene, traced)
        return _develop_with_tangents(scene.sensors()[0].film(), L, leaves, traced.valid,
                                      traced.weight, traced.pos, traced.wavelengths,
                                      traced.spp)


def _forward_pass(scene: mi.Scene, leaves, seed: int, spp: int):
    """`_develop_with_tangents` of a full render of `scene`.

    The steps of Mitsuba's `ADIntegrator.render_forward`, once for all leaves: the
    rays are generated without gradients, the integrator's `sample` runs with the
    leaves attached, one forward traversal per leaf (keeping the graph's edges) gives
    the samples' `d L / d leaf`, and one splat develops the radiance and the tangents.
    """
    from mitsuba.python.ad.integrators.common import ADIntegrator

    integrator = scene.integrator()
    if not isinstance(integrator, ADIntegrator):
        raise SceneError(f"lumo fits need a differentiable integrator (lumo_whitted, prb); "
                         f"the scene has {type(integrator).__name__}")
    sensor = scene.sensors()[0]
    with dr.suspend_grad():
        sampler, spp = integrator.prepare(sensor, seed, spp, integrator.aov_names())
        ray, weight, pos = integrator.sample_rays(scene, sensor, sampler)
    with dr.resume_grad():
        L, valid, _, _ = integrator.sample(mode=dr.ADMode.Forward, scene=scene,
                                           sampler=sampler, ray=ray, active=mi.Bool(True))
        return _develop_with_tangents(sensor.film(), L, leaves, valid, weight, pos,
                                      ray.wavelengths, spp)
