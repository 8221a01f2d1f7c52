"""The `lumo_cooktorrance` BSDF plugin: its case of the common checks (`CASE`, run by
test_plugin_bsdfs.py), and what is its own.

CASE       chi-square test of the sampling, for each distribution, and its rejection of a
           lobe of the wrong width and of a pdf without the Jacobian of H -> L; eval / pdf /
           eval_pdf / sample, both lobes sampled and labelled; `mi.traverse` (kd, ks,
           roughness, eta); bad properties raise, naming the property and the value;
           Mitsuba's integrators (direct, path, prb) render it like `lumo_whitted`
test01     eval is the model's function with the plugin's properties and options
test02     the defaults are the notes' choices
test03     a rendered sphere against the float64 reference, pixel by pixel
"""

from __future__ import annotations

import functools
import itertools

import drjit as dr
import harness
import mitsuba as mi
import numpy as np
import pytest
from harness import BadProps, Case, Chi2, EvalPdf, Render, Sample, Traverse
from references import ref_cook_torrance

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)
from lumo.models import cook_torrance as model
from lumo.models import fresnel as fresnel_model
from lumo.models import microfacet

PROPS = {"kd": [0.2, 0.4, 0.6], "ks": 0.5, "roughness": 0.2, "eta": 1.6}
OPTIONS = list(itertools.product(model.CONVENTIONS, microfacet.DISTRIBUTIONS,
                                 fresnel_model.FRESNELS, microfacet.MASKINGS))


def _bsdf(**props):
    return mi.load_dict({"type": "lumo_cooktorrance", **props})


# ---------------------------------------------------------------------------
# Chi-square test of sample() against pdf()
# ---------------------------------------------------------------------------

CHI2_ROUGHNESS = (0.05, 0.2, 0.6)
CHI2_COS_THETA = (0.9, 0.5, 0.15)
# kd = 0: the specular lobe alone (chosen with probability 1); kd = 0.3 with ks = 1: a
# mixture in which the diffuse lobe is chosen most of the time.
CHI2_KD = (0.0, 0.3)
CHI2_CASES = list(itertools.product(microfacet.DISTRIBUTIONS, CHI2_ROUGHNESS, CHI2_COS_THETA,
                                    CHI2_KD))
CHI2_SAMPLES = 2_000_000


def _wrong_pdf_plugins():
    """Subclasses of lumo_cooktorrance whose pdf() lies, registered under test-only names."""
    cls = type(_bsdf())

    class WrongRoughnessPdf(cls):
        # A normalised density of the wrong width: the lobe of roughness 1.1 m.
        def pdf(self, ctx, si, wo, active=True):
            v, p = si.wi, self._specular_probability(si.wi, self._at(si))
            pdf = (1.0 - p) * mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf += p * model.specular_pdf(v, wo, 1.1 * self.roughness, self.distribution)
            return dr.select(active & (v.z > 0) & (wo.z > 0), pdf, 0.0)

    class NoJacobianPdf(cls):
        # The density of the half vector, D cos, without the 1/(4 V.H) of the map H -> L.
        def pdf(self, ctx, si, wo, active=True):
            v, p = si.wi, self._specular_probability(si.wi, self._at(si))
            h, _ = model.half_vector(v, wo)
            pdf = (1.0 - p) * mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf += p * microfacet.half_vector_pdf(h, self.roughness, self.distribution)
            return dr.select(active & (v.z > 0) & (wo.z > 0), pdf, 0.0)

    mi.register_bsdf("lumo_ct_test_wrong_roughness_pdf", lambda props: WrongRoughnessPdf(props))
    mi.register_bsdf("lumo_ct_test_no_jacobian_pdf", lambda props: NoJacobianPdf(props))
    return {"roughness": "lumo_ct_test_wrong_roughness_pdf",
            "jacobian": "lumo_ct_test_no_jacobian_pdf"}


def _wrong_pdf(wrong):
    return _wrong_pdf_plugins()[wrong]


# ---------------------------------------------------------------------------
# A sphere under a point light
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


def _integrators_scene(integrator):
    """The sphere, sampled at random, for Mitsuba's integrators against lumo_whitted."""
    bsdf = {"kd": {"type": "rgb", "value": KD.tolist()}, "ks": 0.5, "roughness": 0.2,
            "eta": 1.5}
    return _sphere_scene(bsdf, integrator, {"type": "independent", "sample_count": 4})


AGREEMENT = [(f"m{roughness:g}-{distribution}",
              {**PROPS, "roughness": roughness, "distribution": distribution})
             for roughness in CHI2_ROUGHNESS for distribution in microfacet.DISTRIBUTIONS]

