"""`lumo_whitted`: deterministic ray tracing in the manner of Whitted (1980) and Hall (1983).

At every surface a ray hits, the local terms

    I = I_a K_a + sum_i S_i f_i I_p,i f(V, L_i) |N.L_i|

sum over *every* emitter (no random choice among lights): point, spot and directional
lights are evaluated exactly with a ray-traced shadow factor `S_i`; area lights are
sampled once per camera sample (emitter sampling, soft shadows). `f` is the BSDF's
smooth part, so a light on the far side of a transmissive surface gives its diffuse
transmission and transmitted highlight. Emitters and the background seen directly are
added. Then the recursion, `+ I_s K_s' + I_t K_t'`: at a surface with delta components
(`lumo_hall`'s mirror ray `S` and refracted ray `T`, `lumo_blend`'s unbent ray, Mitsuba's
own `dielectric`, `conductor`, ...) the integrator asks the BSDF for each delta
direction and its weight, and traces both, deterministically, to `max_depth`. Under
total internal reflection `lumo_hall` gives all to the mirror ray.

The directions stay attached to the parameters they depend on (`eta`), and Dr.Jit
differentiates `scene.ray_intersect` with respect to the ray: the image is
differentiable in `eta` through where the refracted rays land, which Mitsuba's own
integrators, which detach sampled directions, cannot give.

Shadow rays: an opaque blocker blocks; a blocker with a `transmittance` attribute
(`lumo_hall`: `K_t'`; `lumo_blend`: `t`) filters the light by it without bending it,
as Hall assumes. Properties:

    ambient       RGB   the ambient intensity I_a (default 0); K_a comes from the BSDF's
                        `ka` attribute (0 where it has none)
    exposure      float a scale on the whole image (default 1): a camera's exposure
    white_balance RGB   gains on the image's channels (default 1)
    shadows       bool  trace shadow rays (default true)
    hide_emitters bool  do not show emitters seen directly by the camera (default false)
    max_depth     int   the longest branch of the ray tree, in segments, as in
                        Mitsuba's integrators (default 6): 1 shows the emitters seen
                        directly, 2 adds the local terms at the first hit, each more
                        follows S and T once more; -1 (unbounded) is refused, since
                        the tree branches
    max_blockers  int   the transmissive surfaces a shadow ray may cross; one that
                        meets more counts as blocked (default 4)

Cost: a scene with no delta component anywhere traces no secondary ray and runs the
single-kernel direct-lighting pass of an opaque scene (decided per render from the
shapes' BSDF flags, as are filtered shadow rays, which need a transmissive surface).
Otherwise the tree is traced breadth first, one level at a time: each level's
surviving rays are compacted (`dr.compress`) before they are traced, so a level costs
what its live rays cost; or, for a frozen pass (`shade_within`), laid out in a buffer
of a given size, so that no size depends on `eta`.

It derives from Mitsuba's `ADIntegrator`, so `mi.render(scene, params)` differentiates
it in forward and reverse mode. `mi.traverse` gives `integrator.ambient`,
`integrator.exposure` and `integrator.white_balance` (`IMAGE`; `integrator` is its id
where the scene gives none): a fit of them traces once too.

For fits it implements `lumo.plugins.protocol.TraceOnce` through its base
(`lumo.plugins._trace_once`), from the parts of the recursion written here:
`schedule_trace(scene, sensor, seed, spp, sampler)` (then `dr.eval()` and
`finish_trace`) and `shade(scene, traced)` split a render in two: what no BSDF
parameter moves (camera samples, first hits, light directions and radiance, the shadow
rays' blockers and crossings) traced once, and the rest evaluated at the BSDFs' current
parameters (with the tree of mirror and refracted rays traced once too where no fitted
parameter bends them, else anew). `lumo.Renderer` uses them; the image is the one
`sample` gives.
"""

from __future__ import annotations

from typing import cast

import drjit as dr
import mitsuba as mi

from lumo.plugins._trace_once import Level, base, concat
from lumo.plugins.scene import occluders, scene_flags

_DELTA = (mi.BSDFFlags.DeltaReflection, mi.BSDFFlags.DeltaTransmission)
# The emitters whose radiance is one parameter times what it is at 1, by class name, and
# that parameter (`mi.traverse` names): a fit of it traces them once (`schedule_trace`).
SCALED = {"PointLight": "intensity.value", "SpotLight": "intensity.value",
          "DirectionalEmitter": "irradiance.value"}
