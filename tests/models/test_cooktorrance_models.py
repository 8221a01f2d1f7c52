"""The Cook-Torrance maths (lumo.models.fresnel, microfacet, cook_torrance): each factor
against Mitsuba where the definitions coincide and against closed-form values, the
whole BRDF against a float64 NumPy reference written from MODELS.md, and the physics
it must obey (reciprocity, energy, finiteness).

1. Fresnel: against `mi.fresnel`, the textbook F(0), total internal reflection,
   Schlick's form.
2. D and G: against `mi.MicrofacetDistribution` (normalised Beckmann and GGX `D`,
   Smith's `G`, the `D cos` sampling and its pdf), the notes' 1982 form, the
   V-cavity `G`, normalisation.
3. The BRDF: float64 reference for every option, the two conventions' factor of 4,
   reciprocity, the white furnace, finite values and derivatives at degenerate
   directions, derivatives against central differences.
"""

from __future__ import annotations

import itertools
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from references import (
    ref_cook_torrance,
    ref_d,
    ref_fresnel,
    ref_fresnel_polarised,
    ref_g,
    ref_schlick,
)

import lumo  # noqa: F401  (activates the variant)
from lumo.models import cook_torrance as ct
from lumo.models import fresnel as fr
from lumo.models import microfacet as mf

OPTIONS = list(itertools.product(ct.CONVENTIONS, mf.DISTRIBUTIONS, fr.FRESNELS, mf.MASKINGS))


def _directions(rng, count, upper=True):
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    if upper:
        d[:, 2] = np.abs(d[:, 2])
    return d


def _vec(d):
    return mi.Vector3f(d[:, 0], d[:, 1], d[:, 2])


def _np(x):
    return np.asarray(x.numpy(), dtype=np.float64)


# --------------------------------------------------------------------------------------
# 1. Fresnel
# --------------------------------------------------------------------------------------

ETAS = (0.5, 1 / 1.5, 1.0, 1.001, 1.333, 1.5, 2.42, 4.0)


@pytest.mark.parametrize("eta", ETAS)
def test_fresnel_matches_mitsuba_and_the_polarised_form(eta):
    c = np.linspace(0.0, 1.0, 2001).astype(np.float32).astype(np.float64)
    got = _np(fr.fresnel_dielectric(mi.Float(c), eta))
    mitsuba = _np(mi.fresnel(mi.Float(c), mi.Float(eta))[0])
    # Near the critical angle (eta < 1), and near grazing for eta close to 1, F is steep:
    # there float32 rounding inside the formula moves it by ~1e-5.
    atol = 3e-5 if eta < 1.01 else 2e-6
    np.testing.assert_allclose(got, mitsuba, rtol=0, atol=atol)
    np.testing.assert_allclose(got, ref_fresnel_polarised(c, eta), rtol=0, atol=atol)
    np.testing.assert_allclose(got, ref_fresnel(c, eta), rtol=0, atol=atol)
    assert np.all((got >= 0) & (got <= 1))


@pytest.mark.parametrize("eta,expected", [(1.5, 0.04), (1.333, 0.020373), (2.42, 0.172395)])
def test_fresnel_at_normal_incidence_is_the_textbook_value(eta, expected):
    for kind in fr.FRESNELS:
        assert float(fr.fresnel(mi.Float(1.0), eta, kind)[0]) == pytest.approx(expected, abs=1e-6)
    assert ((eta - 1) / (eta + 1)) ** 2 == pytest.approx(expected, abs=5e-7)


def test_fresnel_total_internal_reflection():
    eta = 1 / 1.5  # from inside glass: critical angle 41.81 degrees
    critical = math.cos(math.asin(eta))
    c = np.array([0.0, 0.3, critical - 1e-3, critical + 1e-3, 0.9, 1.0])
    for kind in fr.FRESNELS:
        got = _np(fr.fresnel(mi.Float(c), eta, kind))
        assert np.all(got[:3] == 1.0), kind
        assert np.all(got[3:] < 1.0), kind
    # Exactly at grazing incidence every interface reflects everything, but eta = 1 is
    # no interface at all.
    assert float(fr.fresnel_dielectric(mi.Float(0.0), 1.5)[0]) == 1.0
    np.testing.assert_array_equal(_np(fr.fresnel_dielectric(mi.Float(c), 1.0)), 0.0)


