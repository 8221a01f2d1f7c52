"""What a scene and a fit need: `lumo inspect SCENE [FIT.toml]`.

For each material: its plugin, the lobes it uses (those its BSDF declares,
`lumo.plugins.protocol.Lobe`; a lobe whose weight is zero and that no fitted parameter
touches is not needed), and the fitted parameters that belong to
it; for the scene: whether reflection or refraction recursion is needed (a delta or
transmissive BSDF), whether an occluder can exist (shadow rays), which share of the
pixels each material covers (traced at the pixel centres), whether a fit traces once
and keeps its sums in Dr.Jit, and whether shading calls the one material seen directly
(judged at the pixel centres; `lumo_whitted` decides from the camera samples).

Importing this module imports no JAX.
"""

from __future__ import annotations

import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.plugins.protocol import TraceOnce, bends, lobes
from lumo.plugins.scene import local_only, occluders, scene_bsdfs


@dataclasses.dataclass(frozen=True)
class Material:
    id: str
    plugin: str
    lobes: tuple[str, ...]
    unused_lobes: tuple[str, ...]
    fitted: tuple[str, ...]
    transmissive: bool
    delta: bool
    coverage: float  # share of the pixels whose centre ray sees this material first


@dataclasses.dataclass(frozen=True)
class Analysis:
    materials: tuple[Material, ...]
    recursion: bool
    shadows: bool
    emitters: tuple[str, ...]
    integrator: str
    resolution: tuple[int, int]
    fitted_coverage: float  # share of the pixels that some fitted material covers
    depth: int | None  # the ray depth the scene needs: 1 without secondary rays; None
    # where the integrator's is unbounded or unknown
    trace_once: str | None  # why a fit cannot trace once and reuse it; None if it can
    sums: str | None  # why a fit's step cannot keep its sums in Dr.Jit; None if it can
    texels: bool = False  # whether a fitted key is a bitmap's texels
    tree: bool = False  # whether a fit traces the mirror and refracted rays once too
    # Whether the integrator is Mitsuba's own, which renders every path in full (its
    # depth is its max_depth, every pixel takes part), not lumo's recursion.
    full_paths: bool = False

    def lines(self) -> list[str]:
        w, h = self.resolution
        depth = ("1 (camera rays and their direct light)" if self.depth == 1
                 else "unbounded or unknown (the integrator's)" if self.depth is None
                 else f"up to {self.depth} (the integrator's max_depth, {self.depth + 1})")
        paths = ("paths: the integrator's own, every bounce (interreflections included) "
                 f"to a depth of {depth}" if self.full_paths else
                 "recursion (mirror/refraction rays): "
                 + ("needed" if self.recursion else "not needed") + f"; ray depth {depth}")
        out = [f"integrator {self.integrator}, film {w}x{h}",
               f"emitters: {', '.join(self.emitters) or 'none'}",
               paths,
               f"shadow rays: {'needed' if self.shadows else 'not needed (no occluder)'}",
               "trace once, shade each step: "
               + (f"no ({self.trace_once})" if self.trace_once is not None
                  else "yes" if not self.recursion else
                  "the first hits, their shadow rays and the tree of mirror and refracted "
                  "rays (no fitted parameter bends them)" if self.tree else
                  "the first hits and their shadow rays; mirror and refracted rays anew")]
        if self.texels:
            out.append("a fit's step (texels): the residuals and their sparse Jacobian per "
                       "camera sample to the host, the normal equations through the "
                       "scalars' Schur complement (the texel block factorised, or by "
                       "conjugate gradients)" if self.trace_once is None else
                       f"a fit's step (texels): Adam only ({self.trace_once})")
        else:
            out.append("a fit's step: " + (
                "its sums in Dr.Jit (|r|^2, J^T r, J^T J; no image or Jacobian to the host)"
                if self.sums is None else f"images and Jacobians to the host ({self.sums})"))
        seen = [m.id for m in self.materials if m.coverage > 0]
        if len(seen) == 1:
            out.append(f"shading: calls {seen[0]} directly (the only material seen)")
        elif seen:
            out.append(f"shading: calls the BSDFs through per-sample pointers ({len(seen)} "
                       "materials seen)")
        for m in self.materials:
            unused = f"; not needed: {', '.join(m.unused_lobes)}" if m.unused_lobes else ""
            fitted = f"; fitted: {', '.join(m.fitted)}" if m.fitted else ""
            out.append(f"material {m.id} ({m.plugin}): lobes {', '.join(m.lobes) or 'none'}"
                       f"{unused}{fitted}; covers {100 * m.coverage:.1f}% of the pixels")
        if any(m.fitted for m in self.materials):
            covered = f"{100 * self.fitted_coverage:.1f}%"
            out.append(f"pixels taking part: all (a path from any pixel may meet a fitted "
                       f"material); seen first by fitted materials: {covered}"
                       if self.full_paths else f"pixels covered by fitted materials: {covered}")
        return out


