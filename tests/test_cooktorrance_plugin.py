"""Tests of the `lumo_cooktorrance` BSDF plugin, in the manner of Mitsuba's own BSDF tests.

test01-02  chi-square test of the importance sampling (and that the harness can fail)
test03-04  eval / pdf / eval_pdf / sample agree with each other and vanish below the horizon
test05     eval is the model's function with the plugin's properties and options
test06     `mi.traverse` exposes kd, ks, roughness and eta as differentiable
test07     bad properties raise, naming the property and the value
test08     a rendered sphere against the float64 reference, pixel by pixel
test09     Mitsuba's integrators (direct, path, prb) render it like `lumo_whitted`
"""

from __future__ import annotations

import itertools

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from bsdf_helpers import directions as _directions
from bsdf_helpers import interaction as _interaction
from bsdf_helpers import vec as _vec
from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain
from test_cooktorrance_models import ref_cook_torrance

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)
from lumo.models import cook_torrance as model
from lumo.models import fresnel as fresnel_model
from lumo.models import microfacet


def _bsdf(**props):
    return mi.load_dict({"type": "lumo_cooktorrance", **props})








# ---------------------------------------------------------------------------
# 1. Chi-square test of sample() against pdf()
# ---------------------------------------------------------------------------

CHI2_ROUGHNESS = (0.05, 0.2, 0.6)
CHI2_COS_THETA = (0.9, 0.5, 0.15)
# kd = 0: the specular lobe alone (chosen with probability 1); kd = 0.3 with ks = 1: a
# mixture in which the diffuse lobe is chosen most of the time.
CHI2_KD = (0.0, 0.3)
CHI2_CASES = list(itertools.product(microfacet.DISTRIBUTIONS, CHI2_ROUGHNESS, CHI2_COS_THETA,
                                    CHI2_KD))


def _chi2(plugin_type, props, cos_theta):
    wi = [float(np.sqrt(1.0 - cos_theta**2)), 0.0, float(cos_theta)]
    sample_func, pdf_func = BSDFAdapter(plugin_type, {"type": plugin_type, **props}, wi=wi)
    # ires = 16: the m = 0.05 lobe spans about two bins of the 101-bin grid, so the
    # pdf's integral over a bin needs a fine rule.
    return ChiSquareTest(
        domain=SphericalDomain(),
        sample_func=sample_func,
        pdf_func=pdf_func,
        sample_dim=3,
        sample_count=2_000_000,
        res=101,
        ires=16,
    )


@pytest.mark.parametrize("distribution,roughness,cos_theta,kd", CHI2_CASES)
def test01_chi2(distribution, roughness, cos_theta, kd):
    props = {"kd": kd, "ks": 1.0, "roughness": roughness, "distribution": distribution}
    chi2 = _chi2("lumo_cooktorrance", props, cos_theta)
    assert chi2.run(significance_level=0.01, test_count=len(CHI2_CASES), quiet=True), \
        chi2.messages


def _wrong_pdf_plugins():
    """Subclasses of lumo_cooktorrance whose pdf() lies, registered under test-only names."""
    cls = type(_bsdf())

    class WrongRoughnessPdf(cls):
        # A normalised density of the wrong width: the lobe of roughness 1.1 m.
        def pdf(self, ctx, si, wo, active=True):
            v, p = si.wi, self._specular_probability(si.wi)
            pdf = (1.0 - p) * mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf += p * model.specular_pdf(v, wo, 1.1 * self.roughness, self.distribution)
            return dr.select(active & (v.z > 0) & (wo.z > 0), pdf, 0.0)

    class NoJacobianPdf(cls):
        # The density of the half vector, D cos, without the 1/(4 V.H) of the map H -> L.
        def pdf(self, ctx, si, wo, active=True):
            v, p = si.wi, self._specular_probability(si.wi)
            h, _ = model.half_vector(v, wo)
            pdf = (1.0 - p) * mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf += p * microfacet.half_vector_pdf(h, self.roughness, self.distribution)
            return dr.select(active & (v.z > 0) & (wo.z > 0), pdf, 0.0)

    mi.register_bsdf("lumo_ct_test_wrong_roughness_pdf", lambda props: WrongRoughnessPdf(props))
    mi.register_bsdf("lumo_ct_test_no_jacobian_pdf", lambda props: NoJacobianPdf(props))
    return {"roughness": "lumo_ct_test_wrong_roughness_pdf",
            "jacobian": "lumo_ct_test_no_jacobian_pdf"}


@pytest.mark.parametrize("wrong", ["roughness", "jacobian"])
@pytest.mark.parametrize("roughness", CHI2_ROUGHNESS)
def test02_chi2_rejects_wrong_pdf(roughness, wrong):
    plugin_type = _wrong_pdf_plugins()[wrong]
    props = {"kd": 0.0, "ks": 1.0, "roughness": roughness}
    chi2 = _chi2(plugin_type, props, 0.5)
    assert not chi2.run(significance_level=0.01, test_count=len(CHI2_CASES), quiet=True)