@pytest.mark.parametrize("eta", [1 / 1.5, 1.333, 1.5, 2.42])
def test_schlick_matches_its_formula(eta):
    c = np.linspace(0.0, 1.0, 501)
    got = _np(fr.fresnel_schlick(mi.Float(c), eta))
    np.testing.assert_allclose(got, ref_schlick(c, eta), rtol=1e-5, atol=1e-6)
    # It is an approximation of the exact reflectance: the two meet at both ends.
    exact = ref_fresnel(c, eta)
    assert got[-1] == pytest.approx(exact[-1], abs=1e-6)
    assert got[0] == pytest.approx(exact[0], abs=1e-6)
    assert np.abs(got - exact).max() < 0.1


def test_fresnel_rejects_an_unknown_kind():
    with pytest.raises(ValueError, match="unknown Fresnel kind 'fast'"):
        fr.fresnel(mi.Float(0.5), 1.5, "fast")


# --------------------------------------------------------------------------------------
# 2. D and G
# --------------------------------------------------------------------------------------

MITSUBA_TYPES = {"beckmann": mi.MicrofacetType.Beckmann, "ggx": mi.MicrofacetType.GGX}
ROUGHNESSES = (0.05, 0.2, 0.6, 1.0)


@pytest.mark.parametrize("m", ROUGHNESSES)
@pytest.mark.parametrize("distribution", mf.DISTRIBUTIONS)
def test_d_matches_mitsuba_and_the_notes(distribution, m):
    rng = np.random.default_rng(11)
    h = _directions(rng, 20_000)
    # Directions concentrated near the normal, where a narrow lobe lives.
    h[:5000, :2] *= m
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    got = _np(mf.distribution_d(_vec(h), m, distribution))
    mitsuba = _np(mi.MicrofacetDistribution(MITSUBA_TYPES[distribution], m, False).eval(_vec(h)))
    scale = got.max()
    np.testing.assert_allclose(got, mitsuba, rtol=2e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(got, ref_d(h[:, 2], m, distribution), rtol=2e-5, atol=1e-6 * scale)
    # The 1982 form is pi D; for Beckmann, the notes' exp(-(tan a/m)^2) / (m^2 cos^4 a).
    d_1982 = _np(mf.distribution_d(_vec(h), m, distribution, normalized=False))
    np.testing.assert_allclose(d_1982, np.pi * got, rtol=1e-6)
    if distribution == "beckmann":
        a = np.arccos(h[:, 2])
        notes = np.exp(-((np.tan(a) / m) ** 2)) / (m**2 * np.cos(a) ** 4)
        np.testing.assert_allclose(_np(mf.beckmann_d_1982(_vec(h), m)), notes,
                                   rtol=2e-5, atol=1e-6 * notes.max())


@pytest.mark.parametrize("m", ROUGHNESSES)
@pytest.mark.parametrize("distribution", mf.DISTRIBUTIONS)
def test_d_is_normalised(distribution, m):
    # integral over the hemisphere of D (N.H) = 1, by the midpoint rule in theta.
    n = 400_000
    theta = (np.arange(n) + 0.5) * (0.5 * np.pi / n)
    h = np.stack([np.sin(theta), np.zeros(n), np.cos(theta)], axis=1)
    d = _np(mf.distribution_d(_vec(h), m, distribution))
    integral = np.sum(d * np.cos(theta) * np.sin(theta)) * 2 * np.pi * (0.5 * np.pi / n)
    assert integral == pytest.approx(1.0, abs=2e-4)


@pytest.mark.parametrize("m", ROUGHNESSES)
@pytest.mark.parametrize("distribution", mf.DISTRIBUTIONS)
def test_smith_g_matches_mitsuba(distribution, m):
    rng = np.random.default_rng(12)
    v, l = _directions(rng, 20_000), _directions(rng, 20_000)
    h = (v + l) / np.linalg.norm(v + l, axis=1, keepdims=True)
    got = _np(mf.smith_g(_vec(v), _vec(l), _vec(h), m, distribution))
    mitsuba = _np(mi.MicrofacetDistribution(MITSUBA_TYPES[distribution], m).G(_vec(v), _vec(l),
                                                                              _vec(h)))
    np.testing.assert_allclose(got, ref_g(v, l, h, m, "smith", distribution), rtol=2e-5,
                               atol=2e-6)
    if distribution == "ggx":
        np.testing.assert_allclose(got, mitsuba, rtol=2e-5, atol=2e-6)
    else:
        # lumo evaluates Beckmann's Lambda exactly (erf); Mitsuba by a rational
        # approximation that its source states good to 0.35% in G1, so 0.7% in G.
        np.testing.assert_allclose(got, mitsuba, rtol=7e-3, atol=1e-6)


def test_v_cavity_g_matches_the_notes():
    rng = np.random.default_rng(13)
    v, l = _directions(rng, 20_000), _directions(rng, 20_000)
    h = (v + l) / np.linalg.norm(v + l, axis=1, keepdims=True)
    got = _np(mf.v_cavity_g(_vec(v), _vec(l), _vec(h)))
    np.testing.assert_allclose(got, ref_g(v, l, h, 0.3, "vcavity", "beckmann"), rtol=1e-5,
                               atol=1e-6)
    assert np.all((got >= 0) & (got <= 1))
    assert 0.05 < np.mean(got < 1) < 0.95  # both branches of the min are exercised


@pytest.mark.parametrize("m", ROUGHNESSES)
@pytest.mark.parametrize("distribution", mf.DISTRIBUTIONS)
def test_half_vector_sampling_matches_mitsuba(distribution, m):
    # With visible-normal sampling off, Mitsuba draws facet normals from D (N.H), the
    # same density, by the same inversion.
    rng = np.random.default_rng(14)
    u = mi.Point2f(rng.random(10_000), rng.random(10_000))
    dist = mi.MicrofacetDistribution(MITSUBA_TYPES[distribution], m, False)
    h_mi, pdf_mi = dist.sample(mi.Vector3f(0, 0, 1), u)
    h = mf.sample_half_vector(u, m, distribution)
    # Mitsuba takes sin theta as sqrt(1 - cos^2) in float32, which near the normal costs
    # it up to 7e-5; lumo's tan theta cos theta stays within 1e-6 of the float64 inversion.
    np.testing.assert_allclose(h.numpy(), h_mi.numpy(), rtol=0, atol=1e-4)
    ux, uy = (np.asarray(c, dtype=np.float64) for c in (u.x, u.y))
    tan2 = m**2 * (-np.log(1 - ux) if distribution == "beckmann" else ux / (1 - ux))
    cos = 1 / np.sqrt(1 + tan2)
    sin = np.sqrt(tan2) * cos
    h_ref = np.array([sin * np.cos(2 * np.pi * uy), sin * np.sin(2 * np.pi * uy), cos])
    np.testing.assert_allclose(h.numpy(), h_ref, rtol=0, atol=1e-6)
    pdf = _np(mf.half_vector_pdf(h_mi, m, distribution))
    # Mitsuba evaluates D from cos theta in float32, which near the normal costs it up to
    # 1.6e-4 (measured at m = 0.05); lumo's tan^2 from (x^2 + y^2)/z^2 stays within 1e-6
    # of the float64 reference.
    np.testing.assert_allclose(pdf, _np(pdf_mi), rtol=3e-4, atol=1e-6 * pdf.max())
    h64 = h_mi.numpy().T.astype(np.float64)
    h64 /= np.linalg.norm(h64, axis=1, keepdims=True)
    np.testing.assert_allclose(pdf, ref_d(h64[:, 2], m, distribution) * h64[:, 2], rtol=1e-5,
                               atol=1e-7 * pdf.max())


def test_microfacet_functions_reject_unknown_names():
    w = mi.Vector3f(0, 0, 1)
    with pytest.raises(ValueError, match="unknown microfacet distribution 'phong'"):
        mf.distribution_d(w, 0.2, "phong")
    with pytest.raises(ValueError, match="unknown masking 'none'"):
        mf.masking_g(w, w, w, 0.2, "none")
    with pytest.raises(ValueError, match="unknown Cook-Torrance convention 'pbr'"):
        ct.microfacet_term(w, w, 0.2, "pbr")


# --------------------------------------------------------------------------------------
# 3. The whole BRDF
# --------------------------------------------------------------------------------------

KD = np.array([0.1, 0.5, 0.9])
KD_DR = mi.Color3f(0.1, 0.5, 0.9)


@pytest.mark.parametrize("m,eta", [(0.05, 1.3), (0.2, 1.5), (0.5, 2.5), (1.0, 1 / 1.4)])
@pytest.mark.parametrize("convention,distribution,fresnel,masking", OPTIONS)
def test_cook_torrance_matches_float64_reference(convention, distribution, fresnel, masking, m,
                                                 eta):
    rng = np.random.default_rng(21)
    v, l = _directions(rng, 5000, upper=False), _directions(rng, 5000, upper=False)
    # Half of the pairs near the specular configuration, where the lobe is large.
    v[:2500] = np.abs(v[:2500])
    l[:2500] = np.array([-1, -1, 1]) * v[:2500] + m * rng.normal(size=(2500, 3))
    l /= np.linalg.norm(l, axis=1, keepdims=True)
    # The reference sees the float32 directions lumo sees: where V and L nearly oppose
    # each other at grazing angles, H is ill-conditioned, and rounding the inputs alone
    # moves the value by up to 2e-3.
    v, l = v.astype(np.float32).astype(np.float64), l.astype(np.float32).astype(np.float64)
    ks = 0.7
    got = ct.cook_torrance(_vec(v), _vec(l), KD_DR, ks, m, eta, convention,
                           distribution, fresnel, masking).numpy().T
    expected = ref_cook_torrance(v, l, KD, ks, m, eta, convention, distribution, fresnel,
                                 masking)
    above = (v[:, 2] > 0) & (l[:, 2] > 0)
    assert 1000 < above.sum() < 5000
    assert np.all(got[~above] == 0)
    # Relative to each value, with a floor at a millionth of the largest (float32);
    # measured: 5.3e-5 at most over every case.
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6 * expected.max())