def fitted_property(scene: mi.Scene, params: mi.SceneParameters,
                    key: str) -> tuple[mi.BSDF, str] | None:
    """The BSDF that the fitted `key` belongs to, and the key as that BSDF's own
    `mi.traverse` names it: for its property, the key's last part (`ks`); for a texture's
    value (`mat.reflectance.value`, Mitsuba's BSDFs' texture-valued properties), the rest
    of the key after the scene's BSDF named by its first part (`reflectance.value`), or
    after the shape it names where the BSDF is inline in the shape
    (`ball.bsdf.reflectance.value`). None for anything else (a light, a shape, a light's
    direction: `lumo.render.values.TRANSFORMED`)."""
    if key not in params:
        return None
    owner = params.properties[key][2]
    if isinstance(owner, mi.BSDF):
        return owner, key.rsplit(".", 1)[-1]
    if isinstance(owner, mi.Texture):
        name, _, rest = key.partition(".")
        named = next((b for b in scene_bsdfs(scene) if b.id() == name), None)
        if named is not None:
            return named, rest
        shape = next((s for s in scene.shapes() if s.id() == name), None)
        if shape is not None and rest.startswith("bsdf."):
            return shape.bsdf(), rest.removeprefix("bsdf.")
    return None


def fitted_bsdf(scene: mi.Scene, params: mi.SceneParameters, key: str):
    """The BSDF that the fitted `key` belongs to (`fitted_property`), or None."""
    found = fitted_property(scene, params, key)
    return None if found is None else found[0]


def scaled_light(scene: mi.Scene, key: str) -> tuple[int, str] | None:
    """`(index, name)` where `key` is the parameter `name` that scales the radiance of
    the emitter `scene.emitters()[index]` (a point or spot light's intensity, a
    directional light's irradiance: `lumo_whitted`'s `SCALED`), else None."""
    scaled = getattr(scene.integrator(), "SCALED", {})
    emitter_id, _, name = key.partition(".")
    for index, emitter in enumerate(scene.emitters()):
        if emitter.id() == emitter_id and scaled.get(_kind(emitter)) == name:
            return index, name
    return None


def moved_light(scene: mi.Scene, key: str) -> int | None:
    """The index in `scene.emitters()` of the emitter that `key` places or turns (a
    point light's position, a directional light's `theta` and `phi`: `lumo_whitted`'s
    `MOVED`), else None."""
    moved = getattr(scene.integrator(), "MOVED", {})
    emitter_id, _, name = key.partition(".")
    for index, emitter in enumerate(scene.emitters()):
        if emitter.id() == emitter_id and name in moved.get(_kind(emitter), ()):
            return index
    return None


def image_scale(scene: mi.Scene, params: mi.SceneParameters, key: str) -> bool:
    """Whether `key` is one of the integrator's parameters that act at shading alone
    (`lumo_whitted`'s `IMAGE`: the ambient term, the exposure, the white balance)."""
    integrator = scene.integrator()
    return (key in params and params.properties[key][2] is integrator
            and key.rpartition(".")[2] in getattr(integrator, "IMAGE", ()))