CASE = Case(
    name="cooktorrance",
    plugin="lumo_cooktorrance",
    chi2=tuple(
        Chi2(f"{distribution}-m{roughness:g}-cos{cos_theta:g}-kd{kd:g}",
             {"kd": kd, "ks": 1.0, "roughness": roughness, "distribution": distribution},
             cos_theta, CHI2_SAMPLES, len(CHI2_CASES))
        for distribution, roughness, cos_theta, kd in CHI2_CASES
    ),
    chi2_wrong_pdf=tuple(
        Chi2(f"{wrong}-m{roughness:g}", {"kd": 0.0, "ks": 1.0, "roughness": roughness}, 0.5,
             CHI2_SAMPLES, len(CHI2_CASES), wrong_pdf=functools.partial(_wrong_pdf, wrong))
        for roughness in CHI2_ROUGHNESS for wrong in ("roughness", "jacobian")
    ),
    eval_pdf=tuple(EvalPdf(id, props, seed=1, count=10_000, one_sided=True)
                   for id, props in AGREEMENT),
    # Both lobes are sampled, and labelled.
    sample=tuple(Sample(id, props, seed=2, count=10_000, one_sided=True,
                        labels={1: mi.BSDFFlags.GlossyReflection})
                 for id, props in AGREEMENT),
    traverse=(Traverse("", PROPS, keys=("kd", "ks", "roughness", "eta"),
                       objective=harness.eval_at_one_pair),),
    bad_props=(
        BadProps("roughness-0", {"roughness": 0.0}, "property 'roughness' must be > 0, got 0"),
        BadProps("roughness-negative", {"roughness": -0.1},
                 "property 'roughness' must be > 0, got -0.1"),
        BadProps("eta-0", {"eta": 0.0}, "property 'eta' must be > 0, got 0"),
        BadProps("ks-negative", {"ks": -1.0}, "property 'ks' must be >= 0, got -1"),
        BadProps("kd-negative", {"kd": {"type": "rgb", "value": [0.1, -0.5, 0.2]}},
                 r"property 'kd' must be >= 0 in every channel, got \[0.1, -0.5, 0.2\]"),
        BadProps("roughness-texels", {"roughness": {
                     "type": "bitmap", "raw": True,
                     "data": mi.TensorXf(np.array([[[0.0], [0.2]]], dtype=np.float32))}},
                 "property 'roughness' must be > 0 in every texel, got texels from 0 to 0.2"),
        BadProps("ks-rgb", {"ks": {"type": "rgb", "value": [0.1, 0.2, 0.3]}},
                 "property 'ks' must be a number \\(<float>\\), got "),
        BadProps("convention", {"convention": "walter"},
                 "property 'convention' must be one of .*, got 'walter'"),
        BadProps("distribution", {"distribution": "phong"},
                 "property 'distribution' must be one of .*, got 'phong'"),
        BadProps("fresnel", {"fresnel": "conductor"},
                 "property 'fresnel' must be one of .*, got 'conductor'"),
        BadProps("masking", {"masking": "none"},
                 "property 'masking' must be one of .*, got 'none'"),
    ),
    point_light=(Render("sphere", _integrators_scene),),
)


# ---------------------------------------------------------------------------
# 1. eval is the model
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("convention,distribution,fresnel,masking", OPTIONS)
def test01_eval_is_the_model(convention, distribution, fresnel, masking):
    options = {"convention": convention, "distribution": distribution, "fresnel": fresnel,
               "masking": masking}
    bsdf = _bsdf(**PROPS, **options)
    rng = np.random.default_rng(3)
    v, l = harness.directions(rng, 5000), harness.directions(rng, 5000)
    v, l = v.astype(np.float32).astype(np.float64), l.astype(np.float32).astype(np.float64)
    got = bsdf.eval(mi.BSDFContext(), harness.interaction(harness.vec(v)),
                    harness.vec(l)).numpy().T
    # si.wi is the direction to the viewer, wo the direction to the light.
    expected = ref_cook_torrance(v.T, l.T, np.array(PROPS["kd"]), PROPS["ks"],
                                 PROPS["roughness"], PROPS["eta"], **options)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6 * expected.max())


def test02_defaults_are_the_notes_choices():
    bsdf = _bsdf()
    assert (bsdf.convention, bsdf.distribution, bsdf.fresnel, bsdf.masking) == (
        "cook1982", "beckmann", "exact", "vcavity")


# ---------------------------------------------------------------------------
# 3. A rendered sphere against the float64 reference
# ---------------------------------------------------------------------------


def _local(frame_n, w):
    """The components of `w` in an orthonormal frame whose third axis is `frame_n`."""
    helper = np.where(np.abs(frame_n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = helper - np.sum(helper * frame_n, 1, keepdims=True) * frame_n
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(frame_n, t)
    return np.stack([np.sum(w * t, 1), np.sum(w * b, 1), np.sum(w * frame_n, 1)], axis=1)


@pytest.mark.parametrize("roughness,eta", [(0.1, 1.5), (0.4, 2.4)])
def test03_render_matches_reference(roughness, eta):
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
