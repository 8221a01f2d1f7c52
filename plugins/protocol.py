"""The contracts between lumo's plugins and the rest of lumo, declared before they are
implemented (the plugins implement them; `lumo.render` relies on them).

A BSDF may declare, as class attributes:

- `LOBES`: its lobes (`Lobe`), each with the properties that weight it and those that
  shape it. The analysis (`lumo inspect`) and the fit's diagnosis derive from them
  which lobes a scene uses and which parameters a zero weight leaves unidentified.
- `DOMAINS`: the values each numeric or colour property takes (`Domain`); the plugin
  refuses a scene property outside it, and a fit refuses bounds that leave it (and
  `lumo render` a `--set` value), as it does for Mitsuba's BSDFs (`BUILTIN_DOMAINS`).
- `INTERACTION`: the fields of a `mi.SurfaceInteraction3f` its methods read; a trace
  keeps only those (`kept_interaction`). A BSDF that does not declare it is given the
  whole interaction.
- `BENDS`: the properties that move the directions of its delta rays (`eta`); a fit
  of none of them traces the tree of mirror and refracted rays once (`bends`).

An integrator that splits tracing from shading (`TraceOnce`, `lumo_whitted`) lets a fit
trace what no BSDF parameter moves once (`Traced`) and shade it at every step.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Protocol, runtime_checkable

import drjit as dr
import mitsuba as mi


@dataclasses.dataclass(frozen=True)
class Lobe:
    """One lobe of a BSDF, as the analysis and the diagnosis see it.

    Arguments:
        name: the lobe's name in `lumo inspect` (`specular`, `mirror ray`, ...).
        weights: the properties that weight it; with all of them 0 it is off.
        shape: the properties that shape it: they act on the image only through the
            lobe, so with its weight at 0 they are unidentifiable.
        fresnel: a property whose Fresnel factor `F(eta)` multiplies the weight (the
            image shows `ks F(eta)`), or None.
        highlight: whether the lobe is a highlight, which a target resolves only where
            it covers pixels.
    """

    name: str
    weights: tuple[str, ...]
    shape: tuple[str, ...] = ()
    fresnel: str | None = None
    highlight: bool = False

    @property
    def weight(self) -> str:
        """The lobe's first weight, the coefficient its shape acts through."""
        return self.weights[0]


@dataclasses.dataclass(frozen=True)
class Domain:
    """The values a property takes: `x >= low` (`x > low` where `open_low`), and
    `x <= high` where `high` is given; every channel of a colour."""

    low: float = 0.0
    high: float | None = None
    open_low: bool = False

    def contains(self, value: float) -> bool:
        above = value > self.low if self.open_low else value >= self.low
        return above and (self.high is None or value <= self.high)

    def __str__(self) -> str:
        if self.high is not None:
            return f"in [{self.low:g}, {self.high:g}]"
        return f"> {self.low:g}" if self.open_low else f">= {self.low:g}"


# The domains of the properties of Mitsuba's built-in BSDFs, by class name, as lumo's
# BSDFs declare theirs (`DOMAINS`), from Mitsuba's plugin documentation: reflectances,
# transmittances and weights in [0, 1], a microfacet roughness `alpha` above 0, an index
# of refraction (`eta`: `int_ior / ext_ior` for a dielectric or plastic, a conductor's
# real part) above 0 and a conductor's extinction `k` at least 0; the principled BSDFs'
# shares and roughness in [0, 1] (`diff_trans`, in [0, 2], as documented).
_UNIT, _POSITIVE = Domain(high=1.0), Domain(open_low=True)
_ROUGH = {"alpha": _POSITIVE, "alpha_u": _POSITIVE, "alpha_v": _POSITIVE}
_SPECULAR = {"specular_reflectance": _UNIT}
_DIELECTRIC = {"eta": _POSITIVE, **_SPECULAR, "specular_transmittance": _UNIT}
_CONDUCTOR = {"eta": _POSITIVE, "k": Domain(), **_SPECULAR}
_PLASTIC = {"eta": _POSITIVE, "diffuse_reflectance": _UNIT, **_SPECULAR}
_PRINCIPLED = {name: _UNIT for name in (
    "base_color", "roughness", "metallic", "specular", "spec_tint", "anisotropic", "sheen",
    "sheen_tint", "clearcoat", "clearcoat_gloss", "spec_trans", "flatness")}