def trace_once(scene: mi.Scene, fitted_keys=(), params=None) -> str | None:
    """Why a fit of `fitted_keys` cannot trace `scene` once and shade the cached hits
    at every step, or None if it can: the integrator must split trace from shade
    (`lumo_whitted`; it traces the mirror and refracted rays once too where no fitted
    key bends them, `fixed_tree`, else anew each time), and every fitted key must
    belong to a BSDF, scale a light (`scaled_light`), place one (`moved_light`:
    shading lights the cached hits anew, shadow rays included) or be the integrator's
    own (`image_scale`).
    `params`: the scene's `mi.traverse`, where the caller has it."""
    integrator = scene.integrator()
    if not isinstance(integrator, TraceOnce):
        return f"the integrator {_kind(integrator)} cannot split trace from shade"
    params = mi.traverse(scene) if params is None else params
    for key in fitted_keys:
        if (key in params and fitted_bsdf(scene, params, key) is None
                and scaled_light(scene, key) is None and moved_light(scene, key) is None
                and not image_scale(scene, params, key)):
            return f"'{key}' is not a BSDF's parameter: it can move rays or lights"
    return None


def fixed_tree(scene: mi.Scene, fitted_keys, params) -> bool:
    """Whether no fitted key (each a BSDF's or a light's, `trace_once`) can move a
    mirror or refracted ray (`lumo.plugins.protocol.bends`) or the lights of their hits
    (a light's position): a fit then traces their tree once. `params`: the scene's
    `mi.traverse`."""
    for key in fitted_keys:
        found = fitted_property(scene, params, key)
        if found is None:
            if scaled_light(scene, key) is not None or image_scale(scene, params, key):
                continue  # a light's intensity, the image's scale: they move no ray
            return False
        bsdf, relative = found
        if bends(bsdf, relative.split(".")[0]):  # the property (`eta` of `eta.value`)
            return False
    return True


def pixel_means(scene: mi.Scene) -> str | None:
    """Why the scene's pixels are not the means of their own camera samples (which a
    fit's sums in Dr.Jit assume), or None if they are: an RGB film with a box filter."""
    film = scene.sensors()[0].film()
    if not film.rfilter().is_box_filter():
        return (f"the film's filter is {_kind(film.rfilter())}, not a box: a pixel is not "
                "the mean of its own samples")
    if not mi.is_rgb or mi.has_flag(film.flags(), mi.FilmFlags.Special):
        return f"the film is not an RGB one of variant {mi.variant()}"
    return None


def sample_reach(scene: mi.Scene) -> int:
    """How many pixels apart two pixels of the scene's film must be to share no camera
    sample (its reconstruction filter splats a sample into every pixel within its
    radius): 1 for a box filter, `ceil(2 radius)` for another."""
    rfilter = scene.sensors()[0].film().rfilter()
    return 1 if rfilter.is_box_filter() else max(1, math.ceil(2 * rfilter.radius()))


def _sums(scene: mi.Scene, trace: str | None) -> str | None:
    """Why a fit's step cannot keep its sums in Dr.Jit (`lumo.render.sums.ResidualSums`)."""
    if trace is not None:
        return "the fit does not trace once"
    return pixel_means(scene)


def _coverage(scene: mi.Scene, bsdfs) -> tuple[list[float], tuple[int, int]]:
    """Per BSDF, the share of the pixel-centre rays whose first hit has it."""
    sensor = scene.sensors()[0]
    w, h = (int(v) for v in sensor.film().size())
    j, i = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    film = mi.Point2f(((i + 0.5) / w).ravel(), ((j + 0.5) / h).ravel())
    with dr.suspend_grad():
        ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5))
        si = scene.ray_intersect(ray)
        hits = si.bsdf()
        # Opaque: a pointer as a literal would compile a kernel per instance.
        # (Dr.Jit's stub types `dr.count` as `object`; it returns an array here.)
        shares = [float(dr.count(si.is_valid() & (hits == dr.opaque(mi.BSDFPtr, b)))[0])  # type: ignore[index]
                  / (w * h) for b in bsdfs]
    return shares, (w, h)


def _kind(obj) -> str:
    """A plugin object's class name as Mitsuba prints it (`PointLight`, ...)."""
    return str(obj).split("[", 1)[0].strip() or type(obj).__name__


