"""The Phong maths (lumo.models.phong) against a float64 NumPy reference."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from lumo.models import phong as model

rng = np.random.default_rng(7)


def random_directions(count, upper=True):
    v = rng.normal(size=(count, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if upper:
        v[:, 2] = np.abs(v[:, 2])
    return v


def to_dr(v):
    return mi.Vector3f(v[:, 0], v[:, 1], v[:, 2])


def reference(v, l, kd, ks, n, lobe, normalization):
    N = np.array([0.0, 0.0, 1.0])
    cos_l = l @ N
    if lobe == "half":
        h = (v + l) / np.linalg.norm(v + l, axis=1, keepdims=True)
        c = h @ N
    else:
        r = 2 * cos_l[:, None] * N - l
        c = np.sum(r * v, axis=1)
    # The lobe is 0 wherever its cosine is not positive (also for n = 0).
    lobe_value = np.where(c > 0, np.abs(c) ** n, 0.0)
    if normalization == "lecture":
        value = kd[None] * cos_l[:, None] + ks * lobe_value[:, None]
    else:
        scale = (n + 8) / (8 * np.pi) if lobe == "half" else (n + 2) / (2 * np.pi)
        value = (kd[None] / np.pi + ks * scale * lobe_value[:, None]) * cos_l[:, None]
    above = (v[:, 2] > 0) & (cos_l > 0)
    return np.where(above[:, None], value, 0.0)


@pytest.mark.parametrize("lobe", model.LOBES)
@pytest.mark.parametrize("normalization", model.NORMALIZATIONS)
@pytest.mark.parametrize("n", [0.0, 1.0, 37.5, 1000.0])
def test_phong_matches_float64_reference(lobe, normalization, n):
    v, l = random_directions(4000), random_directions(4000)
    kd, ks = np.array([0.1, 0.5, 0.9]), 0.7
    got = model.phong(to_dr(v), to_dr(l), mi.Color3f(*map(float, kd)), ks, n, lobe, normalization)
    got = np.array([np.asarray(got.x), np.asarray(got.y), np.asarray(got.z)]).T
    expected = reference(v, l, kd, ks, n, lobe, normalization)
    np.testing.assert_allclose(got, expected, rtol=2e-5, atol=1e-6 * max(1.0, n))


def test_below_the_surface_is_black():
    v = random_directions(100)
    l = random_directions(100)
    l[:, 2] *= -1
    got = model.phong(to_dr(v), to_dr(l), mi.Color3f(0.5), 1.0, 10.0)
    assert np.all(np.asarray(got.x) == 0)


def test_safe_pow_has_finite_derivatives_at_zero():
    c = mi.Float(0.0, 0.5, -0.2, 1.0)
    n = mi.Float(3.0)
    dr.enable_grad(c, n)
    y = model.safe_pow(c, n)
    dr.backward(dr.sum(y))
    for g in (dr.grad(c), dr.grad(n)):
        assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(y), [0.0, 0.125, 0.0, 1.0], rtol=1e-6)
    # d/dn c^n = c^n log c
    np.testing.assert_allclose(float(dr.grad(n)[0]), 0.125 * np.log(0.5), rtol=1e-5)


def test_half_vector_undefined_when_light_opposes_viewer():
    v = mi.Vector3f(0.0, 0.6, 0.8)
    value = model.blinn_lobe(v, -v, 10.0)
    assert float(value[0]) == 0.0