BUILTIN_DOMAINS = {
    "SmoothDiffuse": {"reflectance": _UNIT},
    "RoughConductor": {**_ROUGH, **_CONDUCTOR},
    "SmoothConductor": _CONDUCTOR,
    "RoughPlastic": {**_ROUGH, **_PLASTIC},
    "SmoothPlastic": _PLASTIC,
    "RoughDielectric": {**_ROUGH, **_DIELECTRIC},
    "SmoothDielectric": _DIELECTRIC,
    "ThinDielectric": _DIELECTRIC,
    "Principled": {**_PRINCIPLED, "eta": _POSITIVE},
    "PrincipledThin": {**_PRINCIPLED, "eta": _POSITIVE, "diff_trans": Domain(high=2.0)},
    "BlendBSDF": {"weight": _UNIT},
}


def domain(bsdf, name: str) -> Domain | None:
    """The domain `bsdf` declares for its property `name` (`DOMAINS`), or, for one of
    Mitsuba's built-in BSDFs, `BUILTIN_DOMAINS`'; None where there is none."""
    declared = getattr(bsdf, "DOMAINS", None)
    if declared is None and isinstance(bsdf, mi.BSDF):
        declared = BUILTIN_DOMAINS.get(bsdf.class_name())
    return (declared or {}).get(name)


# The lobes of Mitsuba's built-in BSDFs, by class name, as lumo's BSDFs declare theirs:
# their weights and shapes are the properties their texture-valued keys belong to
# (`mat.alpha.value` is `alpha`).
_MIRROR, _REFRACTED = "mirror ray", "refracted ray"
BUILTIN_LOBES = {
    "SmoothDiffuse": (Lobe("diffuse", ("reflectance",)),),
    "RoughConductor": (Lobe("specular", ("specular_reflectance",),
                            ("alpha", "alpha_u", "alpha_v", "eta", "k"), highlight=True),),
    "SmoothConductor": (Lobe(_MIRROR, ("specular_reflectance",), ("eta", "k")),),
    "RoughPlastic": (Lobe("diffuse", ("diffuse_reflectance",)),
                     Lobe("specular", ("specular_reflectance",), ("alpha",), highlight=True)),
    "SmoothPlastic": (Lobe("diffuse", ("diffuse_reflectance",)),
                      Lobe(_MIRROR, ("specular_reflectance",))),
    "Principled": (Lobe("diffuse and specular", ("base_color",),
                        ("roughness", "metallic", "specular", "spec_tint", "anisotropic"),
                        highlight=True),
                   Lobe("sheen", ("sheen",), ("sheen_tint",)),
                   Lobe("clearcoat", ("clearcoat",), ("clearcoat_gloss",), highlight=True)),
    "RoughDielectric": (Lobe("specular", ("specular_reflectance",), ("alpha",), highlight=True),
                        Lobe("transmitted", ("specular_transmittance",), ("alpha",))),
    "SmoothDielectric": (Lobe(_MIRROR, ("specular_reflectance",)),
                         Lobe(_REFRACTED, ("specular_transmittance",))),
}


# The properties that move the directions of the delta rays of Mitsuba's built-in BSDFs
# that have them, by class name, as lumo's BSDFs declare theirs (`BENDS`).
BUILTIN_BENDS = {
    "SmoothConductor": (),
    "SmoothPlastic": (),
    "ThinDielectric": (),
    "SmoothDielectric": ("eta",),
}


