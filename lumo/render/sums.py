"""A fit's sums in Dr.Jit: `|r|^2`, `J^T r` and `J^T J` of the weighted residual,
from the scenes' cached traces, without the images or the Jacobian leaving Dr.Jit
(`ResidualSums`, a `lumo.render.evaluator.Evaluator`), from what they need of a renderer
(`SumsView`)."""

from __future__ import annotations

import dataclasses
import weakref
from collections.abc import Callable, Sequence
from typing import cast

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.plugins.protocol import TraceOnce
from lumo.render.analysis import fitted_property, pixel_means
from lumo.render.arrays import aligned, frozen_call, new_scope, unrecordable
from lumo.render.evaluator import Sums
from lumo.render.film import tangents
from lumo.render.passes import Passes
from lumo.render.traces import Traces
from lumo.render.values import SceneValues

__all__ = ["JOINED_SAMPLES", "ResidualSums", "SumsView"]


@dataclasses.dataclass(frozen=True)
class SumsView:
    """What `ResidualSums` uses of a renderer, and nothing more.

    Arguments:
        traces: the targets' cached traces (`Traces`): what a pass shades, and the
            capacities of a tree traced anew, grown when a pass overflows them.
        values: the fitted values in the scenes (`SceneValues`): a pass attaches them,
            and the scene gets them back after it (assigned, or deferred).
        passes: the count of passes through the integrator, which each call adds to.
    """

    traces: Traces
    values: SceneValues
    passes: Passes

    @property
    def scenes(self) -> Sequence[mi.Scene]:
        """The targets' scenes."""
        return self.traces.scenes


@dataclasses.dataclass(frozen=True)
class _Group:
    """The targets one frozen pass shades, and that pass's inputs."""

    scenes: list[int]  # the targets, the first one's integrator and BSDF shade them all
    scale: list  # the residual's weight per pixel (one array per channel: Float where
    # float32 holds it exactly, else Float64, `_exact`)
    target: list  # the targets, likewise (the pass weights them)
    index: object  # the camera samples of the pixels kept (UInt32), or None: all
    fields: tuple | None  # the joined trace as the pass's input (`ResidualSums._inputs`);
    # None: the renderer's trace of the group's one target, asked for at each call
    direct: bool  # whether the pass reads one BSDF's values alone, not the scene
    owner: Callable[[], object]  # `() ->` the values the pass reads of what holds the BSDFs
    make: Callable[[tuple[int, ...] | None], Callable]  # `capacities ->` the group's pass
    # (`ResidualSums._pass_of`)
    passed: dict = dataclasses.field(default_factory=dict)  # capacities -> the frozen
    # pass, or the pass itself where it cannot be recorded


