"""Phong in the Blinn form, and the mirror-lobe variant (MODELS.md section 1).

Conventions, once for the whole module:

- Directions are unit `Array3f`s in the local shading frame, the normal `N = +z`.
- `v` points from the surface to the viewer (the notes' `V`; Mitsuba's `si.wi`),
  `l` from the surface to the light (the notes' `L`; Mitsuba's `wo`).
- `n >= 0` is the specular exponent; `ks >= 0` a scalar; `kd` an RGB colour.
- `phong` returns the *cosine-weighted* value `f(v, l) (N.L)`, which is what a point
  light of intensity `I` at distance `r` multiplies by `I / r^2`, and what Mitsuba's
  `BSDF.eval` returns.

Normalisations:

- `lecture` reproduces the notes' formula under a point light exactly:
  `K_d (L.N) + K_s (H.N)^n`. The specular term is not multiplied by `L.N`, so this
  form is neither reciprocal nor energy conserving; `K_s` and `n` mean what the notes
  mean.
- `energy` is the energy-conserving form a path tracer needs:
  `(K_d/pi + K_s (n+8)/(8 pi) (H.N)^n) (L.N)` for the half-vector lobe and
  `(K_d/pi + K_s (n+2)/(2 pi) (R.V)^n) (L.N)` for the mirror lobe. The mirror factor is
  exact at normal incidence (albedo 1 for `K_s = 1`); the half-vector factor is the usual
  approximation of the exact `(n+2)(n+4) / (8 pi (2^(-n/2) + n))`, whose albedo at normal
  incidence overshoots 1 by up to 7.5% (n near 10; tests/plugins/test_plugin_phong.py, test01).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lumo.models.fresnel import MIN_COSINE

LOBES = ("half", "mirror")
NORMALIZATIONS = ("lecture", "energy")


def safe_pow(c, n):
    """`max(c, 0)^n`, finite with finite derivatives for every `c` and `n >= 0`.

    The power is taken in log space on a base clamped away from 0, and masked to 0
    where `c <= 0`: the naive `c^n` has `d/dn = c^n log c`, which is `0 * -inf = NaN`
    at `c = 0`. `dr.select` passes on only the selected branch's derivative.
    """
    positive = c > 0
    # A base below 1e-30 is taken as 1e-30 (its power is 0 in float32 for n >= 2, and
    # 1 for n = 0, as it should be): log2 of a subnormal base has the derivative
    # 1/(c ln 2), which overflows float32.
    c_safe = dr.select(positive, dr.maximum(c, 1e-30), 1.0)
    return dr.select(positive, dr.exp2(n * dr.log2(c_safe)), 0.0)


def _one_minus_exp(x):
    """`1 - exp(x)` for `x <= 0`, precise near 0 (a short series), where `1 - exp(x)`
    loses everything: for `x = -1e-7` float32's `exp(x)` rounds to 0.9999999."""
    small = x > -1e-2
    series = -x * (1.0 + 0.5 * x * (1.0 + x * (1.0 / 3.0) * (1.0 + 0.25 * x)))
    return dr.select(small, series, 1.0 - dr.exp(x))


def sample_cosine_power(sample, n):
    """A unit vector about `+z` with density `(n+1)/(2 pi) cos^n theta` (solid angle).

    `cos theta = u^(1/(n+1))` with `u = sample.x` (floored at 2^-32, so that `log u`
    and its derivative in `n` stay finite), `phi = 2 pi sample.y`. `sin theta` comes from
    `1 - cos theta` computed as `1 - exp(log(u)/(n+1))` without cancellation: for
    `n = 1e5` the naive `1 - cos^2` is a few float32 steps, which quantises `theta` to
    3e-4 rad (a lobe of width 4e-3) and, where `cos theta` rounds to 1, has the
    derivative of `sqrt` at 0 (inf, and NaN times 0).

    Arguments:
        sample: a `Point2f` in [0, 1)^2. n: the exponent, >= 0.
    """
    log_cos = dr.log(dr.maximum(sample.x, 2.0**-32)) / (n + 1.0)
    cos_theta = dr.exp(log_cos)
    sin2 = _one_minus_exp(log_cos) * (1.0 + cos_theta)
    ok = sin2 > 0
    sin_theta = dr.select(ok, dr.sqrt(dr.select(ok, sin2, 1.0)), 0.0)
    sin_phi, cos_phi = dr.sincos(2.0 * dr.pi * sample.y)
    return mi.Vector3f(sin_theta * cos_phi, sin_theta * sin_phi, cos_theta)