def bends(bsdf, name: str) -> bool:
    """Whether the property `name` of `bsdf` can move the direction of one of its delta
    rays: one its BSDF declares (`BENDS`, or `BUILTIN_BENDS`), any where a BSDF with
    delta components declares none, none of a BSDF without them."""
    if not mi.has_flag(bsdf.flags(), mi.BSDFFlags.Delta):
        return False
    declared = getattr(bsdf, "BENDS", None)
    if declared is None and isinstance(bsdf, mi.BSDF):
        declared = BUILTIN_BENDS.get(bsdf.class_name())
    return declared is None or name in declared


def lobes(bsdf) -> tuple[Lobe, ...]:
    """The lobes `bsdf` declares (`LOBES`), or, for one of Mitsuba's built-in BSDFs,
    `BUILTIN_LOBES`'; none for a BSDF that declares nothing."""
    declared = getattr(bsdf, "LOBES", None)
    if declared is not None:
        return tuple(declared)
    name = bsdf.class_name() if isinstance(bsdf, mi.BSDF) else ""
    return BUILTIN_LOBES.get(name, ())


def shaped_by(bsdf, name: str) -> Lobe | None:
    """The lobe of `bsdf` that the property `name` shapes, or None."""
    return next((lobe for lobe in lobes(bsdf) if name in lobe.shape), None)


def fresnel_of(bsdf, name: str) -> Lobe | None:
    """The lobe of `bsdf` whose weight the property `name` multiplies through Fresnel."""
    return next((lobe for lobe in lobes(bsdf) if lobe.fresnel == name), None)


def weighted_by(bsdf, name: str) -> Lobe | None:
    """The lobe of `bsdf` whose first weight is the property `name`, or None."""
    return next((lobe for lobe in lobes(bsdf) if lobe.weight == name), None)


def highlight_parameters(bsdf) -> tuple[str, ...]:
    """The properties of `bsdf` that weight or shape a highlight."""
    return tuple(name for lobe in lobes(bsdf) if lobe.highlight
                 for name in (*lobe.weights, *lobe.shape))


def interaction_fields(bsdf) -> tuple[str, ...] | None:
    """The interaction's fields `bsdf` reads (`INTERACTION`), or None where it does not
    declare them (all)."""
    return getattr(bsdf, "INTERACTION", None)


def kept_interaction(fields: dict) -> mi.SurfaceInteraction3f:
    """An interaction holding `fields` (name -> value) and literal zeros for the rest:
    what a trace keeps where its BSDFs read only those fields."""
    kept = dr.zeros(mi.SurfaceInteraction3f)
    for name, value in fields.items():
        setattr(kept, name, value)
    return kept


class Traced(NamedTuple):
    """The camera samples of one render and what no BSDF parameter moves at them."""

    si: mi.SurfaceInteraction3f
    bsdf: mi.BSDFPtr
    shader: object  # what `shade` calls at the first hits: one BSDF, or the pointers
    valid: mi.Bool
    emitted: mi.Spectrum
    lights: list  # per emitter that lights some sample: (wo, ok, radiance, crossings,
    # its index in the scene's emitters)
    weight: mi.Spectrum
    pos: mi.Vector2f
    wavelengths: object
    spp: int
    draws: tuple | None  # the emitter samples of a tree traced anew, per level; or None
    filters: tuple  # (filtered, tested): filtered shadow rays, shadow rays at all
    read: tuple | None  # the fields of `si` kept, the rest zeros; or None: all
    tree: tuple | None = None  # the levels of the mirror and refracted rays, traced once
    intensities: tuple = ()  # (index, name): emitters traced at 1 of their parameter name
    moved: tuple = ()  # the indices of emitters lit anew at each shading (their place fitted)

    def packed(self) -> tuple:
        """The trace as a frozen pass's input: of an interaction kept in part, only the
        fields kept (a frozen function traverses every leaf of its inputs at each call).
        `unpacked` undoes it."""
        if self.read is None:
            return tuple(self)
        return ({name: getattr(self.si, name) for name in self.read}, *self[1:])

    @classmethod
    def unpacked(cls, fields) -> Traced:
        traced = cls(*fields)  # of a kept interaction, `si` is its fields by name
        return traced if traced.read is None else traced._replace(si=kept_interaction(fields[0]))


