"""The plumbing of an integrator that traces once (`lumo.plugins.protocol.TraceOnce`).

`base()` gives a subclass of Mitsuba's `ADIntegrator` that implements the protocol
from the recursion of a subclass: what no BSDF parameter moves is traced once
(`schedule_trace`, `finish_trace`) and shaded at every step (`shade`, `shade_within`),
with the tree of mirror and refracted rays cached (`Level`) or traced anew in
buffers of given capacities (`tree_widths`); several traces join end to end
(`join`), and a trace gives the camera samples of some pixels (`select`). The class
is built once per variant, because `ADIntegrator` is a different class in each.

A subclass sets `max_depth` (Mitsuba's) and `hide_emitters`, and implements the
recursion, in the terms of `lumo_whitted`:

- `_rays(scene)`: `(traces, (filtered, tested))`, whether the scene needs mirror or
  refracted rays, and how shadow rays are traced;
- `_lights(scene, si, bsdf, next_2d, active, filters, moved)`: per emitter, what its
  light brings to the hits before the BSDF (`Traced.lights`), and `_relit(scene,
  traced)`: those lights with the ones of `traced.moved` made anew;
- `_shade(si, bsdf, lights, active, scales)`: the local terms from those lights;
- `_draws(sampler)`: the emitter samples of the tree's levels;
- `_tree(scene, draws, si, bsdf, active, filters, cached, capacities, prune)`: the
  levels of the tree below the hits, and `_deltas(si, bsdf, active)`: the delta
  components at them;
- `_sum_tree(levels)`: the radiance a tree brings to each camera sample;
- `_image(L)`: the radiance as the image shows it.
"""

from __future__ import annotations

import dataclasses
import functools

import drjit as dr
import mitsuba as mi

from lumo.plugins.protocol import Traced, interaction_fields, kept_interaction, seeded
from lumo.plugins.scene import scene_bsdfs

# What lighting a cached hit anew reads of it (besides what its BSDF reads): where it
# is, its normals and frame, its time and wavelengths.
_RELIT = ("n", "p", "sh_frame", "time", "wavelengths")


def concat(*arrays):
    """Dr.Jit arrays of one type end to end (component by component for vectors), as
    `dr.concat` lays them, but with each array's offset an opaque value: `dr.concat`'s
    literal offsets are the widths of the ray tree's levels, which `eta` changes, and
    each new width would compile the kernel that computes the level again."""
    if dr.depth_v(arrays[0]) > 1:
        return type(arrays[0])(*[concat(*[a[i] for a in arrays])
                                 for i in range(len(arrays[0]))])
    out = dr.empty(type(arrays[0]), sum(dr.width(a) for a in arrays))
    offset = 0
    for a in arrays:
        width = dr.width(a)
        dr.scatter(out, a, dr.arange(mi.UInt32, width) + dr.opaque(mi.UInt32, offset),
                   mode=dr.ReduceMode.Permute)
        offset += width
    return out


@dataclasses.dataclass
class Level:
    """One level of a cached tree of delta rays (`_tree`'s, with `cached`); a frozen
    function traverses a dataclass, not a named tuple."""

    link: list  # per delta component, over the parents: (keep, position), `_children`'s
    si: mi.SurfaceInteraction3f  # the level's hits
    bsdf: mi.BSDFPtr
    valid: mi.Bool
    emitted: mi.Spectrum  # the emitters seen there
    lights: list | None  # `_lights` at the hits, or None at the deepest level


def base():
    """The trace-once base class for the active variant."""
    return _base(mi.variant())