class ResidualSums:
    """`|r|^2`, `g = J^T r` and `J^T J` of a fit's weighted residual `r = scale (image -
    targets)` (per target, pixel and channel; a scale of 0 leaves a pixel out), from
    the scenes' cached traces, without the images or the Jacobian leaving Dr.Jit.

    One frozen pass (`dr.freeze`, recorded on its first call) for all targets where they
    shade alike (`_shading_groups`: the same BSDF parameters, called directly, and the
    same integrator; their traces joined end to end, up to `JOINED_SAMPLES`), else one
    per target: the BSDFs at the cached hits and forward mode per parameter give each
    camera sample's radiance and tangents; each pixel's value is the mean of its samples
    (the film's, with a box filter: a camera sample's pixel is the one it falls in, and
    the samples of a pixel are consecutive); then every sum's terms per pixel, in
    Float64, and their sums per image row. The host adds the rows (NumPy), so that the
    sums do not depend on Dr.Jit's thread count (its reductions over long blocks do).
    Pixels that no weight keeps (masked, or reached by no fitted material) are left out
    with their samples, which the pass gathers from the trace as it shades them.

    `view`: what the sums use of the renderer (`SumsView`); `targets` `(targets,
    height, width, 3)`; `scale[i]` target `i`'s weights, its shape (an array of every
    target's, or a `lumo.fitting.residuals.MaskedScale`).
    """

    def __init__(self, view: SumsView, targets: np.ndarray, scale):
        self.view = view
        self.width = int(targets.shape[2])
        # Whether a pass shades only the samples of the pixels some weight keeps (see
        # below), so that a subset of the pixels costs less.
        self.selective = True
        self._direct: dict[int, object] = {}  # group's first scene -> its BSDF called directly
        data = []
        for scenes in _shading_groups(view):
            integrator = cast(TraceOnce, view.scenes[scenes[0]].integrator())
            traces = [view.traces.of(i) for i in scenes]
            traced = integrator.join(traces) if len(traces) > 1 else traces[0]
            # (pixels, channels), the group's targets end to end, built channel by
            # channel (NumPy's operations along rows of three are slow).
            weight = np.concatenate([scale[i].reshape(-1, 3) for i in scenes])
            # The targets as given (float32), their weighted value made in the pass: the
            # same float64 product as on the host.
            target = np.concatenate([targets[i].reshape(-1, 3) for i in scenes])
            # A pixel that no weight keeps (masked, or reached by no fitted material) adds
            # nothing to any sum: it leaves, with its samples, which stay consecutive.
            keep = weight[:, 0] != 0
            keep |= weight[:, 1] != 0
            keep |= weight[:, 2] != 0
            kept = np.flatnonzero(keep)
            pixels = len(weight)
            # A trace with filtered shadow rays or a ray tree is shaded in full.
            whole = traced.filters[0] or traced.tree is not None or traced.draws is not None
            self.selective &= not whole
            if 0 < len(kept) < len(weight) and not whole:
                # Padded with weightless copies of a kept pixel to whole rows (the sums
                # are per row).
                padding = (-len(kept)) % self.width
                weight = np.concatenate([weight.take(kept, axis=0), np.zeros((padding, 3))])
                target = np.concatenate([target.take(kept, axis=0), np.zeros((padding, 3))])
                kept = np.concatenate([kept, np.full(padding, kept[0])]).astype(np.uint32)
                spp = traced.spp
                sample = dr.arange(mi.UInt32, len(kept) * spp)
                index = dr.gather(mi.UInt32, aligned(kept, mi.UInt32), sample // spp) * spp
                index += sample % spp
                dr.eval(index)
            else:
                index = None
            fields: tuple | None = self._inputs(traced)
            if not view.traces.kept(scenes[0]):
                # A trace the renderer does not keep (`memory_limit`): its pass asks for
                # it again at each call; or, for a quarter of its pixels or fewer (a
                # coarse step's), keeps theirs.
                if index is not None and 4 * len(kept) <= pixels:
                    fields = self._inputs(integrator.select(traced, index))
                    dr.eval(fields)
                    index = None
                else:
                    fields = None
            data.append((scenes, [_exact(weight[:, c]) for c in range(3)],
                         [_exact(target[:, c]) for c in range(3)], index, fields,
                         self._whole_scene(scenes[0], traced) is None,
                         self._owner(scenes[0], traced),
                         self._pass_of(scenes[0], traced)))
            del traced, traces
        self._groups = [_Group(*entry) for entry in data]

    @property
    def groups(self) -> list[list[int]]:
        """The targets each pass shades."""
        return [group.scenes for group in self._groups]

    @property
    def passes(self) -> list:
        """The frozen passes of each group in turn (`dr.freeze`; one per capacities of
        its tree of mirror and refracted rays traced anew)."""
        return [passed for group in self._groups for passed in group.passed.values()]

    @staticmethod
    def allowed(view: SumsView, i: int) -> bool:
        """Whether scene `i` is traced once and developed by an RGB film with a box
        filter whose pixels get their samples in order."""
        if not view.traces.traceable[i]:
            return False
        film = view.scenes[i].sensors()[0].film()
        if pixel_means(view.scenes[i]) is not None:
            return False
        traced = view.traces.of(i)
        with dr.suspend_grad():
            width = film.crop_size()[0]
            pixel = dr.arange(mi.UInt32, dr.width(traced.pos)) // traced.spp
            expected = mi.Vector2i(mi.Int32(pixel % width), mi.Int32(pixel // width))
            at = mi.Vector2i(dr.floor(traced.pos)) - mi.Vector2i(film.crop_offset())
            return bool(dr.all((at.x == expected.x) & (at.y == expected.y)))

    def _pass_of(self, i: int, traced):
        """`capacities ->` the frozen pass of the group whose first scene is `i` (it is
        shaded with that scene's integrator and BSDF, `traced`'s): `(rows, counts)`,
        `counts` those of a tree traced anew in buffers of `capacities`
        (`lumo_whitted.shade_within`)."""
        view, this = weakref.ref(self.view), weakref.ref(self)
        kind, width = type(traced), self.width
        # Not a variable of the pass's closure, which a frozen function would traverse
        # as an input (and the BSDF's fitted values, which the pass replaces, with it).
        self._direct[i] = traced.shader if isinstance(traced.shader, mi.BSDF) else None

        def make(capacities):
            def sums(values, fields, owner, scale, target, index):
                scene = view().scenes[i]
                leaves = view().values.attach(values, i)
                with dr.resume_grad():
                    cached = kind.unpacked(fields)
                    if cached.shader is None:  # the BSDF called directly (`_inputs`)
                        cached = cached._replace(shader=this()._direct[i])
                    if index is not None:  # the samples of the pixels kept
                        cached = scene.integrator().select(cached, index)
                    L, counts = scene.integrator().shade_within(scene, cached, capacities)
                    grads = tangents(L, leaves)
                with dr.suspend_grad():
                    return _normal_sums(dr.detach(L), grads, cached.weight, cached.spp,
                                        scale, target, width), counts

            return dr.freeze(sums)

        return make

    @staticmethod
    def _inputs(traced) -> tuple:
        """The trace as its pass's input (`Traced.packed`), less the BSDF called
        directly and the pointers, which shading does not use then: as inputs, they
        would be traversed at every call, and the BSDF's fitted values with them,
        which are the recording's leaves after a replay (see `_owner`)."""
        if isinstance(traced.shader, mi.BSDF):
            traced = traced._replace(shader=None, bsdf=None)
        return traced.packed()

    def _whole_scene(self, i: int, traced):
        """`() ->` scene `i`, where its pass reads more of it than one BSDF's values: it
        calls the BSDFs through pointers, lights the cached hits anew (`traced.moved`:
        the lights' other values, the shapes a shadow ray meets) or adds the ambient
        term (the integrator's); else None."""
        if (isinstance(traced.shader, mi.BSDF) and not traced.moved
                and not cast(TraceOnce, self.view.scenes[i].integrator()).ambient_on):
            return None
        view = weakref.ref(self.view)

        def scene():
            alive = view()
            assert alive is not None  # the view outlives the passes that call this
            return alive.scenes[i]

        return scene

    def _owner(self, i: int, traced):
        """`() ->` what holds scene `i`'s parameters that are not fitted, an input of its
        pass so that they are read at each call, not baked in: the scene where the pass
        reads more of it than one BSDF (`_whole_scene`), else the values of the BSDF
        called directly (`traced`'s; the BSDF itself is no input, `_inputs`, and the
        pass replaces its fitted values)."""
        whole = self._whole_scene(i, traced)
        if whole is not None:
            return whole
        shader = traced.shader
        params = mi.traverse(shader)  # assignments change its values in place
        scene, scene_params = self.view.scenes[i], self.view.values.params[i]
        # The fitted keys as the BSDF's own traverse names them: its property (`ks`),
        # or its texture's value (`reflectance.value`).
        found = [fitted_property(scene, scene_params, key)
                 for key in self.view.values.scene_keys(i)]
        fitted = {f[1] for f in found if f is not None and f[0] is shader}
        others = [key for key in params.keys() if key not in fitted]

        def values():
            values = [params[key] for key in others]
            dr.eval(values)  # a frozen function's inputs must be evaluated (or literals)
            return values

        return values

    def sums(self, x) -> Sums:
        """`(|r|^2, g, J^T J)` at the parameter values `x`."""
        new_scope()
        traces, scene_values = self.view.traces, self.view.values
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        p = scene_values.size
        loss, g, gram = 0.0, np.zeros(p), np.zeros((p, p))
        for group in self._groups:
            first = group.scenes[0]
            fields = group.fields if group.fields is not None else \
                self._inputs(traces.of(first))
            inputs = (values, fields, group.owner(), group.scale, group.target, group.index)
            while True:
                capacities = traces.capacities(first)
                if capacities not in group.passed:
                    group.passed[capacities] = group.make(capacities)
                try:
                    rows, counts = frozen_call(group.passed[capacities], *inputs,
                                               keep=scene_values.replaced(first))
                except RuntimeError as exc:
                    if not unrecordable(exc):
                        raise
                    # A BSDF that reads a fitted value on the host when it changes
                    # (roughplastic's `alpha`, for its transmittance table): this
                    # group's pass runs as it is, traced at every call.
                    passed = group.passed[capacities] = group.passed[capacities].__wrapped__
                    scene_values.assign(values, only=first)
                    rows, counts = passed(*inputs)
                if counts is None or not traces.overflows(first, counts):
                    break
                scene_values.assign(values, only=first)
                traces.grow(first)
            # The group's sums over its scenes' own components (`SceneValues.local`):
            # |r|^2, J^T r, the upper triangle of J^T J.
            local = scene_values.local[first]
            q = len(local)
            total = np.asarray(rows).reshape(1 + q + q * (q + 1) // 2, -1).sum(axis=1)
            loss += total[0]
            g[local] += total[1:1 + q]
            block = np.empty((q, q))
            upper = np.triu_indices(q)
            block[upper] = block.T[upper] = total[1 + q:]
            gram[np.ix_(local, local)] += block
            # The scene a pass assigns holds its recording's leaves after a replay. Where
            # the scene is the pass's input (shading through pointers), it gets its
            # values back now, or the next call would see another layout and record
            # again; else when it is next read. The other scenes are not read before a
            # render assigns them anew.
            if group.direct:
                scene_values.defer(first, values)
            else:
                scene_values.assign(values, only=first)
        self.view.passes.count += len(self.view.scenes)
        return Sums(float(loss), g, gram)


# The most camera samples whose traces `ResidualSums` joins for one pass: past it, a
# pass per target costs no more per sample, and joining would copy every trace.
JOINED_SAMPLES = 1 << 20


def _shading_groups(view: SumsView) -> list[list[int]]:
    """The scenes that `ResidualSums` shades in one pass: all, where each calls one BSDF
    directly, with the same type and parameter values, under the same integrator,
    without filtered shadow rays, a tree of mirror and refracted rays or lights that a
    fitted intensity scales, their traces are kept, and their samples are at
    most `JOINED_SAMPLES`; else each alone."""
    def shading(i):
        if len(view.values.local[i]) != view.values.size:  # a parameter of its own
            return None
        traced = view.traces.of(i)
        # Joined traces pair their lights by place, not by emitter: none whose lights a
        # fitted intensity scales.
        if (not isinstance(traced.shader, mi.BSDF) or traced.filters[0]
                or traced.tree is not None or traced.draws is not None
                or traced.intensities or traced.moved):
            return None
        params = mi.traverse(traced.shader)
        values = tuple((key, np.asarray(params[key]).tobytes()) for key in params.keys())
        return (type(traced.shader), str(traced.shader),
                str(view.scenes[i].integrator()), values)

    count = len(view.scenes)
    if not all(view.traces.kept(i) for i in range(count)) or sum(
            dr.width(view.traces.of(i).valid) for i in range(count)) > JOINED_SAMPLES:
        return [[i] for i in range(count)]
    first = shading(0)
    if count > 1 and first is not None and all(shading(i) == first for i in range(1, count)):
        return [list(range(count))]
    return [[i] for i in range(count)]


def _exact(values: np.ndarray):
    """`values` in Dr.Jit as `mi.Float` where float32 holds them exactly (a target's
    pixels, weights of 1), else as `mi.Float64`: half the memory, the same values."""
    values = np.asarray(values)
    single = values.astype(np.float32)
    return aligned(single, mi.Float) if np.array_equal(single, values) else aligned(values)


def _normal_sums(L, tangents, weight, spp, scale, target, width):
    """Per image row, the sums of `r^2`, `r u_k` and `u_j u_k` (j <= k) over its pixels
    and channels, `r = scale (P - target)` (as `scale P - scale target`) and `u_k =
    scale D_k`, with `P` and `D_k` the pixel means of the samples' radiance `L` and
    tangents (times the sensor's weight); `scale` and `target` are Float or Float64,
    taken to Float64."""
    scale = [mi.Float64(s) for s in scale]
    target = [scale[c] * mi.Float64(target[c]) for c in range(3)]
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
    # One array, one read on the host, filled in the kernel that computes the means.
    rows = dr.block_sum(dr.concat(terms), width)
    dr.eval(rows)
    return rows


