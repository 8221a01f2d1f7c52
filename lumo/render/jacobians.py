"""The passes that give one target's image and its Jacobian over the fitted components,
and their freezing (`JacobianPasses`): the cached trace shaded with every component
attached, recorded with `dr.freeze` where the BSDFs are called through pointers and
replayed from then on; a pass per component where the BSDFs' calls are isolated from
the fitted values' edges; a full forward render where the scene is not traced once;
and the integrator's own `render_forward` for Mitsuba's integrators."""

from __future__ import annotations

import weakref
from typing import cast

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.plugins.protocol import TraceOnce, seeded
from lumo.render.arrays import detached, frozen_call, isolated, unrecordable
from lumo.render.film import develop_tangents, let_go, split_channels
from lumo.render.passes import Passes, forward_pass, shade_forward
from lumo.render.traces import Traces
from lumo.render.values import SceneValues

__all__ = ["JacobianPasses"]


class JacobianPasses:
    """Per target, the pass that gives its image and Jacobian at a parameter vector.

    Arguments:
        traces: the targets' cached traces (`Traces`), and their trees' capacities.
        values: the fitted values in the scenes (`SceneValues`).
        passes: the count of passes through the integrator, added to by each.
        spp, sampler: the renderer's own samples per pixel and the sampler that draws
            them (None: each scene's own).
        freeze: record a traced-once scene's pass (`dr.freeze`) where its BSDFs are
            called through pointers, and replay it at every later parameter vector.

    `frozen`: the recorded passes, `(scene, capacities) ->` the frozen function.
    """

    def __init__(self, traces: Traces, values: SceneValues, passes: Passes, *, spp: int,
                 sampler: mi.Sampler | None, freeze: bool):
        self.traces = traces
        self.values = values
        self.passes = passes
        self.spp = spp
        self.sampler = sampler
        self.freeze = freeze
        self.frozen: dict[tuple, object] = {}  # (scene, capacities) -> its Jacobian pass
        self._one_by_one: set[int] = set()  # scenes whose tangents take a pass each
        self._unfrozen: set[int] = set()  # scenes whose Jacobian pass cannot be recorded

    def of(self, i: int, x: np.ndarray, seed) -> tuple[np.ndarray, np.ndarray]:
        """Scene `i`'s image and Jacobian over every component (0 for the components of
        other scenes) at `x`, from one pass (`Renderer.render_with_jacobian`)."""
        scene = self.traces.scenes[i]
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        traced = self.traces.of(i) if self.traces.traceable[i] else None
        frozen = (traced is not None and self.freeze and i not in self._unfrozen
                  and not isinstance(traced.shader, mi.BSDF))
        if traced is None and not isinstance(scene.integrator(), TraceOnce):
            developed = self._render_forward(i, x, seed)
        elif i in self._one_by_one:
            developed = self._tangents_one_by_one(i, x, seed, traced)
        else:
            try:
                if frozen:
                    assert traced is not None  # `frozen` shades a cached trace
                    while True:
                        developed, counts = frozen_call(
                            self._frozen_pass(i, self.traces.capacities(i)), values,
                            traced.packed(), scene, keep=self.values.replaced(i))
                        if counts is None or not self.traces.overflows(i, counts):
                            break
                        self.values.assign(values, only=i)
                        self.traces.grow(i)
                else:
                    developed = self._fused(i, values, seed, traced)
            except RuntimeError as exc:
                if frozen and unrecordable(exc):
                    # A BSDF that reads a fitted value on the host when it changes
                    # (roughplastic's `alpha`, for its transmittance table): the pass
                    # runs as it is, traced at every call.
                    self._unfrozen.add(i)
                    self.values.assign(values, only=i)
                    return self.of(i, x, seed)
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
        jacobian = np.zeros(image.shape + (self.values.size,), np.float32)
        jacobian[..., self.values.local[i]] = own
        return image, jacobian

    def _fused(self, i: int, values, seed, traced):
        """Scene `i`'s image and every tangent from one pass with every component
        attached (`develop_with_tangents`): the trace shaded, or rendered in full."""
        scene = self.traces.scenes[i]
        leaves = self.values.attach(values, i)
        if traced is not None:
            return shade_forward(scene, traced, leaves)[0]
        return forward_pass(scene, leaves, seed, self.spp, self.sampler)

    def _tangents_one_by_one(self, i: int, x: np.ndarray, seed, traced):
        """Scene `i`'s image and tangents from one pass per component, each with its
        tangent carried into the scene before the pass (`SceneValues.assign_tangent`):
        the trace shaded, or the camera samples of `seed` rendered."""
        scene = self.traces.scenes[i]
        # Traced once or not (`of`), the scene's integrator is a `TraceOnce`, and one of
        # Mitsuba's `ADIntegrator`s (`sample_rays`, `sample`), which its stubs lack.
        integrator = cast(TraceOnce, scene.integrator())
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
        self.passes.count += len(self.values.local[i]) - 1
        with dr.suspend_grad():
            return develop_tangents(sensor.film(), L, grads, valid, weight, pos,
                                    wavelengths, spp)

    def _render_forward(self, i: int, x: np.ndarray, seed) -> np.ndarray:
        """Scene `i`'s image and tangents, laid out as `develop_with_tangents` lays
        them, through its integrator's own `render_forward` (Mitsuba's integrators:
        `prb`'s replay of the paths, naive forward AD through `path` and `direct`): a
        primal render, then one forward render per component, whose key's value
        carries the tangent of that component alone."""
        scene = self.traces.scenes[i]
        # A `SamplingIntegrator`: `Renderer` refuses any other (`differentiable`).
        integrator = cast(mi.SamplingIntegrator, scene.integrator())
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        self.values.assign(values, only=i)
        with dr.suspend_grad():
            channels = [np.asarray(mi.render(scene, spp=self.spp, seed=seed))]
        for k in self.values.local[i]:
            self.values.assign_tangent(values, i, k)
            try:
                tangent = np.asarray(integrator.render_forward(
                    scene, params=self.values.params[i], seed=seed, spp=self.spp))
            except Exception as exc:
                if not detached(exc):
                    raise
                tangent = np.zeros_like(channels[0])  # no path of this draw meets it
            channels.append(tangent)
        self.values.assign(values, only=i)
        self.passes.count += len(self.values.local[i])
        return np.concatenate(channels, axis=-1)

    def _frozen_pass(self, i: int, capacities):
        """Scene `i`'s Jacobian pass from its cached trace, frozen: `(values, traced
        fields, scene) -> (developed, counts)` (`develop_with_tangents`; `counts` those
        of a tree traced anew in buffers of `capacities`, `shade_within`). The scene is
        an input, so that the BSDFs' other parameters are read, not baked in; the
        leaves are made inside, so that the fitted ones are derived from the values."""
        if (i, capacities) not in self.frozen:
            # Held weakly: a cycle renderer -> frozen function -> renderer would keep the
            # scenes alive past the fit, and a BSDF call traces every live BSDF.
            values, traced = weakref.ref(self.values), type(self.traces.of(i))

            def jacobian(x, fields, scene):
                leaves = values().attach(x, i)
                return shade_forward(scene, traced.unpacked(fields), leaves, capacities)

            self.frozen[i, capacities] = dr.freeze(jacobian)
        return self.frozen[i, capacities]