@functools.cache
def _base(variant: str):
    # Mitsuba's stubs lack its Python integrators (`mi.ad.integrators.common`).
    class TraceOnceIntegrator(mi.ad.integrators.common.ADIntegrator):  # type: ignore[name-defined]
        """`TraceOnce` from a subclass's recursion (see the module's docstring)."""

        def schedule_trace(self, scene, sensor, seed, spp, sampler=None, tree=False,
                           scaled=(), moved=()):
            """What no BSDF parameter moves, traced once for the camera samples of `seed`:
            the first hits, what the emitters bring to them (directions, radiance, the
            shadow rays' blockers and the surfaces they cross) and the emitters seen
            directly; and the mirror and refracted rays: with `tree` (no fitted parameter
            bends them), their whole tree traced now (`Level`); else the sampler's draws
            for the tree's levels (`_draws`), for `shade` to trace it every time. The same
            sampler draws, in the same order, as `sample`, so `shade` gives the image
            `mi.render` gives. `scaled`: `(index, name)` of the emitters whose radiance is
            its parameter `name` times what it is at 1 (a point, spot or directional light's
            intensity, the integrator's `SCALED`), which the scene holds at 1 for this
            trace: `shade` multiplies their light by the value they hold then. `moved`: the
            indices of the emitters that a fitted parameter places (the integrator's
            `MOVED`), whose light `shade` makes anew at the cached hits (`_relit`), with its
            shadow rays. Scheduled (`dr.schedule`), not evaluated: the traces of several
            scenes evaluated together (one `dr.eval()`) are one kernel; then
            `finish_trace` each."""
            with dr.suspend_grad():
                sampler, spp = seeded(sensor, seed, spp, sampler)
                sensor.film().prepare(self.aov_names())
                ray, weight, pos = self.sample_rays(scene, sensor, sampler)
                si = scene.ray_intersect(ray, True)
                valid = si.is_valid()
                emitted = mi.Spectrum(0.0)
                if not self.hide_emitters and self.max_depth >= 1:
                    emitted = si.emitter(scene).eval(si)
                bsdf = si.bsdf(ray)
                traces, filters = self._rays(scene)
                lights = []
                if self.max_depth >= 2:
                    lights = self._lights(scene, si, bsdf, sampler.next_2d, valid, filters,
                                          moved)
                rays = traces and self.max_depth >= 2
                read = None if rays else _read(scene)
                if read is not None and moved:
                    read = tuple(sorted({*read, *_RELIT}))
                kept = si if read is None else kept_interaction({n: getattr(si, n) for n in read})
                levels = draws = None
                if rays:
                    draws = self._draws(sampler)
                if rays and tree:
                    dr.schedule(si, bsdf, valid, emitted, lights, weight, pos)
                    levels = tuple(self._tree(scene, draws, si, bsdf, valid, filters,
                                              cached=True)[0])
                    draws = None
                traced = Traced(si=kept, bsdf=bsdf, shader=bsdf, valid=valid, emitted=emitted,
                                lights=lights, weight=weight, pos=pos,
                                wavelengths=ray.wavelengths, spp=spp, draws=draws,
                                filters=filters, read=read, tree=levels,
                                intensities=tuple(scaled), moved=tuple(moved))
                dr.schedule(traced.si, bsdf, valid, emitted, lights, weight, pos, levels, draws)
            return traced

        def finish_trace(self, scene, traced):
            """A trace from `schedule_trace`, once evaluated: without the lights that reach
            no sample, and with the BSDF that shading calls (`_shader`). Called after the
            trace is evaluated, its reductions read the stored fields."""
            lights = [light for light in traced.lights if dr.any(light[1])]
            tree = traced.tree
            if tree is not None:
                tree = tuple(level if level.lights is None else dataclasses.replace(
                    level, lights=[light for light in level.lights if dr.any(light[1])])
                    for level in tree)
            return traced._replace(lights=lights, tree=tree,
                                   shader=_shader(scene, traced.bsdf, traced.valid))

        def shade(self, scene, traced):
            """The radiance of each camera sample of `traced` at the BSDFs' current
            parameters (attached to them): the BSDFs at the cached first hits, and the
            tree of mirror and refracted rays where there is one, cached or traced anew."""
            return self.shade_within(scene, traced)[0]

        def shade_within(self, scene, traced, capacities=None):
            """`(L, counts)`: `shade`'s radiance, with a tree traced anew laid out, with
            `capacities` (a number of rays per level, `tree_widths`), in buffers of that
            size rather than compacted to each level's rays, so that no size changes with
            `eta` (a frozen pass replays); `counts` (UInt32), the rays each level holds
            then, and one more entry, the rays past the last level given (the radiance is
            right only where no count exceeds its capacity and the last is 0). Without
            `capacities`, or without a tree traced anew, `counts` is None."""
            L = traced.emitted
            # An emitter lit anew (`_relit`) has its light at the values the scene holds.
            scales = {index: mi.traverse(scene.emitters()[index])[name]
                      for index, name in traced.intensities if index not in traced.moved}
            if self.max_depth >= 2:  # the local terms, as in `sample`
                L = L + self._shade(traced.si, traced.shader, self._relit(scene, traced),
                                    traced.valid, scales)
            counts = None
            if traced.tree is not None:
                L += self._sum_tree(self._cached_levels(traced, scales))
            elif traced.draws is not None:
                dr.schedule(L)
                # Traced now, its lights at the values the scene holds: not scaled.
                levels, counts = self._tree(scene, traced.draws, traced.si, traced.shader,
                                            traced.valid, traced.filters, capacities=capacities)
                L += self._sum_tree(levels)
            return self._image(L), counts

        def tree_widths(self, scene, traced) -> tuple[int, ...]:
            """The rays of each level of `traced`'s tree traced anew, at the BSDFs' current
            parameters, children of weight 0 included (the level past the last is empty);
            () without one."""
            if traced.draws is None:
                return ()
            with dr.suspend_grad():
                # Every child of weight 0 too: a pass keeps those whose weight is attached.
                levels, _ = self._tree(scene, traced.draws, traced.si, traced.shader,
                                       traced.valid, traced.filters, prune=False)
                return tuple(dr.width(local) for _, local in levels)

        def join(self, traces):
            """Several traces' camera samples as one trace, end to end, for one `shade`: they
            must share the BSDF they call directly (`shader`, the first trace's is kept), have
            no ray tree (cached or not) and no filtered shadow rays. Each trace's lights are
            padded with unlit ones to the most any of them has."""
            widths = [dr.width(t.valid) for t in traces]

            def ends(values):  # a value of width 1 stands for all of its trace's samples
                if all(dr.width(v) == 1 for v in values) and all(
                        _entries(v) == _entries(values[0]) for v in values):
                    return values[0]  # the same for every sample of every trace
                return concat(*[v if dr.width(v) == n else
                                dr.gather(type(v), v, dr.zeros(mi.UInt32, n))
                                for v, n in zip(values, widths, strict=True)])

            if any(t.tree is not None or t.draws is not None for t in traces):
                raise ValueError("lumo_whitted.join: traces with a ray tree")
            reads = {t.read for t in traces}
            joined = _per_sample(traces, ends)._replace(
                bsdf=None, read=reads.pop() if len(reads) == 1 else None)
            dr.eval(joined.si, joined.valid, joined.emitted, joined.lights, joined.weight,
                    joined.pos)
            return joined

        def select(self, traced, index):
            """The camera samples `index` of a trace without filtered shadow rays, gathered
            lazily: in a kernel that shades them, only what the shading reads is gathered."""
            if traced.tree is not None or traced.draws is not None:
                raise ValueError("lumo_whitted.select: a trace with a ray tree")
            def take(values):
                (value,) = values
                if value is None or dr.width(value) == 1:  # none, or one for all samples
                    return value
                return dr.gather(type(value), value, index)

            shader = traced.shader
            return _per_sample([traced], take)._replace(
                bsdf=take([traced.bsdf]),
                shader=shader if isinstance(shader, mi.BSDF) else take([shader]))

        def _cached_levels(self, traced, scales=None):
            """`(link, local)` per level of `traced`'s cached tree (`Level`), at the BSDFs'
            current parameters: the children's weights at their parents, the local terms
            at the level's hits (`scales`: `_shade`'s)."""
            parents = [(traced.si, traced.shader, traced.valid)]
            parents += [(level.si, level.bsdf, level.valid) for level in traced.tree[:-1]]
            levels = []
            for level, (si, bsdf, active) in zip(traced.tree, parents, strict=True):
                weights = [weight for _, weight, _ in self._deltas(si, bsdf, active)]
                link = [(weight, keep, position)
                        for weight, (keep, position) in zip(weights, level.link, strict=True)]
                local = level.emitted
                if level.lights is not None:
                    local = local + self._shade(level.si, level.bsdf, level.lights, level.valid,
                                                scales)
                levels.append((link, local))
            return levels

    return TraceOnceIntegrator