@pytest.mark.parametrize("distribution", mf.DISTRIBUTIONS)
@pytest.mark.parametrize("masking", mf.MASKINGS)
def test_cook1982_is_four_times_modern(distribution, masking):
    rng = np.random.default_rng(22)
    v, l = _vec(_directions(rng, 5000)), _vec(_directions(rng, 5000))
    old = _np(ct.microfacet_term(v, l, 0.3, "cook1982", distribution, masking))
    new = _np(ct.microfacet_term(v, l, 0.3, "modern", distribution, masking))
    assert np.mean(new > 0) > 0.5
    np.testing.assert_allclose(old, 4 * new, rtol=1e-6, atol=1e-30)  # float32 denormals


@pytest.mark.parametrize("m", [0.05, 0.3, 1.0])
@pytest.mark.parametrize("convention,distribution,fresnel,masking", OPTIONS)
def test_reciprocity(convention, distribution, fresnel, masking, m):
    rng = np.random.default_rng(23)
    v_np, l_np = _directions(rng, 5000), _directions(rng, 5000)
    v, l, kd = _vec(v_np), _vec(l_np), KD_DR
    args = (kd, 0.8, m, 1.6, convention, distribution, fresnel, masking)
    f_vl = ct.cook_torrance(v, l, *args).numpy() / l_np[:, 2]
    f_lv = ct.cook_torrance(l, v, *args).numpy() / v_np[:, 2]
    assert np.all(f_vl > 0)
    np.testing.assert_allclose(f_vl, f_lv, rtol=2e-5, atol=0)


