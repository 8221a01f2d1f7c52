"""Fresnel reflectance of a smooth dielectric interface (MODELS.md section 2).

Conventions, once for the whole module:

- `cos_theta` is the cosine of the angle of incidence *on the reflecting facet*: in the
  Cook-Torrance model `c = V.H`, the cosine between the viewer direction and the half
  vector (equal to `L.H`). It lies in [0, 1]; values outside are clamped into it.
- `eta` is the relative index of refraction `eta_2 / eta_1`, the medium the facet's
  normal points away from over the medium it points into: 1.5 for glass seen from air,
  1/1.5 for air seen from inside glass. `eta > 0`.
- The result is the unpolarised reflectance, the mean of the `s` and `p` reflectances,
  a number in [0, 1]; 1 under total internal reflection (`eta < 1` past the critical
  angle).
"""

from __future__ import annotations

import drjit as dr

FRESNELS = ("exact", "schlick")
# A cosine within this of 0 counts as grazing: the models' floors (Fresnel's, and the
# microfacet and Phong lobes' densities, which overflow float32 nearer the horizon).
MIN_COSINE = 1e-10


def _clamp_cosine(cos_theta):
    # dr.minimum/dr.maximum propagate NaN: a NaN cosine is a bug upstream and must show
    # in the image rather than be silently turned into a valid angle.
    return dr.minimum(dr.maximum(cos_theta, 0.0), 1.0)


def fresnel_dielectric(cos_theta, eta):
    """The exact dielectric Fresnel reflectance, in the notes' form.

    With `c = cos_theta` and `g = sqrt(eta^2 + c^2 - 1)`:

        F = (g - c)^2 / (2 (g + c)^2) * (1 + (c (g + c) - 1)^2 / (c (g - c) + 1)^2)

    which at normal incidence (`c = 1`) is `((eta - 1)/(eta + 1))^2`.

    Arguments:
        cos_theta: `c`, the cosine of the angle of incidence on the facet, in [0, 1].
        eta: the relative index of refraction, > 0.

    Returns:
        F in [0, 1]; exactly 1 where `g^2 < 0` (total internal reflection, possible
        only for `eta < 1`) and at the critical angle `g^2 = 0` (the formula's limit);
        0 for `eta = 1` (no interface) at every angle.
    """
    # A floor of 1e-10 on the cosine (a facet within 1e-10 rad of grazing counts as that
    # close): below it the squares of g + c underflow float32 and the derivatives become
    # 0/0, while F there differs from its grazing limit by less than a float32 step.
    c = dr.maximum(_clamp_cosine(cos_theta), MIN_COSINE)
    # (eta - 1)(eta + 1) rather than eta^2 - 1: no cancellation for eta near 1.
    g2 = (eta - 1.0) * (eta + 1.0) + c * c
    refracts = g2 > 0
    # The square root is taken of a value kept away from 0 on the lanes that are not
    # used, so that its derivative (1 / 2g) stays finite on every lane: dr.select passes
    # gradients only to the branch it picks, but a NaN or inf computed on the other
    # branch still poisons the sum.
    g = dr.sqrt(dr.select(refracts, g2, 1.0))
    g_plus_c = g + c
    # g - c as (g^2 - c^2)/(g + c) = (eta - 1)(eta + 1)/(g + c): the difference of two
    # nearly equal numbers for eta near 1 (relative error 5e-4 in float32 at
    # eta = 1.0001) becomes a product and a quotient (1e-6).
    # g + c > 0 on every refracting lane (g > 0); c (g - c) + 1 >= 1 - c^2 + c g > 0
    # unless c = 1 and g = 0, which needs eta = 0.
    g_minus_c = (eta - 1.0) * (eta + 1.0) / dr.select(refracts, g_plus_c, 1.0)
    # The square of a quotient, not a quotient of squares: (g + c)^2 may be tiny.
    first = 0.5 * dr.square(g_minus_c / dr.select(refracts, g_plus_c, 1.0))
    denominator = c * g_minus_c + 1.0
    ok = refracts & (denominator > 0)
    second = 1.0 + dr.square(c * g_plus_c - 1.0) / dr.square(dr.select(ok, denominator, 1.0))
    # Not refracting: total internal reflection (g^2 < 0), or the critical angle itself
    # (g^2 = 0, where the formula's limit is 1), except eta = 1 at grazing incidence
    # (g = c = 0): no interface at all, F = 0 as at every other angle.
    no_interface = (g2 == 0) & (c == 0)
    return dr.select(ok, first * second, dr.select(no_interface, 0.0, 1.0))


def fresnel_schlick(cos_theta, eta):
    """Schlick's approximation `F0 + (1 - F0)(1 - c)^5`, `F0 = ((eta - 1)/(eta + 1))^2`.

    For `eta >= 1`, `c` is `cos_theta`. For `eta < 1` (light leaving the denser medium)
    the approximation is only good with the cosine on the denser side, so `c` is the
    cosine of the *transmitted* angle, `sqrt(1 - (1 - cos_theta^2)/eta^2)`, and the
    reflectance is 1 past the critical angle, as for the exact formula.

    Arguments:
        cos_theta: the cosine of the angle of incidence on the facet, in [0, 1].
        eta: the relative index of refraction, > 0.

    Returns:
        F in [0, 1].
    """
    c = _clamp_cosine(cos_theta)
    f0 = dr.square((eta - 1.0) / (eta + 1.0))
    inside = eta < 1.0
    safe_eta = dr.select(inside, eta, 1.0)
    cos2_t = 1.0 - (1.0 - c * c) / dr.square(safe_eta)
    tir = inside & (cos2_t <= 0)
    c = dr.select(inside, dr.sqrt(dr.select(cos2_t > 0, cos2_t, 1.0)), c)
    one_minus_c = 1.0 - c
    one_minus_c2 = one_minus_c * one_minus_c
    value = f0 + (1.0 - f0) * one_minus_c2 * one_minus_c2 * one_minus_c
    return dr.select(tir, 1.0, value)


def fresnel(cos_theta, eta, kind: str = "exact"):
    """The Fresnel reflectance of the kind named (`exact` or `schlick`); see above."""
    if kind == "exact":
        return fresnel_dielectric(cos_theta, eta)
    if kind == "schlick":
        return fresnel_schlick(cos_theta, eta)
    raise ValueError(f"unknown Fresnel kind {kind!r}; expected one of {FRESNELS}")