_PER_SAMPLE = ("si", "valid", "emitted", "weight", "pos", "wavelengths")


def _per_sample(traces, leaf):
    """The first trace with its per-sample fields (and its lights') made from all the
    traces' by `leaf(values)` at each leaf (structs such as an interaction entered);
    lights missing from a trace are unlit ones. No filtered shadow rays."""
    def tree(values):
        struct = getattr(type(values[0]), "DRJIT_STRUCT", None)
        if struct is None:
            return leaf(values)
        out = type(values[0])()
        for name in struct:
            setattr(out, name, tree([getattr(v, name) for v in values]))
        return out

    unlit = (mi.Vector3f(0.0), mi.Bool(False), mi.Spectrum(0.0))
    lights = []
    for k in range(max(len(t.lights) for t in traces)):
        parts = [t.lights[k][:3] if k < len(t.lights) else unlit for t in traces]
        # The emitter's place: the same key scales it in every scene.
        index = next(t.lights[k][4] for t in traces if k < len(t.lights))
        lights.append(tuple(tree(list(p)) for p in zip(*parts, strict=True)) + (None, index))
    return traces[0]._replace(lights=lights, **{
        name: tree([getattr(t, name) for t in traces]) for name in _PER_SAMPLE})


def _entries(value) -> list:
    """The entries of a Dr.Jit value of width 1 (reading a literal launches no kernel)."""
    return [value[0]] if dr.depth_v(value) == 1 else [c[0] for c in value]


def _read(scene) -> tuple[str, ...] | None:
    """The fields of an interaction that the scene's BSDFs read (`INTERACTION`, which
    lumo's BSDFs declare), or None (all) where a BSDF does not say."""
    read = set()
    for bsdf in scene_bsdfs(scene):
        fields = interaction_fields(bsdf)
        if fields is None:
            return None
        read.update(fields)
    return tuple(sorted(read))


def _shader(scene, bsdf, valid):
    """The BSDF that `shade` calls at the first hits `bsdf` (per sample): the one
    instance where a single BSDF covers every valid sample, called directly; else the
    pointers. A call through the pointers traces every live BSDF (each scene's, each
    earlier fit's); a direct call traces one."""
    # Opaque: a pointer as a literal would compile a kernel per instance.
    hit = [b for b in scene_bsdfs(scene) if dr.any(valid & (bsdf == dr.opaque(mi.BSDFPtr, b)))]
    return hit[0] if len(hit) == 1 else bsdf