def _specular_albedo(cos_theta_v, m, distribution, masking, convention="modern",
                     count=1 << 20):
    """The directional albedo of `R_s` with `F = 1`, importance sampled by the
    specular lobe's own sampling (`D cos`), and its Monte Carlo standard error."""
    v = mi.Vector3f(math.sqrt(1 - cos_theta_v**2), 0.0, cos_theta_v)
    rng = mi.PCG32(size=count, initstate=5)
    l = ct.sample_specular(v, m, mi.Point2f(rng.next_float32(), rng.next_float32()),
                           distribution)
    pdf = ct.specular_pdf(v, l, m, distribution)
    f = ct.microfacet_term(v, l, m, convention, distribution, masking) * l.z
    w = _np(dr.select(pdf > 0, f / dr.select(pdf > 0, pdf, 1.0), 0.0))
    return w.mean(), w.std() / math.sqrt(count)


@pytest.mark.parametrize("cos_theta_v", [1.0, 0.5, 0.1])
@pytest.mark.parametrize("m", [0.05, 0.2, 0.6, 1.0])
@pytest.mark.parametrize("masking", mf.MASKINGS)
@pytest.mark.parametrize("distribution", mf.DISTRIBUTIONS)
def test_white_furnace_modern(distribution, masking, m, cos_theta_v):
    albedo, error = _specular_albedo(cos_theta_v, m, distribution, masking)
    assert error < 2e-3
    # 4 standard errors, and float32 rounding (where every sample weighs exactly 1).
    assert albedo <= 1.0 + 4 * error + 1e-6, (albedo, error)
    # ... and it is not trivially small: a smooth surface seen from above keeps most of
    # the light (single scattering loses a tenth at most here; measured 0.89 for GGX
    # with Smith's G at m = 0.2, 60 degrees).
    if m <= 0.2 and cos_theta_v >= 0.5:
        assert albedo > 0.8


