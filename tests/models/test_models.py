"""The Phong maths (lumo.models.phong) and the smooth part of Hall's model
(lumo.models.hall) against float64 NumPy references written from MODELS.md
(tests/references.py), over grids of directions (uniform, about each highlight's peak,
grazing, in the surface's plane) and parameters (exponents 0 to 1e4, eta either side of
1, the viewer on either side); Phong's safe power and half vector at their degenerate
points."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from references import ref_hall, ref_phong

from lumo.models import hall, phong

EXPONENTS = (0.0, 1.0, 37.5, 1000.0, 1e4)
# Either side of 1, up to diamond and beyond, and within 1e-4 of 1, where H_t = the
# normalised eta L + V loses precision as L nears -V.
ETAS = (1 / 4.0, 1 / 1.5, 1 / 1.0001, 1.0001, 1.33, 1.5, 2.42, 4.0)
# The cosines of the grazing directions, the surface's plane (0) included.
GRAZING = (0.0, 1e-6, 1e-4, 1e-2, 0.1)


def rtol(n):
    """The relative tolerance at exponent `n`: `max(1e-5, 3e-7 (1 + n))`.

    A power `n` multiplies the rounding of its base by `n`, and the base (`H.N`, `R.V`,
    `N.H_t`, from normalised float32 sums) is off by a few roundings (6e-8 each, near 1)
    however exact the inputs: measured 0.9e-7 n for Phong (8.5e-5 at n = 1e3, 9.2e-4 at
    1e4) and 1.2e-7 n for Hall (1.2e-4, 1.2e-3), and 1.8e-6 at most for n <= 37.5. That
    meets 1e-3 up to n = 3300; at n = 1e4 this allows 3e-3.
    """
    return max(1e-5, 3e-7 * (1 + n))


def transmission_rtol(n, eta):
    """The relative tolerance of Hall's transmitted terms: `rtol(n)`, or where `eta` is
    near 1, `3e-7 sqrt(1 + n) / |eta - 1|` if that is larger.

    At the transmitted highlight's peak the sum `eta_2 L + eta_1 V` that `H_t`
    normalises is as short as `|eta - 1|` (L nearly -V): float32's rounding of `eta L`
    and of `1/eta` (6e-8) turns `H_t` by 6e-8 / |eta - 1|, and the power's base
    `N.H_t` by `theta` (about 1/sqrt(n) in the lobe) times that, which the power
    multiplies by `n`: measured up to 8.5e-4 sqrt(1 + n) at eta = 1.0001 and 1/1.0001
    (6.4e-4 at n = 1, 8.4e-2 at n = 1e4), however exact the inputs. For every other eta
    here (|eta - 1| >= 1/4) `rtol(n)` is the larger.
    """
    return max(rtol(n), 3e-7 * np.sqrt(1 + n) / abs(eta - 1))


def _f32(x):
    """`x` rounded to float32, as float64: the reference sees the inputs lumo sees."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _unit(d):
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _vec(d):
    return mi.Vector3f(d[:, 0], d[:, 1], d[:, 2])


def _sphere(rng, count):
    """`count` unit rows, uniform over the sphere."""
    return _unit(rng.normal(size=(count, 3)))


def _scatter(rng, d, spread):
    """The unit rows `d`, each moved by a normal deviate of width `spread` (a scalar, or
    one per row)."""
    spread = np.reshape(spread, (-1, 1))
    return _unit(d + spread * rng.normal(size=d.shape))


def _grazing(rng, count):
    """`count` unit rows whose cosines with the normal are `GRAZING`'s, either sign."""
    cos = rng.choice(GRAZING, count) * rng.choice([-1.0, 1.0], count)
    sin, phi = np.sqrt(1 - cos**2), rng.uniform(0, 2 * np.pi, count)
    return np.stack([sin * np.cos(phi), sin * np.sin(phi), cos], axis=1)


def _refracted(v, eta):
    """The refraction `T` of the viewer's rays `-v` into the far side (Snell's law,
    `sin(theta_2) = sin(theta_1) / eta_rel`, `eta_rel` the far side's index over the
    viewer's), the mask of those that refract, and about `T` the angle `L` turns through
    per radian of `H_t`, `|cos(theta_1) - eta_rel cos(theta_2)| / eta_rel` (small for
    `eta` near 1, where the transmitted highlight is narrow in `L`)."""
    side = np.sign(v[:, 2])
    eta_rel = np.where(side > 0, eta, 1 / eta)
    t_xy = -v[:, :2] / eta_rel[:, None]
    sin2 = np.sum(t_xy**2, axis=1)
    cos_2 = np.sqrt(np.maximum(1 - sin2, 0))
    t = np.concatenate([t_xy, -(side * cos_2)[:, None]], axis=1)
    return t, sin2 < 1, np.abs(np.abs(v[:, 2]) - eta_rel * cos_2) / eta_rel