# The emitters whose light at a point follows from parameters that place or turn them,
# by class name, and those parameters (a directional light's direction and a spot
# light's position: lumo's own keys of their `to_world`,
# `lumo.render.values.TRANSFORMED`): a fit of them traces the rest once and lights
# the cached hits anew at each shading (`schedule_trace`'s `moved`), shadow rays
# included. Their `sample_direction` draws nothing from its sample.
MOVED = {"PointLight": ("position",), "DirectionalEmitter": ("theta", "phi"),
         "SpotLight": ("position",)}
# The integrator's parameters (`mi.traverse` names, `integrator.<name>`) that a fit
# traces once with: they act at shading alone.
IMAGE = ("ambient", "exposure", "white_balance")


class WhittedIntegrator(base()):  # type: ignore[misc]  # a base built per Mitsuba variant
    SCALED = SCALED
    MOVED = MOVED
    IMAGE = IMAGE

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        if self.max_depth == 0xFFFFFFFF:
            raise ValueError("lumo_whitted: 'max_depth' must be >= 0: the ray tree branches "
                             "at every transmissive surface, so it cannot be unbounded")
        ambient = props.get("ambient", 0.0)
        if isinstance(ambient, float | int):
            ambient = float(ambient)
        self.ambient = mi.Color3f(ambient)
        # Literals (1 where not given, which multiplies nothing): a frozen pass that
        # does not fit them reads no variable it was not given.
        # `Properties.get` is typed `object`: a number property is a float or an int.
        self.exposure = mi.Float(float(cast(float, props.get("exposure", 1.0))))
        balance = props.get("white_balance", 1.0)
        self.white_balance = mi.Color3f(float(balance) if isinstance(balance, float | int)
                                        else balance)
        dr.make_opaque(self.ambient)  # scenes that differ in it share their kernels
        if not self.id():  # `integrator.exposure`, ..., in a scene loaded from XML too
            self.set_id("integrator")
        # `TraceOnce.ambient_on`: decided at load, and on once the ambient is written
        # (`parameters_changed`).
        self.ambient_on = bool(dr.any(dr.max(self.ambient) > 0))
        self.shadows = bool(props.get("shadows", True))
        self.hide_emitters = bool(props.get("hide_emitters", False))
        self.max_blockers = int(cast(int, props.get("max_blockers", 4)))
        if self.max_blockers < 0:
            raise ValueError(f"lumo_whitted: 'max_blockers' must be >= 0, "
                             f"got {self.max_blockers}")

    def traverse(self, callback):
        for name in IMAGE:
            callback.put(name, getattr(self, name), mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys=()):
        # A written ambient (a fit's) is on: its derivative at 0 is not.
        self.ambient_on |= "ambient" in keys or not keys

    def _image(self, L):
        """`L` with the image's exposure and white balance."""
        return L * (self.exposure * self.white_balance)

    def _rays(self, scene):
        """`(traces, (filtered, tested))`: whether the scene needs mirror or refracted
        rays, whether shadow rays are filtered through transmissive surfaces, and
        whether they are traced at all (only where an occluder can be)."""
        traces, transmits = scene_flags(scene)
        filtered = self.shadows and transmits
        return traces, (filtered, self.shadows and not filtered and occluders(scene))

    def sample(self, mode, scene, sampler, ray, active=True, **kwargs):
        traces, filters = self._rays(scene)
        ray = mi.Ray3f(ray)
        si = scene.ray_intersect(ray, active)
        valid = si.is_valid()
        L = mi.Spectrum(0.0)

        # ---------------------- Emitters seen directly ----------------------
        if not self.hide_emitters and self.max_depth >= 1:
            L += si.emitter(scene, active).eval(si, active)

        # ------------------- Local terms at the first hit -------------------
        bsdf = si.bsdf(ray)
        if self.max_depth >= 2:
            L += self._local(scene, si, bsdf, sampler.next_2d, active & valid, filters)

        # ---------------------------- The ray tree --------------------------
        if traces and self.max_depth >= 2:
            # Computed in the first level's launch rather than traced again at the end.
            dr.schedule(L, valid)
            L += self._ray_tree(scene, self._draws(sampler), si, bsdf, active & valid,
                                filters)
        return self._image(L), valid, [], None

    # ------------------------------------------------------------------ local terms
    def _local(self, scene, si, bsdf, next_2d, active, filters):
        """Ambient plus every emitter's direct light at `si`; `next_2d(mask)` gives the
        emitters' samples."""
        return self._shade(si, bsdf, self._lights(scene, si, bsdf, next_2d, active, filters),
                           active)

    def _lights(self, scene, si, bsdf, next_2d, active, filters, moved=()):
        """Per emitter, what the light brings to `si` before the BSDF: `(wo, ok,
        radiance, crossings, index)`, the direction to it in the local frame, whether it
        is lit (and not blocked by an opaque surface), its radiance, the transmissive
        surfaces the shadow ray crosses (`_crossings`; None without filtered shadows)
        and the emitter's place in `scene.emitters()`; for an emitter of `moved`
        (indices), lit anew at shading (`_relit`), `(None, lit, None, None, index)`.
        `filters` is `(filtered, tested)` from `_rays`. None of it depends on a BSDF
        parameter: the shadow factor through the crossings is `_factor`'s."""
        lit = active & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
        lights = []
        for index, emitter in enumerate(scene.emitters()):
            sample = next_2d(lit)  # drawn for every emitter, as `sample` draws it
            lights.append((None, lit, None, None, index) if index in moved else
                          self._light(scene, emitter, index, si, sample, lit, filters))
        return lights

    def _light(self, scene, emitter, index, si, sample, lit, filters):
        """What `emitter` (`scene.emitters()[index]`) brings to `si` where `lit`, its
        sample `sample`: an entry of `_lights`."""
        filtered, tested = filters
        ds, radiance = emitter.sample_direction(si, sample, lit)
        ok = lit & (ds.pdf > 0)
        crossings = None
        if filtered:
            crossings = self._crossings(scene, si, ds.p, ok)
        elif tested:
            ok &= ~scene.ray_test(si.spawn_ray_to(ds.p), ok)
        return si.to_local(ds.d), ok, radiance, crossings, index

    def _relit(self, scene, traced):
        """`traced.lights` with the lights of the emitters `traced.moved` made anew at
        the cached first hits, at the values the scene holds (attached to them): a trace
        keeps `(None, lit, None, None, index)` for them."""
        if not traced.moved:
            return traced.lights
        emitters = scene.emitters()
        return [self._light(scene, emitters[index], index, traced.si, mi.Point2f(0.5), lit,
                            traced.filters) if index in traced.moved else
                (wo, lit, radiance, crossings, index)
                for wo, lit, radiance, crossings, index in traced.lights]

    def _shade(self, si, bsdf, lights, active, scales=None):
        """`I_a K_a + sum_i S_i I_i f(V, L_i) |N.L_i|` from the lights of `_lights`, the
        radiance of the emitters in `scales` (index -> factor) times its factor."""
        L = mi.Spectrum(0.0)
        if self.ambient_on:
            k_a = bsdf.eval_attribute_3("ka", si, active)
            L += dr.select(active, self.ambient * k_a, 0.0)
        ctx = mi.BSDFContext()
        for wo, ok, radiance, crossings, index in lights:
            if scales and index in scales:
                radiance = radiance * scales[index]
            if crossings is not None:
                radiance = radiance * self._factor(crossings)
            f = bsdf.eval(ctx, si, wo, ok)
            L += dr.select(ok, f * radiance, 0.0)
        return L

    def _crossings(self, scene, si, target, active):
        """The surfaces a shadow ray from `si` to the point `target` meets, going on
        straight through the transmissive ones: `(hits, beyond)`, per crossing
        `(hit, bsdf, blocked)`, and where it meets more than `max_blockers` of them."""
        hits = []
        ray = si.spawn_ray_to(target)
        for crossing in range(self.max_blockers + 1):
            hit = scene.ray_intersect(ray, active)
            blocked = active & hit.is_valid()
            if crossing == self.max_blockers:
                return hits, blocked
            bsdf = hit.bsdf(ray)
            hits.append((hit, bsdf, blocked))
            active = blocked & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Transmission)
            ray = hit.spawn_ray_to(target)
        return hits, mi.Bool(False)

    def _factor(self, crossings):
        """The shadow factor through `_crossings`: the product of the `transmittance`
        of the surfaces crossed (0 for an opaque one), 0 past `max_blockers` of them."""
        hits, beyond = crossings
        factor = mi.Float(1.0)
        for hit, bsdf, blocked in hits:
            passes = bsdf.eval_attribute_1("transmittance", hit, blocked)
            factor = dr.select(blocked, factor * passes, factor)
        return dr.select(beyond, 0.0, factor)

    # --------------------------------------------------------------------- the tree
    def _deltas(self, si, bsdf, active):
        """Per delta component (`_DELTA`), at each hit: `(bs, weight, on)`, the BSDF's
        sample of it, its weight, and whether the BSDF has it there."""
        out = []
        for flag in _DELTA:
            ctx = mi.BSDFContext(mi.TransportMode.Radiance, +flag)
            on = active & mi.has_flag(bsdf.flags(), flag)
            bs, weight = bsdf.sample(ctx, si, mi.Float(0.5), mi.Point2f(0.5), on)
            out.append((bs, weight, on))
        return out

    def _children(self, si, bsdf, index, active, prune=True, capacity=None):
        """The delta rays leaving each hit of a level.

        Returns:
            `(link, ray, index, live, count)`: `link`, one `(weight, keep, position)`
            per delta component, each an array over the parents: the BSDF's weight of
            the child, whether it is traced, and its position among the traced
            children; `ray` the traced children, compacted, `index` their camera
            samples. With `capacity`, the children are laid out in that many places in
            any order, instead of compacted to their number, so that the level's size
            is the same at every `eta`: `live` says which places hold one, and `count`
            (UInt32) how many there are, which may exceed the capacity (those past it
            are not traced); else `live` is True and `count` None. `prune`: a child of
            weight 0 is not traced where the weight carries no derivative.
        """
        weights, keeps, origins, directions = [], [], [], []
        for bs, weight, on in self._deltas(si, bsdf, active):
            keep = on & (bs.pdf > 0)
            if prune and not dr.grad_enabled(weight):
                # A child of weight 0 adds nothing; where the weight is attached it
                # still carries a derivative, and is traced.
                keep &= dr.any(weight > 0)
            child = si.spawn_ray(si.to_world(bs.wo))
            weights.append(weight)
            keeps.append(keep)
            origins.append(child.o)
            directions.append(child.d)
        parents = dr.width(keeps[0])
        keep = concat(*keeps)
        o, d, index = concat(*origins), concat(*directions), concat(index, index)
        # Scheduled, so that the compaction's launch computes them with this level
        # instead of a later kernel tracing the level again.
        dr.schedule(o, d, index, weights)
        if capacity is None:
            # A traced child's place among the compacted ones: the traced ones before it.
            position = dr.prefix_sum(dr.select(keep, mi.UInt32(1), mi.UInt32(0)))
            dr.schedule(position)
            selected = dr.compress(keep)
            live, count = True, None
        else:
            # Each child claims a place (a prefix sum would record a frozen pass again
            # at every call, a compaction's size is read on the host).
            counter = dr.zeros(mi.UInt32, 1)
            position = dr.scatter_inc(counter, mi.UInt32(0), keep)
            dr.eval(position)  # a claim is read by one kernel only: evaluated at once
            keep &= position < capacity
            selected = dr.zeros(mi.UInt32, capacity)
            dr.scatter(selected, dr.arange(mi.UInt32, 2 * parents), position, keep)
            count = dr.gather(mi.UInt32, counter, mi.UInt32(0))
            live = dr.arange(mi.UInt32, capacity) < count
        part = [dr.arange(mi.UInt32, parents) + dr.opaque(mi.UInt32, k * parents)
                for k in range(len(_DELTA))]
        positions = [dr.gather(mi.UInt32, position, p) for p in part]
        if capacity is not None:  # less those past the capacity
            keeps = [dr.gather(mi.Bool, keep, p) for p in part]
        ray = mi.Ray3f(dr.gather(mi.Point3f, o, selected, live),
                       dr.gather(mi.Vector3f, d, selected, live))
        link = list(zip(weights, keeps, positions, strict=True))
        return link, ray, dr.gather(mi.UInt32, index, selected, live), live, count

    def _draws(self, sampler):
        """The emitter samples of the tree's levels, one per camera sample and level
        that shades (the camera sample's own stream: the draws `sample` makes)."""
        return tuple(sampler.next_2d() for _ in range(max(self.max_depth - 2, 0)))

    def _tree(self, scene, draws, si, bsdf, active, filters, cached=False,
              capacities=None, prune=None):
        """The levels of the tree of delta rays below the hits `si`, breadth first, and
        with `capacities` their counts (`shade_within`; else None).

        Per level: `(link, local)`, the links from its parents (`_children`) and its
        local terms' radiance; or, `cached`, a `Level`: the links without the weights
        and, in place of the radiance, what gives it at any BSDF parameters that bend
        no ray (the hits, their emitted radiance and their lights), all children of
        weight 0 traced too (their lights are the scene's at its values: a cached tree's
        are scaled when shaded, `_cached_levels`). `draws`: `_draws`'; `prune`:
        `_children`'s (default: not `cached`).
        """
        prune = not cached if prune is None else prune
        index = dr.arange(mi.UInt32, dr.width(si.p))
        levels, counts = [], []
        for depth in range(1, self.max_depth):
            capacity = None
            if capacities is not None:
                if depth > len(capacities):  # past the levels given: their rays counted
                    counts.append(self._wanted(si, bsdf, active))
                    break
                capacity = capacities[depth - 1]
            link, ray, index, live, count = self._children(
                si, bsdf, index, active, prune=prune, capacity=capacity)
            if count is None and dr.width(index) == 0:
                break
            if count is not None:
                counts.append(count)
            si = scene.ray_intersect(ray, live)
            bsdf = si.bsdf(ray)
            emitted = si.emitter(scene).eval(si)
            shade = depth + 1 < self.max_depth
            lights = None
            if shade:
                def next_2d(_mask, u=draws[depth - 1], index=index):
                    return dr.gather(mi.Point2f, u, index)

                lights = self._lights(scene, si, bsdf, next_2d, si.is_valid(), filters)
            if cached:
                level = Level([(keep, position) for _, keep, position in link], si, bsdf,
                               si.is_valid(), emitted, lights)
                # Evaluated with the next level's compaction launch.
                dr.schedule(level)
                levels.append(level)
            else:
                local = emitted
                if shade:
                    local += self._shade(si, bsdf, lights, si.is_valid())
                # Computed in the next level's compaction launch, all channels together.
                dr.schedule(local)
                levels.append((link, local))
            if not shade:
                break
            active = si.is_valid()
        return levels, (None if capacities is None else
                        concat(*counts) if counts else dr.zeros(mi.UInt32, 1))

    def _wanted(self, si, bsdf, active):
        """How many delta rays would leave the hits `si` (UInt32)."""
        count = dr.zeros(mi.UInt32, 1)
        for bs, _, on in self._deltas(si, bsdf, active):
            dr.scatter_add(count, mi.UInt32(1), mi.UInt32(0), on & (bs.pdf > 0))
        return count

    def _ray_tree(self, scene, draws, si, bsdf, active, filters):
        """`I_s K_s' + I_t K_t'` for every camera sample: the radiance its delta rays
        bring, recursively (the tree traced now, `_tree`, and summed, `_sum_tree`)."""
        return self._sum_tree(self._tree(scene, draws, si, bsdf, active, filters)[0])

    @staticmethod
    def _sum_tree(levels):
        """The radiance each camera sample receives from its tree of delta rays, from
        the levels `(link, local)` of `_tree` (or `_cached_levels`): summed from the
        deepest level up, `I = local + sum w I_child`, by gathers alone (the
        forward-mode derivative of a gather is a gather; a scatter into the radiance
        would not survive forward mode over the kept graph)."""
        below = None  # the radiance each ray of the level above receives from its children
        for link, local in reversed(levels):
            radiance = local if below is None else local + below
            # Evaluated before the gathers read it: a gather evaluates its source one
            # channel at a time, in a kernel each that computes the whole level.
            dr.eval(radiance)
            below = mi.Spectrum(0.0)
            for weight, keep, position in link:
                below += dr.select(keep, weight * _gather(radiance, position, keep), 0.0)
        return mi.Spectrum(0.0) if below is None else below

    def to_string(self):
        return (f"WhittedIntegrator[ambient={self.ambient}, exposure={self.exposure}, "
                f"white_balance={self.white_balance}, shadows={self.shadows}, "
                f"max_depth={self.max_depth}, max_blockers={self.max_blockers}]")