def test_cook1982_albedo_is_four_times_modern():
    # The notes' convention is not energy conserving by itself: K_s <= 1/4 makes it so.
    old, _ = _specular_albedo(1.0, 0.2, "beckmann", "vcavity", "cook1982")
    new, _ = _specular_albedo(1.0, 0.2, "beckmann", "vcavity", "modern")
    assert old == pytest.approx(4 * new, rel=1e-5)
    assert new == pytest.approx(1.0, abs=5e-3)


def _degenerate_pairs():
    """(v, l) pairs on and around every degenerate configuration."""
    s = math.sqrt(0.5)
    pairs = [
        ((0, 0, 1), (0, 0, 1)),        # both along the normal
        ((1, 0, 0), (0, 0, 1)),        # viewer exactly grazing
        ((0, 0, 1), (1, 0, 0)),        # light exactly grazing
        ((1, 0, 0), (-1, 0, 0)),       # both grazing, opposite: V + L = 0
        ((s, 0, s), (-s, 0, -s)),      # L = -V
        ((1, 0, 1e-7), (-1, 0, 1e-7)),  # nearly opposite, just above the surface
        ((1, 0, 1e-7), (1, 0, 1e-7)),  # both nearly grazing, same side
        ((0, 0, 1), (0, 0, -1)),       # light below
        ((s, 0, -s), (s, 0, s)),       # viewer below
        ((0, 1e-4, 1), (0, -1e-4, 1)),  # the exact mirror configuration, m small
    ]
    v = np.array([p[0] for p in pairs], dtype=np.float64)
    l = np.array([p[1] for p in pairs], dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True), l / np.linalg.norm(l, axis=1,
                                                                            keepdims=True)


@pytest.mark.parametrize("eta", [1.5, 1.0, 1 / 1.5])
@pytest.mark.parametrize("convention,distribution,fresnel,masking", OPTIONS)
def test_finite_values_and_derivatives_at_degenerate_directions(convention, distribution,
                                                                fresnel, masking, eta):
    v_np, l_np = _degenerate_pairs()
    kd, ks, m, eta_ = mi.Color3f(KD_DR), mi.Float(0.7), mi.Float(0.05), mi.Float(eta)
    dr.enable_grad(kd, ks, m, eta_)
    value = ct.cook_torrance(_vec(v_np), _vec(l_np), kd, ks, m, eta_, convention, distribution,
                             fresnel, masking)
    dr.backward(dr.sum(value, axis=None))
    assert np.all(np.isfinite(value.numpy())), value
    for grad in (dr.grad(kd), dr.grad(ks), dr.grad(m), dr.grad(eta_)):
        assert np.all(np.isfinite(np.asarray(grad))), grad
    below = (v_np[:, 2] <= 0) | (l_np[:, 2] <= 0)
    assert np.all(value.numpy()[:, below] == 0)
    # The same directions through the pdf of the lobe sampling.
    pdf = ct.specular_pdf(_vec(v_np), _vec(l_np), 0.05, distribution).numpy()
    assert np.all(np.isfinite(pdf)) and np.all(pdf >= 0)


@pytest.mark.parametrize("convention,distribution,fresnel,masking", OPTIONS)
def test_derivatives_match_central_differences(convention, distribution, fresnel, masking):
    """Forward-mode derivatives in m, eta and ks against central differences of the
    float64 reference."""
    rng = np.random.default_rng(24)
    v = _directions(rng, 2000)
    l = np.array([-1, -1, 1]) * v + 0.3 * rng.normal(size=(2000, 3))
    l[:, 2] = np.abs(l[:, 2])
    l /= np.linalg.norm(l, axis=1, keepdims=True)
    point = {"ks": 0.7, "m": 0.25, "eta": 1.7}
    for name in point:
        x = {k: mi.Float(val) for k, val in point.items()}
        dr.enable_grad(x[name])
        value = ct.cook_torrance(_vec(v), _vec(l), KD_DR, x["ks"], x["m"], x["eta"],
                                 convention, distribution, fresnel, masking)
        dr.forward(x[name])
        got = dr.grad(value).numpy().T
        step = 1e-5 * point[name]
        hi, lo = dict(point), dict(point)
        hi[name] += step
        lo[name] -= step
        fd = (ref_cook_torrance(v, l, KD, hi["ks"], hi["m"], hi["eta"], convention, distribution,
                                fresnel, masking)
              - ref_cook_torrance(v, l, KD, lo["ks"], lo["m"], lo["eta"], convention,
                                  distribution, fresnel, masking)) / (2 * step)
        scale = np.abs(fd).max()
        assert scale > 0, name
        np.testing.assert_allclose(got, fd, rtol=1e-3, atol=1e-4 * scale, err_msg=name)
