"""The Cook-Torrance reflectance model (MODELS.md section 2), composed of named factors.

Conventions, once for the whole module:

- Directions are unit `Array3f`s in the local shading frame, the normal `N = +z`.
- `v` points from the surface to the viewer (the notes' `V`; Mitsuba's `si.wi`),
  `l` from the surface to the light (the notes' `L`; Mitsuba's `wo`), and
  `H = (L + V)/|L + V|` is the half vector, the normal of the facets that reflect `l`
  into `v`.
- `m > 0` is the roughness (the Beckmann RMS slope; see `lumo.models.microfacet`),
  `eta > 0` the relative index of refraction of the surface over the medium the light
  arrives through (see `lumo.models.fresnel`), `ks >= 0` a scalar, `kd` an RGB colour.
- `cook_torrance` returns the *cosine-weighted* value `f(v, l) (N.L)`, which is what a
  point light of intensity `I` at distance `r` multiplies by `I / r^2`, and what
  Mitsuba's `BSDF.eval` returns:

      (K_d / pi + K_s R_s) (N.L),    R_s = F(V.H) * D G / denominator

Conventions for `R_s` (`convention`):

- `cook1982`, the notes' form: the unnormalised `D_1982` (no `1/pi`) over
  `pi (N.L)(N.V)`.
- `modern` (Walter et al. 2007): the normalised `D = D_1982 / pi` over `4 (N.L)(N.V)`.
  With `F = 1` and Smith's `G` its directional albedo is at most 1.

They differ by a constant, `R_s(cook1982) = 4 R_s(modern)`, which `K_s` absorbs; both
keep the diffuse term `K_d / pi` (a Lambertian `R_d`), so that `K_d` means the same in
either. Both are reciprocal, `f(v, l) = f(l, v)`.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lumo.models import fresnel as fresnel_model
from lumo.models import microfacet

CONVENTIONS = ("cook1982", "modern")


def half_vector(v, l):
    """`H = (V + L)/|V + L|`, and the mask of lanes where it is defined (`V != -L`)."""
    h = v + l
    length = dr.norm(h)
    ok = length > 0
    return h / dr.select(ok, length, 1.0), ok


def microfacet_term(v, l, m, convention: str = "cook1982", distribution: str = "beckmann",
                    masking: str = "vcavity"):
    """`R_s / F`: the microfacet part `D G / (pi (N.L)(N.V))` or `D G / (4 (N.L)(N.V))`.

    Arguments:
        v, l: unit directions to the viewer and to the light, local frame.
        m: roughness; convention, distribution, masking: see the module doc.

    Returns:
        A `Float >= 0`, 0 where either direction lies on or below the surface.
    """
    h, ok = half_vector(v, l)
    # A direction within 1e-10 rad of the horizon counts as on it: R_s grows as
    # 1/(N.V), and beyond that the value (1e20 and more), its derivatives and the
    # sampling weight's quotients overflow float32 (0 * inf is NaN even where ks = 0).
    above = ok & (v.z > fresnel_model.MIN_COSINE) & (l.z > fresnel_model.MIN_COSINE)
    if convention == "cook1982":
        d = microfacet.distribution_d(h, m, distribution, normalized=False)
        scale = dr.pi
    elif convention == "modern":
        d = microfacet.distribution_d(h, m, distribution, normalized=True)
        scale = 4.0
    else:
        raise ValueError(
            f"unknown Cook-Torrance convention {convention!r}; expected one of {CONVENTIONS}"
        )
    g = microfacet.masking_g(v, l, h, m, masking, distribution)
    denominator = scale * dr.select(above, v.z * l.z, 1.0)
    return dr.select(above, d * g / denominator, 0.0)


def specular_reflectance(v, l, m, eta, convention: str = "cook1982",
                         distribution: str = "beckmann", fresnel: str = "exact",
                         masking: str = "vcavity"):
    """The notes' `R_s = F(V.H) D G / (pi (N.L)(N.V))` (or the `modern` form), a `Float`."""
    h, _ = half_vector(v, l)
    f = fresnel_model.fresnel(dr.dot(v, h), eta, fresnel)
    return f * microfacet_term(v, l, m, convention, distribution, masking)


def cook_torrance(v, l, kd, ks, m, eta, convention: str = "cook1982",
                  distribution: str = "beckmann", fresnel: str = "exact",
                  masking: str = "vcavity"):
    """The cosine-weighted Cook-Torrance reflectance `(K_d/pi + K_s R_s)(N.L)`.

    Arguments:
        v, l: unit directions to the viewer and to the light, local frame.
        kd: diffuse colour (`Color3f`), ks: specular coefficient, m: roughness,
        eta: relative index of refraction. A weight (kd, ks) given as None leaves its
        lobe out of the traced kernel.
        convention: `cook1982` | `modern`; distribution: `beckmann` | `ggx`;
        fresnel: `exact` | `schlick`; masking: `vcavity` | `smith`.

    Returns:
        A `Color3f`, zero where either direction lies on or below the surface.
    """
    above = (v.z > 0) & (l.z > 0)
    value = mi.Color3f(0.0)
    if kd is not None:
        value += kd * dr.inv_pi
    if ks is not None:
        value += ks * specular_reflectance(v, l, m, eta, convention, distribution, fresnel,
                                           masking)
    return dr.select(above, value * l.z, 0.0)


def sample_specular(v, m, sample, distribution: str = "beckmann"):
    """A light direction `l` for the specular lobe: a facet normal `h` drawn with density
    `D(h) (N.H)`, then `l` the mirror image of `v` about it. `l` may fall below the
    surface; the caller rejects it.

    Arguments:
        v: unit direction to the viewer, local frame. sample: a `Point2f` in [0, 1)^2.
    """
    h = microfacet.sample_half_vector(sample, m, distribution)
    return 2.0 * dr.dot(v, h) * h - v


def specular_pdf(v, l, m, distribution: str = "beckmann"):
    """The solid-angle density of `sample_specular` at `l`: `D(h)(N.H) / (4 V.H)`, the
    Jacobian of the reflection `h -> l` included; 0 where `l` cannot arise."""
    h, ok = half_vector(v, l)
    cos_vh = dr.dot(v, h)
    # As in `microfacet_term`: within 1e-10 of grazing the density overflows float32.
    ok &= (cos_vh > fresnel_model.MIN_COSINE) & (v.z > fresnel_model.MIN_COSINE)
    density = microfacet.half_vector_pdf(h, m, distribution) / (
        4.0 * dr.select(ok, cos_vh, 1.0)
    )
    return dr.select(ok, density, 0.0)