# ---------------------------------------------------------------------------
# 2. eval, pdf, eval_pdf and sample agree
# ---------------------------------------------------------------------------

PROPS = {"kd": [0.2, 0.4, 0.6], "ks": 0.5, "roughness": 0.2, "eta": 1.6}
OPTIONS = list(itertools.product(model.CONVENTIONS, microfacet.DISTRIBUTIONS,
                                 fresnel_model.FRESNELS, microfacet.MASKINGS))


@pytest.mark.parametrize("distribution", microfacet.DISTRIBUTIONS)
@pytest.mark.parametrize("roughness", CHI2_ROUGHNESS)
def test03_eval_pdf(roughness, distribution):
    bsdf = _bsdf(**{**PROPS, "roughness": roughness, "distribution": distribution})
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


@pytest.mark.parametrize("distribution", microfacet.DISTRIBUTIONS)
@pytest.mark.parametrize("roughness", CHI2_ROUGHNESS)
def test04_sample(roughness, distribution):
    bsdf = _bsdf(**{**PROPS, "roughness": roughness, "distribution": distribution})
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
    assert np.all(~ok[(wi_np[2] < 0) | (wo_z < 0)])
    assert np.all(np.isfinite(weight))
    # Both lobes were sampled, and labelled.
    glossy = bs.sampled_type.numpy() == int(mi.BSDFFlags.GlossyReflection)
    assert 0 < glossy.sum() < count
    np.testing.assert_array_equal(bs.sampled_component.numpy()[glossy], 1)


# ---------------------------------------------------------------------------
# 3. eval is the model
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("convention,distribution,fresnel,masking", OPTIONS)
def test05_eval_is_the_model(convention, distribution, fresnel, masking):
    options = {"convention": convention, "distribution": distribution, "fresnel": fresnel,
               "masking": masking}
    bsdf = _bsdf(**PROPS, **options)
    rng = np.random.default_rng(3)
    v, l = _directions(rng, 5000), _directions(rng, 5000)
    v, l = v.astype(np.float32).astype(np.float64), l.astype(np.float32).astype(np.float64)
    got = bsdf.eval(mi.BSDFContext(), _interaction(_vec(v)), _vec(l)).numpy().T
    # si.wi is the direction to the viewer, wo the direction to the light.
    expected = ref_cook_torrance(v.T, l.T, np.array(PROPS["kd"]), PROPS["ks"],
                                 PROPS["roughness"], PROPS["eta"], **options)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6 * expected.max())


def test05b_defaults_are_the_notes_choices():
    bsdf = _bsdf()
    assert (bsdf.convention, bsdf.distribution, bsdf.fresnel, bsdf.masking) == (
        "cook1982", "beckmann", "exact", "vcavity")


# ---------------------------------------------------------------------------
# 4. traverse
# ---------------------------------------------------------------------------

KEYS = ("kd", "ks", "roughness", "eta")


def test06_traverse():
    bsdf = _bsdf(**PROPS)
    params = mi.traverse(bsdf)
    assert set(KEYS) <= set(params.keys())
    for key in KEYS:
        assert params.flags(key) == mi.ParamFlags.Differentiable, key
        assert not params.flags(key) & mi.ParamFlags.NonDifferentiable, key
    # ... and gradients do reach each of them through eval().
    si = _interaction(mi.Vector3f(0.3, 0.1, 0.9**0.5))
    wo = mi.Vector3f(-0.25, -0.1, (1 - 0.0725) ** 0.5)
    for key in KEYS:
        dr.enable_grad(params[key])
        params.update()
        dr.backward(dr.sum(bsdf.eval(mi.BSDFContext(), si, wo), axis=None))
        grad = dr.grad(params[key])
        assert dr.all(dr.isfinite(grad), axis=None) and dr.any(grad != 0, axis=None), key
        dr.disable_grad(params[key])


# ---------------------------------------------------------------------------
# 5. Validation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("props,message", [
    ({"roughness": 0.0}, "property 'roughness' must be > 0, got 0"),
    ({"roughness": -0.1}, "property 'roughness' must be > 0, got -0.1"),
    ({"eta": 0.0}, "property 'eta' must be > 0, got 0"),
    ({"ks": -1.0}, "property 'ks' must be >= 0, got -1"),
    ({"kd": {"type": "rgb", "value": [0.1, -0.5, 0.2]}},
     r"property 'kd' must be >= 0 in every channel, got \[0.1, -0.5, 0.2\]"),
    ({"convention": "walter"}, "property 'convention' must be one of .*, got 'walter'"),
    ({"distribution": "phong"}, "property 'distribution' must be one of .*, got 'phong'"),
    ({"fresnel": "conductor"}, "property 'fresnel' must be one of .*, got 'conductor'"),
    ({"masking": "none"}, "property 'masking' must be one of .*, got 'none'"),
])
def test07_bad_properties_raise(props, message):
    with pytest.raises(Exception, match="lumo_cooktorrance: " + message):
        _bsdf(**props)


