"""The passes through a scene's integrator: copies of the steps of Mitsuba's
`ADIntegrator.render` and `render_forward`, with the camera samples drawn by a sampler
given (`render_drawn_by`, `forward_pass`), a cached trace shaded with its tangents
(`shade_forward`), one image by whichever applies (`image`), and their count
(`Passes`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import cast

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.errors import SceneError
from lumo.plugins.protocol import TraceOnce, seeded
from lumo.render.film import develop, develop_with_tangents, let_go, splat

__all__ = ["Passes", "differentiable", "forward_pass", "image", "own_sampler",
           "render_drawn_by", "shade_forward"]


@dataclasses.dataclass
class Passes:
    """The passes through the integrator a renderer's parts have made, per target: a
    primal render, a reverse pass, or a forward pass that gives the image and every
    tangent at once; shading cached hits counts as one too."""

    count: int = 0


def differentiable(scene: mi.Scene, *, any_integrator: bool = False, file=None):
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


def image(scene: mi.Scene, seed, spp: int, traced=None,
          sampler: mi.Sampler | None = None) -> np.ndarray:
    """The scene's image `(height, width, channels)`: `traced` (a cached trace) shaded;
    else in full, its camera samples drawn by `sampler` (`render_drawn_by`), or, None,
    by the scene's own (`mi.render`), `spp` per pixel."""
    if traced is not None:
        with dr.suspend_grad():
            L = cast(TraceOnce, scene.integrator()).shade(scene, traced)
            developed = develop(scene, L, traced)
    elif sampler is not None:
        developed = render_drawn_by(scene, seed, spp, sampler)
    else:
        developed = mi.render(scene, spp=spp, seed=seed)
        let_go(scene.sensors()[0].film())  # the image keeps what it read
    return np.asarray(developed, dtype=np.float32)


def render_drawn_by(scene: mi.Scene, seed, spp: int, sampler: mi.Sampler) -> mi.TensorXf:
    """A full render of `scene` whose camera samples `sampler` draws: the steps of
    Mitsuba's `ADIntegrator.render`, with the sampler given."""
    integrator = differentiable(scene)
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


def forward_pass(scene: mi.Scene, leaves, seed: int, spp: int,
                 sampler: mi.Sampler | None = None):
    """`develop_with_tangents` of a full render of `scene`, whose camera samples
    `sampler` draws (None: the sensor's).

    The steps of Mitsuba's `ADIntegrator.render_forward`, once for all leaves: the
    rays are generated without gradients, the integrator's `sample` runs with the
    leaves attached, one forward traversal per leaf (keeping the graph's edges) gives
    the samples' `d L / d leaf`, and one splat develops the radiance and the tangents.
    """
    integrator = differentiable(scene)
    sensor = scene.sensors()[0]
    with dr.suspend_grad():
        sampler, spp = seeded(sensor, seed, spp, sampler)
        ray, weight, pos = integrator.sample_rays(scene, sensor, sampler)
    with dr.resume_grad():
        L, valid, _, _ = integrator.sample(mode=dr.ADMode.Forward, scene=scene,
                                           sampler=sampler, ray=ray, active=mi.Bool(True))
        return develop_with_tangents(sensor.film(), L, leaves, valid, weight, pos,
                                     ray.wavelengths, spp)


def shade_forward(scene: mi.Scene, traced, leaves, capacities=None):
    """`(developed, counts)`: `develop_with_tangents` from the cached trace, the BSDFs
    alone attached, and the counts of a tree traced anew in buffers of `capacities`
    (`lumo_whitted.shade_within`; None without)."""
    with dr.resume_grad():
        L, counts = cast(TraceOnce, scene.integrator()).shade_within(scene, traced, capacities)
        return develop_with_tangents(scene.sensors()[0].film(), L, leaves, traced.valid,
                                     traced.weight, traced.pos, traced.wavelengths,
                                     traced.spp), counts
