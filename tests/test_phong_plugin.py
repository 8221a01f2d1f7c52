"""Tests of the `lumo_phong` BSDF plugin, in the manner of Mitsuba's own BSDF tests.

test01-02  chi-square test of the importance sampling (and that the harness can fail)
test03-04  eval / pdf / eval_pdf / sample agree with each other and vanish below the horizon
test05     `mi.traverse` exposes kd, ks and n as differentiable
test06-07  directional albedo of the `energy` normalization
test08     reciprocity of the `energy` normalization
test09-10  Mitsuba's integrators (direct, path, prb) render it like `lumo_whitted`
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from bsdf_helpers import directions as _directions
from bsdf_helpers import interaction as _interaction
from bsdf_helpers import vec as _vec
from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)
from lumo.models import phong as model

LOBES = ("half", "mirror")
NORMALIZATIONS = ("lecture", "energy")


def _bsdf(**props):
    return mi.load_dict({"type": "lumo_phong", **props})








# ---------------------------------------------------------------------------
# 1. Chi-square test of sample() against pdf()
# ---------------------------------------------------------------------------

CHI2_EXPONENTS = (2.0, 20.0, 200.0)
CHI2_COS_THETA = (0.9, 0.3)
CHI2_CASES = len(LOBES) * len(NORMALIZATIONS) * len(CHI2_EXPONENTS) * len(CHI2_COS_THETA)
# kd = 0.3, ks = 0.7: the specular lobe is chosen with probability 0.7.
CHI2_PROPS = {"kd": 0.3, "ks": 0.7}


def _chi2(plugin_type, props, cos_theta):
    wi = [float(np.sqrt(1.0 - cos_theta**2)), 0.0, float(cos_theta)]
    sample_func, pdf_func = BSDFAdapter(plugin_type, {"type": plugin_type, **props}, wi=wi)
    # ires = 16: with the default 4 the trapezoid rule misses the n = 200 lobes by
    # enough to reject a correct pdf at grazing incidence.
    return ChiSquareTest(
        domain=SphericalDomain(),
        sample_func=sample_func,
        pdf_func=pdf_func,
        sample_dim=3,
        sample_count=2_000_000,
        res=101,
        ires=16,
    )


@pytest.mark.parametrize("cos_theta", CHI2_COS_THETA)
@pytest.mark.parametrize("n", CHI2_EXPONENTS)
@pytest.mark.parametrize("normalization", NORMALIZATIONS)
@pytest.mark.parametrize("lobe", LOBES)
def test01_chi2(lobe, normalization, n, cos_theta):
    props = {**CHI2_PROPS, "n": n, "lobe": lobe, "normalization": normalization}
    chi2 = _chi2("lumo_phong", props, cos_theta)
    assert chi2.run(significance_level=0.01, test_count=CHI2_CASES, quiet=True), chi2.messages


def _wrong_pdf_plugins():
    """Subclasses of lumo_phong whose pdf() lies, registered under test-only names."""
    phong_cls = type(_bsdf())

    class ScaledPdf(phong_cls):
        def pdf(self, ctx, si, wo, active=True):
            return 0.7 * super().pdf(ctx, si, wo, active)

    class WrongExponentPdf(phong_cls):
        # A normalised density of the wrong shape: the lobe of exponent 1.25 n.
        def pdf(self, ctx, si, wo, active=True):
            v, p = si.wi, self._specular_probability(si.wi)
            pdf = (1.0 - p) * mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf += p * model.lobe_pdf(v, wo, 1.25 * self.n, self.lobe)
            return dr.select(active & (v.z > 0) & (wo.z > 0), pdf, 0.0)

    mi.register_bsdf("lumo_phong_test_scaled_pdf", lambda props: ScaledPdf(props))
    mi.register_bsdf("lumo_phong_test_wrong_exponent_pdf", lambda props: WrongExponentPdf(props))
    return {
        "scaled": "lumo_phong_test_scaled_pdf",
        "exponent": "lumo_phong_test_wrong_exponent_pdf",
    }


@pytest.mark.parametrize("wrong", ["scaled", "exponent"])
@pytest.mark.parametrize("lobe", LOBES)
def test02_chi2_rejects_wrong_pdf(lobe, wrong):
    plugin_type = _wrong_pdf_plugins()[wrong]
    props = {**CHI2_PROPS, "n": 20.0, "lobe": lobe, "normalization": "energy"}
    chi2 = _chi2(plugin_type, props, 0.9)
    assert not chi2.run(significance_level=0.01, test_count=CHI2_CASES, quiet=True), chi2.messages


# ---------------------------------------------------------------------------
# 2. eval, pdf, eval_pdf and sample agree
# ---------------------------------------------------------------------------

PROPS = {"kd": [0.2, 0.4, 0.6], "ks": 0.5, "n": 20.0}


@pytest.mark.parametrize("normalization", NORMALIZATIONS)
@pytest.mark.parametrize("lobe", LOBES)
def test03_eval_pdf(lobe, normalization):
    bsdf = _bsdf(**PROPS, lobe=lobe, normalization=normalization)
    rng = np.random.default_rng(1)
    wi_np, wo_np = _directions(rng, 10_000), _directions(rng, 10_000)
    ctx, si, wo = mi.BSDFContext(), _interaction(_vec(wi_np)), _vec(wo_np)

    value = bsdf.eval(ctx, si, wo).numpy()
    pdf = bsdf.pdf(ctx, si, wo).numpy()
    value_2, pdf_2 = bsdf.eval_pdf(ctx, si, wo)
    np.testing.assert_allclose(value_2.numpy(), value, rtol=1e-6, atol=0)
    np.testing.assert_allclose(pdf_2.numpy(), pdf, rtol=1e-6, atol=0)

    below = (wi_np[2] < 0) | (wo_np[2] < 0)
    assert 0 < below.sum() < below.size
    assert np.all(pdf[below] == 0) and np.all(value[:, below] == 0)
    assert np.all(pdf[~below] > 0) and np.all(value[:, ~below] > 0)
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(pdf))


@pytest.mark.parametrize("normalization", NORMALIZATIONS)
@pytest.mark.parametrize("lobe", LOBES)
def test04_sample(lobe, normalization):
    bsdf = _bsdf(**PROPS, lobe=lobe, normalization=normalization)
    rng = np.random.default_rng(2)
    count = 10_000
    wi_np = _directions(rng, count)
    ctx, si = mi.BSDFContext(), _interaction(_vec(wi_np))
    u = rng.random(size=(3, count))
    bs, weight = bsdf.sample(ctx, si, mi.Float(u[0]), mi.Point2f(u[1], u[2]))

    value, pdf = bsdf.eval_pdf(ctx, si, bs.wo)
    weight, value, pdf = weight.numpy(), value.numpy(), pdf.numpy()
    bs_pdf, wo_z = bs.pdf.numpy(), bs.wo.z.numpy()

    np.testing.assert_allclose(np.linalg.norm(bs.wo.numpy(), axis=0), 1.0, rtol=1e-5)
    np.testing.assert_allclose(bs_pdf, pdf, rtol=1e-5, atol=0)
    ok = pdf > 0
    assert ok.sum() > count // 3
    np.testing.assert_allclose(weight[:, ok], value[:, ok] / pdf[ok], rtol=1e-5, atol=0)
    assert np.all(weight[:, ~ok] == 0)
    # Every sample from below the horizon, or landing below it, has weight 0.
    assert np.all(~ok[(wi_np[2] < 0) | (wo_z < 0)])
    assert np.all(np.isfinite(weight))


# ---------------------------------------------------------------------------
# 3. traverse
# ---------------------------------------------------------------------------


def test05_traverse():
    bsdf = _bsdf(**PROPS, lobe="half", normalization="energy")
    params = mi.traverse(bsdf)
    assert {"kd", "ks", "n"} <= set(params.keys())
    for key in ("kd", "ks", "n"):
        # ParamFlags.Differentiable is 0: differentiable means no NonDifferentiable bit.
        assert params.flags(key) == mi.ParamFlags.Differentiable, key
        assert not params.flags(key) & mi.ParamFlags.NonDifferentiable, key
    # ... and gradients do reach each of them through eval().
    si = _interaction(mi.Vector3f(0.3, 0.1, 0.9**0.5))
    wo = mi.Vector3f(-0.25, -0.1, (1 - 0.0725) ** 0.5)
    for key in ("kd", "ks", "n"):
        dr.enable_grad(params[key])
        params.update()
        dr.backward(dr.sum(bsdf.eval(mi.BSDFContext(), si, wo)))
        grad = dr.grad(params[key])
        assert dr.all(dr.isfinite(grad), axis=None) and dr.any(grad != 0, axis=None), key
        dr.disable_grad(params[key])


# ---------------------------------------------------------------------------
# 4. Energy: directional albedo of the `energy` normalization
# ---------------------------------------------------------------------------


def _albedo(bsdf, cos_theta=1.0, count=1 << 22):
    """MC estimate (uniform hemisphere sampling) of the integral of eval(), and its error."""
    rng = mi.PCG32(size=count, initstate=7)
    wo = mi.warp.square_to_uniform_hemisphere(mi.Point2f(rng.next_float32(), rng.next_float32()))
    wi = mi.Vector3f((1 - cos_theta**2) ** 0.5, 0.0, cos_theta)
    f = bsdf.eval(mi.BSDFContext(), _interaction(wi), wo).numpy() * (2 * np.pi)
    return f.mean(axis=1), f.std(axis=1) / np.sqrt(count)


def _blinn_albedo_at_normal_incidence(n):
    """The closed-form albedo of ks (n+8)/(8 pi) (H.N)^n (N.L) at normal incidence.

    The exact normalisation there is (n+2)(n+4) / (8 pi (2^(-n/2) + n)); the usual
    (n+8)/(8 pi) of MODELS.md is an approximation of it that overshoots by up to 7.5%.
    """
    return (n + 8) * (2 ** (-n / 2) + n) / ((n + 2) * (n + 4))


@pytest.mark.parametrize("n", [1.0, 10.0, 100.0])
def test06_albedo_specular_half(n):
    # MODELS.md's energy form of the Blinn lobe is the usual approximation: its albedo
    # is the closed form above (1.024, 1.075, 1.018), not at most 1. This pins it down.
    bsdf = _bsdf(kd=0.0, ks=1.0, n=n, lobe="half", normalization="energy")
    albedo, error = _albedo(bsdf)
    assert np.all(error < 5e-3), error
    expected = _blinn_albedo_at_normal_incidence(n)
    assert np.all(np.abs(albedo - expected) <= 4 * error), (albedo, expected, error)
    assert expected <= 1.075


@pytest.mark.parametrize("n", [1.0, 10.0, 100.0])
def test06_albedo_specular_mirror(n):
    # The mirror lobe's (n+2)/(2 pi) is exact at normal incidence: albedo <= 1.
    bsdf = _bsdf(kd=0.0, ks=1.0, n=n, lobe="mirror", normalization="energy")
    albedo, error = _albedo(bsdf)
    assert np.all(error < 5e-3), error
    assert np.all(albedo <= 1.0 + 4 * error), (albedo, error)


def test07_albedo_diffuse():
    bsdf = _bsdf(kd=1.0, ks=0.0, n=20.0, lobe="half", normalization="energy")
    albedo, error = _albedo(bsdf)
    assert np.all(error < 1e-3)
    np.testing.assert_array_less(np.abs(albedo - 1.0), 4 * error)


# ---------------------------------------------------------------------------
# 5. Reciprocity of the `energy` normalization
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1.0, 20.0, 200.0])
@pytest.mark.parametrize("lobe", LOBES)
def test08_reciprocity(lobe, n):
    bsdf = _bsdf(kd=[0.2, 0.4, 0.6], ks=0.8, n=n, lobe=lobe, normalization="energy")
    rng = np.random.default_rng(3)
    wi_np, wo_np = _directions(rng, 10_000, upper=True), _directions(rng, 10_000, upper=True)
    wi, wo, ctx = _vec(wi_np), _vec(wo_np), mi.BSDFContext()
    f_io = bsdf.eval(ctx, _interaction(wi), wo).numpy() / wo_np[2]
    f_oi = bsdf.eval(ctx, _interaction(wo), wi).numpy() / wi_np[2]
    assert np.all(f_io > 0)
    np.testing.assert_allclose(f_io, f_oi, rtol=1e-5, atol=0)


# ---------------------------------------------------------------------------
# 6. Mitsuba's integrators render lumo_phong like lumo_whitted
# ---------------------------------------------------------------------------

INTEGRATORS = {
    "direct": {"type": "direct", "hide_emitters": True},
    "path": {"type": "path", "max_depth": 2, "hide_emitters": True},
    "prb": {"type": "prb", "max_depth": 2, "hide_emitters": True},
}
WHITTED = {"type": "lumo_whitted", "hide_emitters": True}
T = mi.ScalarTransform4f

POINT_LIGHT = {
    "type": "point",
    "position": [2.0, 2.0, 3.0],
    "intensity": {"type": "rgb", "value": [10.0, 10.0, 10.0]},
}
AREA_LIGHT = {
    "type": "rectangle",
    "to_world": T().look_at(origin=[1.5, 1.5, 2.5], target=[0, 0, 0], up=[0, 1, 0]).scale(0.8),
    "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5.0, 5.0, 5.0]}},
}


def _scene(integrator, light, lobe="half"):
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": integrator,
            "sensor": {
                "type": "perspective",
                "fov": 30,
                "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                "film": {
                    "type": "hdrfilm",
                    "width": 32,
                    "height": 32,
                    "rfilter": {"type": "box"},
                    "pixel_format": "rgb",
                },
                "sampler": {"type": "independent", "sample_count": 4},
            },
            "sphere": {
                "type": "sphere",
                "bsdf": {
                    "type": "lumo_phong",
                    "kd": [0.2, 0.4, 0.6],
                    "ks": 0.5,
                    "n": 20.0,
                    "lobe": lobe,
                    "normalization": "energy",
                },
            },
            "light": light,
        }
    )


@pytest.mark.parametrize("lobe", LOBES)
@pytest.mark.parametrize("integrator", list(INTEGRATORS))
def test09_render_point_light(integrator, lobe):
    ref = np.array(mi.render(_scene(WHITTED, POINT_LIGHT, lobe), seed=5, spp=4))
    img = np.array(mi.render(_scene(INTEGRATORS[integrator], POINT_LIGHT, lobe), seed=5, spp=4))
    lit = ref > 1e-3 * ref.max()
    assert lit.sum() > 0.2 * ref.size  # the sphere is lit over a good part of the image
    assert ref.max() > 2 * np.median(ref[lit])  # ... and has a highlight
    # Measured: bit-identical (max relative difference 0) on LLVM.
    rel = np.abs(img - ref)[lit] / ref[lit]
    assert rel.max() < 1e-5, rel.max()
    assert np.abs(img - ref)[~lit].max() <= 1e-5 * ref.max()


def _renders(integrator, seeds, spp=64):
    """Independent renders of the area-light scene, one per seed, as an array."""
    scene = _scene(integrator, AREA_LIGHT)
    return np.array([np.array(mi.render(scene, seed=seed, spp=spp)) for seed in seeds])


def _mean_and_error(samples):
    """Mean over the first axis and its standard error, from the spread of the samples."""
    return samples.mean(axis=0), samples.std(axis=0, ddof=1) / np.sqrt(len(samples))


@pytest.mark.parametrize("integrator", list(INTEGRATORS))
def test10_render_area_light(integrator):
    # Independent seeds for the two integrators, so that their errors are independent.
    ref_renders = _renders(WHITTED, range(16))
    img_renders = _renders(INTEGRATORS[integrator], range(100, 116))
    # Compared in 4 x 4 blocks of 8 x 8 pixels (RGB), and over the whole image.
    for reduce in (
        lambda r: r.reshape(len(r), 4, 8, 4, 8, 3).mean(axis=(2, 4)),
        lambda r: r.mean(axis=(1, 2)),
    ):
        ref, ref_error = _mean_and_error(reduce(ref_renders))
        img, img_error = _mean_and_error(reduce(img_renders))
        error = np.sqrt(ref_error**2 + img_error**2)
        lit = ref > 1e-3 * ref.max()
        assert lit.sum() >= 3
        assert np.all(error[lit] < 0.02 * ref[lit])  # enough samples for the test to mean much
        z = np.abs(img - ref)[lit] / error[lit]
        assert z.max() < 5.0, z.max()
        assert np.abs(img - ref)[~lit].max(initial=0) <= 1e-3 * ref.max()