# ---------------------------------------------------------------------------
# 6. A rendered sphere against the float64 reference
# ---------------------------------------------------------------------------

W = H = 40
LIGHT = np.array([2.0, 1.5, 3.0])
INTENSITY = 20.0
AMBIENT = 0.25
KD = np.array([0.2, 0.35, 0.6])
T = mi.ScalarTransform4f


def _sphere_scene(bsdf, integrator, sampler=None):
    return mi.load_dict({
        "type": "scene",
        "integrator": integrator,
        "sensor": {
            "type": "orthographic",
            "to_world": T().look_at(origin=[0.2, 0.3, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ T().scale([1.2, 1.2, 1]),
            "sampler": sampler or {"type": "stratified", "sample_count": 1, "jitter": False},
            "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
        },
        "mat": {"type": "lumo_cooktorrance", "id": "mat", **bsdf},
        "sphere": {"type": "sphere", "bsdf": {"type": "ref", "id": "mat"}},
        "light": {"type": "point", "position": LIGHT.tolist(),
                  "intensity": {"type": "rgb", "value": [INTENSITY] * 3}},
    })


def _local(frame_n, w):
    """The components of `w` in an orthonormal frame whose third axis is `frame_n`."""
    helper = np.where(np.abs(frame_n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = helper - np.sum(helper * frame_n, 1, keepdims=True) * frame_n
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(frame_n, t)
    return np.stack([np.sum(w * t, 1), np.sum(w * b, 1), np.sum(w * frame_n, 1)], axis=1)


@pytest.mark.parametrize("roughness,eta", [(0.1, 1.5), (0.4, 2.4)])
def test08_render_matches_reference(roughness, eta):
    options = {"convention": "cook1982", "distribution": "beckmann", "fresnel": "exact",
               "masking": "vcavity"}
    bsdf = {"kd": {"type": "rgb", "value": KD.tolist()}, "ks": 0.8, "roughness": roughness,
            "eta": eta, **options}
    scene = _sphere_scene(bsdf, {"type": "lumo_whitted",
                                 "ambient": {"type": "rgb", "value": [AMBIENT] * 3}})
    image = np.asarray(mi.render(scene, spp=1), dtype=np.float64).reshape(-1, 3)

    # The pixel centres' rays, then the sphere, the frame and the shading in float64.
    j, i = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    film = mi.Point2f(((i + 0.5) / W).ravel(), ((j + 0.5) / H).ravel())
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, film, mi.Point2f(0.5, 0.5))
    o = ray.o.numpy().T.astype(np.float64)
    d = ray.d.numpy().T.astype(np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = np.sum(o * d, 1)
    disc = b * b - (np.sum(o * o, 1) - 1.0)
    inside = disc > 0.05  # rays well inside the silhouette
    t = -b - np.sqrt(np.where(inside, disc, 0.0))
    p = o + t[:, None] * d
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    to_light = LIGHT - p
    r2 = np.sum(to_light**2, 1)
    v = _local(n, -d)
    l = _local(n, to_light / np.sqrt(r2)[:, None])
    shading = ref_cook_torrance(v, l, KD, 0.8, roughness, eta, **options)
    expected = AMBIENT * KD + INTENSITY / r2[:, None] * shading

    assert inside.sum() > 0.4 * W * H
    assert shading[inside].max() > 5 * np.median(shading[inside])  # there is a highlight
    rel = np.abs(image[inside] - expected[inside]) / np.abs(expected[inside])
    assert rel.max() < 5e-5, f"max relative error {rel.max():.2e}"  # measured 4.5e-6


# ---------------------------------------------------------------------------
# 7. Mitsuba's integrators render lumo_cooktorrance like lumo_whitted
# ---------------------------------------------------------------------------

INTEGRATORS = {
    "direct": {"type": "direct", "hide_emitters": True},
    "path": {"type": "path", "max_depth": 2, "hide_emitters": True},
    "prb": {"type": "prb", "max_depth": 2, "hide_emitters": True},
}


@pytest.mark.parametrize("integrator", list(INTEGRATORS))
def test09_render_point_light(integrator):
    bsdf = {"kd": {"type": "rgb", "value": KD.tolist()}, "ks": 0.5, "roughness": 0.2,
            "eta": 1.5}
    sampler = {"type": "independent", "sample_count": 4}
    whitted = {"type": "lumo_whitted", "hide_emitters": True}
    ref = np.array(mi.render(_sphere_scene(bsdf, whitted, sampler), seed=5, spp=4))
    img = np.array(mi.render(_sphere_scene(bsdf, INTEGRATORS[integrator], sampler), seed=5,
                             spp=4))
    lit = ref > 1e-3 * ref.max()
    assert lit.sum() > 0.2 * ref.size
    rel = np.abs(img - ref)[lit] / ref[lit]
    assert rel.max() < 1e-5, rel.max()
    assert np.abs(img - ref)[~lit].max() <= 1e-5 * ref.max()
