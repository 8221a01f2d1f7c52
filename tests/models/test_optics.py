"""The optics of `lumo.models.optics` (MODELS.md section 3), in float32 and float64.

test01  the mirror direction S: unit, in the plane of N and V, equal angles
test02  Snell's law holds for T: sin(theta_1) / sin(theta_2) = eta
test03  |T| = 1 and T lies on the far side, in the plane of N and V
test04  T agrees with Mitsuba's own `mi.refract` (after `mi.fresnel`)
test05  Whitted's T, normalised, agrees with Heckbert's
test06  eta = 1 gives T = -V
test07  the critical angle is 41.81 degrees at 1.5; total internal reflection begins
        exactly past it, with finite values and derivatives at it
test08  H_t refracts L into V (its definition); the sign rule puts it on the viewer's side
test09  refract_local: the same refraction from inside, with the normal flipped and
        eta inverted
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lumo  # noqa: F401  (activates the variant)
from lumo.models import optics

ETAS = (1.5, 1 / 1.5, 1.05, 2.4, 0.8)


def _upper(rng, count, min_cos=1e-3):
    """Unit vectors uniform over the upper hemisphere (z >= min_cos), (3, count)."""
    d = rng.normal(size=(3, count))
    d /= np.linalg.norm(d, axis=0)
    d[2] = np.abs(d[2])
    return d[:, d[2] >= min_cos]


def _vec(d, kind=mi.Vector3f):
    return kind(d[0], d[1], d[2])


def _np(v):
    return np.array([v.x.numpy(), v.y.numpy(), v.z.numpy()], dtype=np.float64)


Z = mi.Vector3f(0.0, 0.0, 1.0)
Z64 = mi.Vector3d(0.0, 0.0, 1.0)


def test01_mirror():
    rng = np.random.default_rng(0)
    v = _upper(rng, 10_000)
    s = _np(optics.mirror(_vec(v), Z))
    np.testing.assert_allclose(np.linalg.norm(s, axis=0), 1.0, rtol=1e-6)
    np.testing.assert_allclose(s[2], v[2], rtol=1e-6)  # equal angles with N
    np.testing.assert_allclose(s[:2], -v[:2], rtol=1e-6, atol=1e-7)  # opposite azimuth
    # Any normal: S = 2 N (N.V) - V, and S + V is along N.
    n = _upper(rng, v.shape[1])[:, : v.shape[1]]
    v = v[:, : n.shape[1]]
    s = _np(optics.mirror(_vec(v), _vec(n)))
    cross = np.cross((s + v).T, n.T)
    assert np.abs(cross).max() < 1e-5


@pytest.mark.parametrize("eta", ETAS)
def test02_snell(eta):
    rng = np.random.default_rng(1)
    v = _upper(rng, 20_000)
    t, refracts = optics.refract_heckbert(_vec(v), Z, mi.Float(eta))
    t, refracts = _np(t), refracts.numpy()
    sin_1 = np.linalg.norm(v[:2], axis=0)
    sin_2 = np.linalg.norm(t[:2], axis=0)
    # It refracts exactly where sin(theta_1) <= eta (always, for eta >= 1).
    clear = np.abs(sin_1 - eta) > 1e-5
    assert np.array_equal(refracts[clear], (sin_1 <= eta)[clear])
    ok = refracts & (sin_2 > 1e-3)
    assert ok.sum() > 4000
    np.testing.assert_allclose(sin_1[ok] / sin_2[ok], eta, rtol=2e-5)


@pytest.mark.parametrize("eta", ETAS)
def test03_unit_and_far_side(eta):
    rng = np.random.default_rng(2)
    v = _upper(rng, 20_000)
    t, refracts = optics.refract_heckbert(_vec(v), Z, mi.Float(eta))
    t, refracts = _np(t), refracts.numpy()
    np.testing.assert_allclose(np.linalg.norm(t[:, refracts], axis=0), 1.0, rtol=1e-6)
    assert np.all(t[2, refracts] <= 0)
    # In the plane of N and V, on the other side of N from V: t_xy = -(v_xy / eta).
    np.testing.assert_allclose(t[:2, refracts], -v[:2, refracts] / eta, rtol=1e-5, atol=1e-6)
    # No refraction: the zero vector, never NaN.
    assert np.all(t[:, ~refracts] == 0)


@pytest.mark.parametrize("eta", ETAS)
def test04_agrees_with_mitsuba(eta):
    rng = np.random.default_rng(3)
    v = _upper(rng, 20_000)
    wi = _vec(v)
    t, refracts = optics.refract_heckbert(wi, Z, mi.Float(eta))
    f, cos_theta_t, _, eta_ti = mi.fresnel(wi.z, mi.Float(eta))
    reference = _np(mi.refract(wi, cos_theta_t, eta_ti))
    t, refracts = _np(t), refracts.numpy()
    # Mitsuba reports total internal reflection as F = 1.
    mitsuba_refracts = f.numpy() < 1
    assert np.mean(refracts == mitsuba_refracts) > 0.9999
    both = refracts & mitsuba_refracts
    # Toward grazing refraction float32's rounding in cos(theta_2) grows like
    # 1 / cos(theta_2), and the two orders of operations part by more.
    steep = both & (np.abs(reference[2]) > 0.05)
    assert steep.sum() > 1000
    np.testing.assert_allclose(t[:, steep], reference[:, steep], atol=2e-6)
    np.testing.assert_allclose(t[:, both], reference[:, both], atol=1e-3)


@pytest.mark.parametrize("eta", ETAS)
def test05_whitted_agrees_with_heckbert(eta):
    rng = np.random.default_rng(4)
    v = _upper(rng, 20_000, min_cos=1e-2)
    n = _upper(rng, 20_000)
    count = min(v.shape[1], n.shape[1])
    v, n = v[:, :count], n[:, :count]
    # Arbitrary normals on the viewer's side.
    facing = np.einsum("ij,ij->j", n, v) > 0.01
    v, n = v[:, facing], n[:, facing]
    # In float64: the comparison is of the formulas, not of float32's rounding near
    # grazing refraction.
    v64, n64 = _vec(v, mi.Vector3d), _vec(n, mi.Vector3d)
    heckbert, ok_h = optics.refract_heckbert(v64, n64, mi.Float64(eta))
    whitted, ok_w = optics.refract_whitted(v64, n64, mi.Float64(eta))
    heckbert, whitted = _np(heckbert), _np(whitted)
    ok_h, ok_w = ok_h.numpy(), ok_w.numpy()
    assert np.all(ok_w <= ok_h)  # Whitted's form fails where Heckbert's does, or earlier
    both = ok_h & ok_w
    assert both.sum() > 400
    length = np.linalg.norm(whitted[:, both], axis=0)
    cos_theta_2 = -np.einsum("ij,ij->j", heckbert[:, both], n[:, both])
    # Whitted's T is 1 / cos(theta_2) long, and points along Heckbert's.
    np.testing.assert_allclose(length * cos_theta_2, 1.0, rtol=1e-9)
    np.testing.assert_allclose(whitted[:, both] / length, heckbert[:, both], atol=1e-10)


def test06_eta_one_passes_straight():
    rng = np.random.default_rng(5)
    v, n = _upper(rng, 10_000), _upper(rng, 10_000)
    count = min(v.shape[1], n.shape[1])
    v, n = v[:, :count], n[:, :count]
    facing = np.einsum("ij,ij->j", n, v) > 0
    v, n = v[:, facing], n[:, facing]
    t, refracts = optics.refract_heckbert(_vec(v), _vec(n), mi.Float(1.0))
    assert refracts.numpy().all()
    np.testing.assert_allclose(_np(t), -v, atol=1e-6)


def test07_critical_angle_and_total_internal_reflection():
    eta = 1 / 1.5  # from inside glass (1.5) out into air
    theta_c = np.asin(1 / 1.5)
    assert np.degrees(theta_c) == pytest.approx(41.81, abs=5e-3)
    assert optics.critical_angle(mi.Float64(eta)).numpy()[0] == pytest.approx(theta_c, rel=1e-12)
    # No total internal reflection into a denser medium, at any angle.
    assert optics.critical_angle(mi.Float(1.5)).numpy()[0] == pytest.approx(np.pi / 2)

    # float64: just before the critical angle the ray refracts, just past it it does not.
    offsets = np.array([-1e-3, -1e-7, 1e-7, 1e-3])
    theta = theta_c + offsets
    v = mi.Vector3d(np.sin(theta), 0.0 * theta, np.cos(theta))
    t, refracts = optics.refract_heckbert(v, Z64, mi.Float64(eta))
    assert refracts.numpy().tolist() == [True, True, False, False]
    tir = optics.total_internal_reflection(v.z, mi.Float64(eta)).numpy()
    assert tir.tolist() == [False, False, True, True]
    whitted, ok = optics.refract_whitted(v, Z64, mi.Float64(eta))
    assert ok.numpy().tolist() == [True, True, False, False]

    # At the critical angle itself (in float32, where the lanes around it round either
    # way): no NaN or infinity, in the values or the derivatives; T grazes the surface.
    theta = theta_c + np.linspace(-1e-5, 1e-5, 201)
    angle = mi.Float(theta)
    eta32 = mi.Float(eta)
    dr.enable_grad(angle, eta32)
    v = mi.Vector3f(dr.sin(angle), 0.0, dr.cos(angle))
    for refract in (optics.refract_heckbert, optics.refract_whitted):
        t, refracts = refract(v, Z, eta32)
        total = dr.sum(t.x + t.y + t.z)
        dr.backward(total)
        values = _np(t)
        grads = [dr.grad(angle).numpy(), dr.grad(eta32).numpy()]
        assert np.all(np.isfinite(values)), refract.__name__
        assert all(np.all(np.isfinite(g)) for g in grads), refract.__name__
        dr.clear_grad(angle)
        dr.clear_grad(eta32)
    t, refracts = optics.refract_heckbert(v, Z, eta32)
    grazing = _np(t)[:, refracts.numpy()]
    assert grazing.shape[1] > 0
    assert np.abs(grazing[2]).max() < 1e-2  # cos(theta_2) -> 0


@pytest.mark.parametrize("eta_1,eta_2", [(1.0, 1.5), (1.5, 1.0), (1.0, 2.4), (1.33, 1.0)])
def test08_h_t_refracts_l_into_v(eta_1, eta_2):
    rng = np.random.default_rng(6)
    v = _upper(rng, 20_000)
    l = _upper(rng, 20_000)
    count = min(v.shape[1], l.shape[1])
    v, l = v[:, :count], l[:, :count]
    l[2] = -l[2]  # the light on the far side
    h = optics.transmission_half_vector(_vec(l, mi.Vector3d), _vec(v, mi.Vector3d), eta_1, eta_2)
    h_np = _np(h)
    np.testing.assert_allclose(np.linalg.norm(h_np, axis=0), 1.0, rtol=1e-12)
    # Where a facet of normal H_t exists (V.H_t > 0 > L.H_t), refracting the light
    # through it -- arriving along -L from the eta_2 side -- gives V.
    exists = (np.einsum("ij,ij->j", v, h_np) > 1e-3) & (np.einsum("ij,ij->j", l, h_np) < -1e-3)
    assert exists.mean() > 0.1
    t, refracts = optics.refract_heckbert(_vec(l, mi.Vector3d), -h, mi.Float64(eta_1 / eta_2))
    t, refracts = _np(t), refracts.numpy()
    assert refracts[exists].all()
    np.testing.assert_allclose(t[:, exists], v[:, exists], atol=1e-9)
    # The sign rule: H_t is on the viewer's side of the facet, and +(eta_2 L + eta_1 V)
    # exactly when eta_1 > eta_2.
    raw = eta_2 * l + eta_1 * v
    sign = np.sign(np.einsum("ij,ij->j", raw, h_np))
    assert np.all(sign == (1 if eta_1 > eta_2 else -1))
    # Light straight behind a face-on surface: H_t is the surface normal.
    h = optics.transmission_half_vector(mi.Vector3f(0, 0, -1), mi.Vector3f(0, 0, 1),
                                        eta_1, eta_2)
    np.testing.assert_allclose(_np(h)[:, 0], [0, 0, 1], atol=1e-7)


@pytest.mark.parametrize("eta", (1.5, 2.4))
def test09_refract_local_from_inside(eta):
    rng = np.random.default_rng(7)
    v = _upper(rng, 10_000)
    outside = optics.refract_local(_vec(v), mi.Float(eta))
    inside_v = v * np.array([[1], [1], [-1]])
    inside = optics.refract_local(_vec(inside_v), mi.Float(eta))
    np.testing.assert_allclose(outside[2].numpy(), eta)
    np.testing.assert_allclose(inside[2].numpy(), 1 / eta, rtol=1e-6)
    reference, refracts = optics.refract_heckbert(_vec(v), Z, mi.Float(1 / eta))
    assert np.array_equal(inside[1].numpy(), refracts.numpy())
    mirrored = _np(reference) * np.array([[1], [1], [-1]])
    np.testing.assert_allclose(_np(inside[0]), mirrored, atol=5e-6)
    assert np.all(_np(inside[0])[2, inside[1].numpy()] > 0)  # out, through +z
