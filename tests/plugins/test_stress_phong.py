"""lumo_phong at the edges: eval, pdf, sample and their derivatives stay finite and
non-negative for exponents up to 1e5, grazing directions, wi = -wo and the mirror
direction (the stress matrix, for the Phong model)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

EXPONENTS = [0.0, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5]
COSINES = [1e-7, 1e-4, 1e-2, 0.5, 1.0]


def bsdf(n, ks=0.5, kd=0.5, lobe="half", normalization="lecture"):
    return mi.load_dict({"type": "lumo_phong", "n": n, "ks": ks, "lobe": lobe,
                         "normalization": normalization,
                         "kd": {"type": "rgb", "value": [kd] * 3}})


def direction(cos_theta, phi):
    s = float(np.sqrt(max(0.0, 1 - cos_theta**2)))
    return [s * float(np.cos(phi)), s * float(np.sin(phi)), float(cos_theta)]


def interaction(wi):
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(wi)
    return si


def finite_nonnegative(value):
    a = np.asarray(value)
    return np.all(np.isfinite(a)) and np.all(a >= 0)


@pytest.mark.parametrize("lobe", ["half", "mirror"])
@pytest.mark.parametrize("normalization", ["lecture", "energy"])
@pytest.mark.parametrize("n", EXPONENTS)
def test_grid_of_exponents_and_grazing_directions(lobe, normalization, n):
    b = bsdf(n, lobe=lobe, normalization=normalization)
    ctx = mi.BSDFContext()
    cases = []
    for ci in COSINES:
        wi = direction(ci, 0.3)
        mirror = [-wi[0], -wi[1], wi[2]]
        cases += [(wi, direction(co, 2.0)) for co in COSINES]
        cases += [(wi, mirror), (wi, [-x for x in wi]), (wi, wi)]
    wi = mi.Vector3f(np.array([c[0] for c in cases]).T)
    wo = mi.Vector3f(np.array([c[1] for c in cases]).T)
    si = interaction(wi)
    value, pdf = b.eval_pdf(ctx, si, wo)
    assert finite_nonnegative(value) and finite_nonnegative(pdf)
    rng = np.random.default_rng(0)
    bs, weight = b.sample(ctx, si, mi.Float(rng.random(len(cases))),
                          mi.Point2f(rng.random((2, len(cases)))))
    assert finite_nonnegative(weight) and finite_nonnegative(bs.pdf)


@pytest.mark.parametrize("lobe", ["half", "mirror"])
@pytest.mark.parametrize("n", EXPONENTS)
def test_derivatives_are_finite(lobe, n):
    b = bsdf(n, lobe=lobe, normalization="energy")
    params = mi.traverse(b)
    for key in ("kd", "ks", "n"):
        dr.enable_grad(params[key])
    params.update()
    cos = np.array(COSINES)
    wi = mi.Vector3f(np.array([direction(c, 0.1) for c in cos]).T)
    wo = mi.Vector3f(np.array([[-x for x in direction(c, 0.1)[:2]] + [c] for c in cos]).T)
    value = b.eval(mi.BSDFContext(), interaction(wi), wo)
    dr.backward(dr.sum(value, axis=None))
    for key in ("kd", "ks", "n"):
        assert np.all(np.isfinite(np.asarray(dr.grad(params[key])))), key


@settings(max_examples=80, deadline=None)
@given(n=st.floats(0, 1e5), ks=st.floats(0, 1), kd=st.floats(0, 1),
       ci=st.floats(-1, 1), co=st.floats(-1, 1), phi=st.floats(0, 6.3),
       lobe=st.sampled_from(["half", "mirror"]),
       normalization=st.sampled_from(["lecture", "energy"]))
def test_property_eval_pdf_are_finite_and_nonnegative(n, ks, kd, ci, co, phi, lobe,
                                                      normalization):
    b = bsdf(n, ks, kd, lobe, normalization)
    wi = direction(abs(ci), 0.0)
    wo = direction(abs(co), phi)
    wi[2], wo[2] = float(ci), float(co)
    si = interaction(wi)
    wo = mi.Vector3f(wo)
    value, pdf = b.eval_pdf(mi.BSDFContext(), si, wo)
    assert finite_nonnegative(value) and finite_nonnegative(pdf)
    if ci <= 0 or co <= 0:
        assert np.all(np.asarray(value) == 0) and np.all(np.asarray(pdf) == 0)
