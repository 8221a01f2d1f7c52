"""float32 against float64 across the stress matrix's ranges: lumo's models (Dr.Jit, float32)
against float64 NumPy references written from MODELS.md, at the same inputs (each
direction and parameter rounded to float32 first, so that only the arithmetic differs).

The error measure is `|f32 - f64| / max(|f64|, 1e-6 max|f64|)`: relative, with a floor of
a millionth of the largest value in the sample (the far tail of a lobe, where the value
is 1e-6 of its peak or less, is held to that absolute error). The tolerances, each
about twice the largest error measured over 20000 direction pairs per case:

- Phong (`half`, `mirror`; `lecture`, `energy`): `2e-7 (1 + n)`, at least 1e-5 (from
  1e-5 at `n <= 50` to 2e-2 at `n = 1e5`; the floor is for the mirror lobe's `R.V`
  near 0, a dot product's cancellation). A power of `n` multiplies the rounding of its
  base (about 6e-8, a float32 unit in the last place) by `n`; no formula avoids that in
  float32 once the base itself is rounded (`H.N` from a normalised float32 sum).
- Cook-Torrance (every convention, distribution, Fresnel and masking; roughness 1e-3
  to 1): 2e-5 for `eta >= 1` (`eta = 1.0001` included, thanks to Fresnel's `g - c`
  written as `(eta - 1)(eta + 1)/(g + c)`), 1e-3 from inside (`eta < 1`), where Fresnel's
  `g = sqrt(eta^2 + c^2 - 1)` is ill-conditioned near the critical angle.
- Hall's smooth part (`n = n_t` to 1e5, both sides): `2e-7 (1 + n)`, at least 1e-5, as
  Phong; at `eta = 1.0001`, at least `1e-5 sqrt(1 + n)` (5e-5 measured at `n = 100`):
  `H_t`, the normalised `eta L + V`, loses precision as `L` nears `-V` and `eta` 1.
"""

from __future__ import annotations

import itertools

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from references import ref_cook_torrance, ref_hall

import lumo  # noqa: F401  (activates the variant)
from lumo.models import cook_torrance as ct
from lumo.models import hall, phong

EXPONENTS = [1.0, 10.0, 100.0, 1e3, 1e4, 1e5]
ROUGHNESS = [1e-3, 3e-3, 1e-2, 0.1, 0.5, 1.0]
ETAS = [1.0001, 1.33, 1.5, 2.42, 4.0, 1 / 1.0001, 1 / 1.33, 1 / 1.5, 1 / 2.42, 1 / 4.0]
COUNT = 20000


def f32(x):
    """`x` rounded to float32, as float64."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def pairs(rng, spread, count=COUNT):
    """Viewer directions over the upper hemisphere and light directions scattered by
    `spread` about their mirror images (where a narrow lobe is), rows, float32-exact."""
    v = rng.normal(size=(count, 3))
    v[:, 2] = np.abs(v[:, 2])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    l = np.array([-1, -1, 1]) * v + spread * rng.normal(size=(count, 3))
    l[:, 2] = np.abs(l[:, 2])
    l /= np.linalg.norm(l, axis=1, keepdims=True)
    return f32(v), f32(l)


def vec(a):
    return mi.Vector3f(a[:, 0], a[:, 1], a[:, 2])


def value(x):
    """A parameter as the plugins hold it: opaque, so every value shares one kernel."""
    return dr.opaque(mi.Float, x)


def colour(x):
    return dr.opaque(mi.Color3f, x)


def error(got, ref):
    scale = np.abs(ref).max()
    assert scale > 0
    return float(np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1e-6 * scale)))


def ref_phong(v, l, ks, n, lobe, normalization):
    """The notes' Phong (MODELS.md section 1), specular part, cosine weighted, float64."""
    if lobe == "half":
        h = (v + l) / np.linalg.norm(v + l, axis=1, keepdims=True)
        c = h[:, 2]
    else:
        c = np.sum(l * [-1, -1, 1] * v, axis=1)
    specular = ks * np.maximum(c, 0) ** n
    if normalization == "lecture":
        value = specular
    else:
        scale = (n + 8) / (8 * np.pi) if lobe == "half" else (n + 2) / (2 * np.pi)
        value = specular * scale * l[:, 2]
    return np.where((v[:, 2] > 0) & (l[:, 2] > 0), value, 0.0)


@pytest.mark.parametrize("n", EXPONENTS)
def test_phong(n):
    rng = np.random.default_rng(int(n))
    v, l = pairs(rng, min(0.3, 3 / np.sqrt(n)))
    for lobe, normalization in itertools.product(phong.LOBES, phong.NORMALIZATIONS):
        got = phong.phong(vec(v), vec(l), colour(0.0), value(1.0), value(n), lobe,
                          normalization).numpy()[0]
        err = error(got, ref_phong(v, l, 1.0, n, lobe, normalization))
        assert err <= max(2e-7 * (1 + n), 1e-5), (lobe, normalization, err)


@pytest.mark.parametrize("m", ROUGHNESS)
def test_cook_torrance(m):
    rng = np.random.default_rng(int(1e4 * m))
    v, l = pairs(rng, min(0.3, 3 * m))
    for eta, options in itertools.product(ETAS, itertools.product(
            ct.CONVENTIONS, ("beckmann", "ggx"), ("exact", "schlick"), ("vcavity", "smith"))):
        got = ct.cook_torrance(vec(v), vec(l), colour(0.0), value(1.0), value(m),
                               value(eta), *options).numpy()[0]
        ref = ref_cook_torrance(v, l, np.zeros(3), 1.0, float(f32(m)), float(f32(eta)),
                                *options)[:, 0]
        err = error(got, ref)
        assert err <= (2e-5 if eta >= 1 else 1e-3), (eta, options, err)


@pytest.mark.parametrize("n", [1.0, 100.0, 1e4, 1e5])
@pytest.mark.parametrize("eta", [1.0001, 1.5, 4.0])
def test_hall(n, eta):
    rng = np.random.default_rng(int(n) + int(10 * eta))
    v, l = pairs(rng, min(0.3, 3 / np.sqrt(n)))
    # Both sides, and lights beyond the surface (transmission).
    v[::2, 2] *= -1
    l[1::3, 2] *= -1
    kd, kdt = np.array([0.3, 0.2, 0.1]), np.array([0.1, 0.2, 0.3])
    got = hall.hall(vec(v), vec(l), colour(kd.tolist()), value(0.4), value(n),
                    colour(kdt.tolist()), value(0.5), value(n), value(eta)).numpy()
    ref = ref_hall(v.T, l.T, f32(kd), float(f32(0.4)), n, f32(kdt), 0.5, n, float(f32(eta)))
    err = error(got, ref)
    assert err <= max(2e-7 * (1 + n), 1e-5 * (np.sqrt(1 + n) if eta < 1.01 else 1)), err