def reflect(w):
    """The mirror image of `w` about the normal: `2 N (N.w) - w`."""
    return mi.Vector3f(-w.x, -w.y, w.z)


def blinn_lobe(v, l, n):
    """`(H.N)^n` with the half vector `H = (L + V)/|L + V|`; 0 where `L = -V`."""
    h = v + l
    length = dr.norm(h)
    cos_theta_h = dr.select(length > 0, h.z / dr.select(length > 0, length, 1.0), 0.0)
    return safe_pow(cos_theta_h, n)


def mirror_lobe(v, l, n):
    """`(R.V)^n` with `R = 2 N (N.L) - L`, the mirror direction of the light."""
    return safe_pow(dr.dot(reflect(l), v), n)


def _lobe(v, l, n, lobe: str):
    if lobe == "half":
        return blinn_lobe(v, l, n)
    if lobe == "mirror":
        return mirror_lobe(v, l, n)
    raise ValueError(f"unknown Phong lobe {lobe!r}; expected one of {LOBES}")


def phong(v, l, kd, ks, n, lobe: str = "half", normalization: str = "lecture"):
    """The cosine-weighted Phong reflectance `f(v, l) (N.L)` (see the module doc).

    Arguments:
        v, l: unit directions to the viewer and to the light, local frame.
        kd: diffuse colour (`Color3f`), ks: specular coefficient, n: exponent;
            a weight given as None leaves its lobe out of the traced kernel.
        lobe: `half` (Blinn, `(H.N)^n`) or `mirror` (Phong, `(R.V)^n`).
        normalization: `lecture` or `energy`.

    Returns:
        A `Color3f`, zero where either direction lies below the surface.
    """
    cos_theta_l = l.z
    above = (v.z > 0) & (cos_theta_l > 0)
    if normalization not in NORMALIZATIONS:
        raise ValueError(
            f"unknown Phong normalization {normalization!r}; expected one of {NORMALIZATIONS}"
        )
    value = mi.Color3f(0.0)
    if kd is not None:
        value += kd * (cos_theta_l if normalization == "lecture" else cos_theta_l * dr.inv_pi)
    if ks is not None:
        specular = ks * _lobe(v, l, n, lobe)
        if normalization == "energy":
            scale = (n + 8) / (8 * dr.pi) if lobe == "half" else (n + 2) / (2 * dr.pi)
            specular *= scale * cos_theta_l
        value += specular
    return dr.select(above, value, 0.0)


def sample_lobe(v, n, sample, lobe: str = "half"):
    """Sample a direction `l` from the specular lobe of exponent `n`.

    `half`: the half vector `H` with density `(n+1)/(2 pi) (H.N)^n` about the normal,
    then `l` the reflection of `v` about `H`. `mirror`: `l` directly, with density
    `(n+1)/(2 pi) (R.L)^n` about the mirror direction `R` of `v`. Directions may fall
    below the surface; the caller rejects them.

    Arguments:
        v: unit direction to the viewer, local frame.
        sample: a `Point2f` in [0, 1)^2.

    Returns:
        The sampled unit direction `l`.
    """
    local = sample_cosine_power(sample, n)
    if lobe == "half":
        return 2.0 * dr.dot(v, local) * local - v
    # Rotate the lobe from +z onto the mirror direction of `v`.
    return mi.Frame3f(reflect(v)).to_world(local)


def lobe_pdf(v, l, n, lobe: str = "half"):
    """The solid-angle density of `sample_lobe` at `l` (0 where `l` cannot arise)."""
    norm = (n + 1.0) * (0.5 * dr.inv_pi)
    if lobe == "half":
        h = v + l
        length = dr.norm(h)
        ok = length > 0
        h = h / dr.select(ok, length, 1.0)
        cos_vh = dr.dot(v, h)
        # Within 1e-10 of grazing on the facet the density (and its derivatives, over
        # cos_vh^2) would overflow float32: none arises there.
        ok &= cos_vh > MIN_COSINE
        density = norm * safe_pow(h.z, n) / (4.0 * dr.select(ok, cos_vh, 1.0))
        return dr.select(ok, density, 0.0)
    return norm * safe_pow(dr.dot(reflect(v), l), n)