class _GatherSpectrum(dr.CustomOp):
    """`dr.gather(mi.Spectrum, source, index, active)` whose derivative evaluates the
    source's tangent (or gathers the output's gradient) all channels at once: Dr.Jit's
    own gather evaluates an unevaluated source one channel at a time, and in forward
    mode the tangent of a level's radiance is unevaluated when the gather is reached,
    so each channel would cost a kernel that recomputes the level's derivative."""

    def eval(self, source, index, active):
        self.index, self.active, self.width = index, active, dr.width(source)
        return dr.gather(mi.Spectrum, source, index, active)

    def forward(self):
        tangent = mi.Spectrum(self.grad_in("source"))
        dr.eval(tangent)
        self.set_grad_out(dr.gather(mi.Spectrum, tangent, self.index, self.active))

    def backward(self):
        gradient = dr.zeros(mi.Spectrum, self.width)
        dr.scatter_add(gradient, self.grad_out(), self.index, self.active)
        self.set_grad_in("source", gradient)

    def name(self):
        return "gather_spectrum"


def _gather(source, index, active):
    """The children's radiance read by their parents (`_GatherSpectrum` where `source`
    carries derivatives)."""
    if dr.grad_enabled(source):
        return dr.custom(_GatherSpectrum, source, index, active)
    return dr.gather(mi.Spectrum, source, index, active)


mi.register_integrator("lumo_whitted", lambda props: WhittedIntegrator(props))