def seeded(sensor: mi.Sensor, seed, spp: int,
           sampler: mi.Sampler | None = None) -> tuple[mi.Sampler, int]:
    """The sampler of a render of `sensor` with `seed` and `spp`, and the spp it draws:
    a copy of `sampler` (None: of the sensor's own) for one wavefront of `spp` samples
    of every pixel of the film (and its border), seeded. A sampler may round `spp`
    (`ldsampler` and `stratified` to a square). Mitsuba's `ADIntegrator.prepare`,
    with the sampler given and the film left alone."""
    sampler = (sensor.sampler() if sampler is None else sampler).clone()
    if spp:
        sampler.set_sample_count(spp)
    spp = sampler.sample_count()
    sampler.set_samples_per_wavefront(spp)
    sampler.seed(seed, sampled_pixels(sensor.film()) * spp)
    return sampler, spp


def sampled_pixels(film: mi.Film) -> int:
    """The pixels a render of `film` draws camera samples for: its crop and, where it
    samples its border, the filter's border around it."""
    size = film.crop_size()
    if film.sample_border():
        size += 2 * film.rfilter().border_size()
    return int(size[0]) * int(size[1])


@runtime_checkable
class TraceOnce(Protocol):
    """An integrator that splits a render into a trace of what no BSDF parameter moves
    and the shading of that trace at the BSDFs' current parameters; `shade` gives the
    image `mi.render` gives, from the same sampler draws."""

    @property
    def ambient_on(self) -> bool:
        """Whether shading adds the ambient term `I_a K_a`: then it reads the
        integrator's ambient intensity, a variable (not a literal), besides the
        BSDFs' values, so that a frozen pass of it takes the scene as an input."""

    def schedule_trace(self, scene: mi.Scene, sensor: mi.Sensor, seed, spp: int,
                       sampler: mi.Sampler | None = None, tree: bool = False,
                       scaled: tuple = (), moved: tuple = ()) -> Traced:
        """The trace of the camera samples of `seed`, drawn by `sampler` (None: the
        sensor's; `seeded`), scheduled (`dr.schedule`), not evaluated: the traces of
        several scenes evaluated together (one `dr.eval()`) are one kernel. Then
        `finish_trace` each. `tree`: no fitted parameter bends a ray, so the tree of
        mirror and refracted rays is traced now too; `scaled`: `(index, name)` of the
        emitters that the scene holds at 1 of their parameter `name` for this trace,
        whose light shading scales by the value they hold then; `moved`: the indices
        of the emitters whose light shading makes anew, at the values the scene holds
        then (a fitted position)."""

    def finish_trace(self, scene: mi.Scene, traced: Traced) -> Traced:
        """A scheduled trace, once evaluated, made ready to shade."""

    def shade(self, scene: mi.Scene, traced: Traced) -> mi.Spectrum:
        """The radiance of each camera sample of `traced`, attached to the BSDFs'
        parameters."""

    def shade_within(self, scene: mi.Scene, traced: Traced, capacities=None) -> tuple:
        """`(radiance, counts)`: `shade`'s radiance, a tree traced anew laid out in
        buffers of `capacities` rays per level (sizes that no parameter changes, for a
        frozen pass), and the rays each level held (None without)."""

    def tree_widths(self, scene: mi.Scene, traced: Traced) -> tuple[int, ...]:
        """The rays of each level of a tree traced anew, at the current parameters."""

    def join(self, traces: list[Traced]) -> Traced:
        """Several traces' camera samples as one, end to end, for one `shade`."""

    def select(self, traced: Traced, index: mi.UInt32) -> Traced:
        """The camera samples `index` of a trace."""