def _emitter(scene: mi.Scene, index: int, fitted_keys) -> str:
    """The emitter `scene.emitters()[index]` as the analysis names it, with its fitted
    parameters and how a fit traced once treats them."""
    emitter = scene.emitters()[index]
    fitted = []
    for key in fitted_keys:
        if moved_light(scene, key) == index:
            fitted.append(f"{key.partition('.')[2]} (lit anew at each step)")
        elif (scaled_light(scene, key) or (None,))[0] == index:
            fitted.append(f"{key.partition('.')[2]} (scales its light)")
    return f"{emitter.id() or '?'} ({_kind(emitter)}" + (
        f"; fitted: {', '.join(dict.fromkeys(fitted))})" if fitted else ")")


def analyse(scene: mi.Scene, fitted_keys=()) -> Analysis:
    """Analyse `scene`; `fitted_keys` are the `mi.traverse` keys a fit changes."""
    params = mi.traverse(scene)
    fitted_keys = tuple(fitted_keys)
    bsdfs = scene_bsdfs(scene)
    shares, resolution = _coverage(scene, bsdfs)
    materials = []
    found = [fitted_property(scene, params, key) for key in fitted_keys]
    for bsdf, share in zip(bsdfs, shares, strict=True):
        shape = next(s for s in scene.shapes() if s.bsdf() is bsdf)
        name = bsdf.id() or shape.id()
        plugin = type(bsdf).__name__ if hasattr(bsdf, "LOBES") else bsdf.class_name()
        # Its keys' prefix: its id, or, inline in its shape (with an id or not), the
        # shape's (`ball.bsdf.`).
        prefix = next((p for p in (f"{bsdf.id()}.", f"{shape.id()}.bsdf.")
                       if p != "." and any(k.startswith(p) for k in params.keys())),
                      f"{name}.")
        # The properties fitted, a texture's value (`reflectance.value`) by its property.
        fitted = tuple(f[1].removesuffix(".value").removesuffix(".data")
                       for f in found if f is not None and f[0] is bsdf)
        used: list[str] = []
        unused: list[str] = []
        for lobe in lobes(bsdf):
            weights = lobe.weights
            keys = [k for w in weights for k in (prefix + w, f"{prefix}{w}.value")
                    if k in params]
            values = [np.asarray(params[k]) for k in keys]
            # A weight the scene leaves at its default (not among the keys) is not 0.
            active = (any(w in fitted for w in weights) or not keys
                      or any(np.any(v != 0) for v in values))
            (used if active else unused).append(lobe.name)
        flags = bsdf.flags()
        materials.append(Material(
            id=name, plugin=plugin, lobes=tuple(used), unused_lobes=tuple(unused),
            fitted=fitted,
            transmissive=mi.has_flag(flags, mi.BSDFFlags.Transmission),
            delta=mi.has_flag(flags, mi.BSDFFlags.Delta),
            coverage=share,
        ))
    shadows = occluders(scene)
    fitted_coverage = sum(m.coverage for m in materials if m.fitted)
    full_paths = not isinstance(scene.integrator(), TraceOnce)
    recursion = full_paths or not local_only(scene)
    # Mitsuba stores an unbounded max_depth (-1) as 0xFFFFFFFF; a C++ integrator has none.
    max_depth = getattr(scene.integrator(), "max_depth", None)
    depth = 1 if not recursion else (
        None if max_depth is None or int(max_depth) >= 0xFFFFFFFF else int(max_depth) - 1)
    trace = trace_once(scene, fitted_keys, params)
    tree = trace is None and recursion and fixed_tree(scene, fitted_keys, params)
    return Analysis(
        materials=tuple(materials),
        recursion=recursion,
        depth=depth,
        trace_once=trace,
        sums=_sums(scene, trace),
        shadows=shadows,
        emitters=tuple(_emitter(scene, index, fitted_keys) for index in range(
            len(scene.emitters()))),
        integrator=_kind(scene.integrator()),
        resolution=resolution,
        fitted_coverage=fitted_coverage,
        texels=any(k in params and k.endswith(".data")
                   and isinstance(params.properties[k][2], mi.Texture) for k in fitted_keys),
        tree=tree,
        full_paths=full_paths,
    )