def direction_pairs(rng, n, eta=None, upper=False, count=3000):
    """Pairs `(v, l)` of unit rows, float32-exact: uniform pairs, the light scattered
    about the viewer's mirror image (the reflected highlight's peak) and, given `eta`,
    about the refraction of the viewer's ray (the transmitted highlight's peak, beyond
    the surface, where the ray refracts), a grazing viewer and a grazing light. The
    scatter is the lobes' width in `H`, `3 / sqrt(n)` (at most 0.3), carried over to
    `L`. Over the whole sphere, or the upper hemisphere if `upper`."""
    spread = min(0.3, 3 / np.sqrt(max(n, 1.0)))
    v_mirror = _sphere(rng, count)
    l_mirror = _scatter(rng, v_mirror * [-1, -1, 1], spread)
    l_mirror[:, 2] = np.abs(l_mirror[:, 2]) * np.sign(v_mirror[:, 2])
    vs = [_sphere(rng, count), v_mirror, _grazing(rng, count), _sphere(rng, count)]
    ls = [_sphere(rng, count), l_mirror, _sphere(rng, count), _grazing(rng, count)]
    if eta is not None:
        v = _sphere(rng, count)
        t, refracts, turn = _refracted(v, eta)
        l = _scatter(rng, t, spread * turn)
        l[:, 2] = np.abs(l[:, 2]) * -np.sign(v[:, 2])
        vs.append(v[refracts])
        ls.append(l[refracts])
    v, l = np.concatenate(vs), np.concatenate(ls)
    if upper:
        v[:, 2], l[:, 2] = np.abs(v[:, 2]), np.abs(l[:, 2])
    return _f32(v), _f32(l)


def _relative_error(got, expected, atol):
    """The smallest `rtol` with which `got` passes `assert_allclose` against `expected`
    at `atol`: the error measured."""
    excess = np.abs(got - expected) - atol
    return float(np.max(excess / np.maximum(np.abs(expected), 1e-300), initial=0.0))


# K_d's and K_dt's red channels are 0: there the value is a highlight alone, which the
# diffuse terms would otherwise hide where it is small.
KD = np.array([0.0, 0.5, 0.9])
KDT = np.array([0.0, 0.3, 0.2])


@pytest.mark.parametrize("lobe", phong.LOBES)
@pytest.mark.parametrize("normalization", phong.NORMALIZATIONS)
@pytest.mark.parametrize("n", EXPONENTS)
def test_phong_matches_float64_reference(lobe, normalization, n):
    rng = np.random.default_rng(7)
    v, l = direction_pairs(rng, n, upper=True)
    kd, ks = _f32(KD), float(_f32(0.7))
    got = phong.phong(_vec(v), _vec(l), mi.Color3f(*kd.tolist()), ks, n, lobe,
                      normalization).numpy().T
    expected = ref_phong(v, l, kd, ks, n, lobe, normalization)
    assert np.mean(expected[:, 0] > 1e-3 * ks) > 0.1  # the highlight is alive
    atol = 1e-6 * expected.max()
    print(f"phong {lobe} {normalization} n={n}: {_relative_error(got, expected, atol):.2e}")
    np.testing.assert_allclose(got, expected, rtol=rtol(n), atol=atol)


@pytest.mark.parametrize("eta", ETAS)
@pytest.mark.parametrize("n", EXPONENTS)
def test_hall_matches_float64_reference(eta, n):
    rng = np.random.default_rng(8)
    v, l = direction_pairs(rng, n, eta)
    kd, kdt = _f32(KD), _f32(KDT)
    ks, kt, eta = float(_f32(0.4)), float(_f32(0.5)), float(_f32(eta))
    got = hall.hall(_vec(v), _vec(l), mi.Color3f(*kd.tolist()), ks, n,
                    mi.Color3f(*kdt.tolist()), kt, n, eta).numpy()
    expected = ref_hall(v.T, l.T, kd, ks, n, kdt, kt, n, eta)
    # Both highlights are alive: the reflected one with light and viewer on one side,
    # the transmitted one with them on opposite sides.
    through = v[:, 2] * l[:, 2] < 0
    assert np.mean(expected[0, through] > 1e-3 * kt) > 0.1
    assert np.mean(expected[0, ~through] > 1e-3 * ks) > 0.1
    atol = 1e-6 * expected.max()
    reflection = _relative_error(got[:, ~through], expected[:, ~through], atol)
    transmission = _relative_error(got[:, through], expected[:, through], atol)
    print(f"hall eta={eta:.5g} n={n}: reflection {reflection:.2e}, "
          f"transmission {transmission:.2e}")
    np.testing.assert_allclose(got[:, ~through], expected[:, ~through], rtol=rtol(n),
                               atol=atol, err_msg="reflection")
    np.testing.assert_allclose(got[:, through], expected[:, through],
                               rtol=transmission_rtol(n, eta), atol=atol,
                               err_msg="transmission")


def test_below_the_surface_is_black():
    v, l = direction_pairs(np.random.default_rng(7), 10.0, upper=True)
    l[:, 2] *= -1
    got = phong.phong(_vec(v), _vec(l), mi.Color3f(0.5), 1.0, 10.0)
    assert np.all(got.numpy() == 0)


def test_safe_pow_has_finite_derivatives_at_zero():
    c = mi.Float(0.0, 0.5, -0.2, 1.0)
    n = mi.Float(3.0)
    dr.enable_grad(c, n)
    y = phong.safe_pow(c, n)
    dr.backward(dr.sum(y))
    for g in (dr.grad(c), dr.grad(n)):
        assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(y), [0.0, 0.125, 0.0, 1.0], rtol=1e-6)
    # d/dn c^n = c^n log c
    np.testing.assert_allclose(float(dr.grad(n)[0]), 0.125 * np.log(0.5), rtol=1e-5)


def test_half_vector_undefined_when_light_opposes_viewer():
    v = mi.Vector3f(0.0, 0.6, 0.8)
    value = phong.blinn_lobe(v, -v, 10.0)
    assert float(value[0]) == 0.0
