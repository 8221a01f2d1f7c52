"""The `lumo_phong` BSDF plugin: its case of the common checks (`CASE`, run by
test_plugin_bsdfs.py), and what is its own.

CASE       chi-square test of the sampling, for both lobes and normalizations, and its
           rejection of a scaled pdf and of a lobe of the wrong exponent; eval / pdf /
           eval_pdf / sample; `mi.traverse` (kd, ks, n); the `energy` normalization's
           reciprocity and directional albedo; Mitsuba's integrators (direct, path, prb)
           render it like `lumo_whitted`, under a point light and an area light
test01     the closed-form albedo of the Blinn lobe's energy form overshoots 1 by at
           most 7.5%
"""

from __future__ import annotations

import functools

import drjit as dr
import harness
import mitsuba as mi
import pytest
from harness import Albedo, Case, Chi2, EvalPdf, Reciprocity, Render, Sample, Traverse

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)
from lumo.models import phong as model

LOBES = ("half", "mirror")
NORMALIZATIONS = ("lecture", "energy")

# ---------------------------------------------------------------------------
# Chi-square test of sample() against pdf()
# ---------------------------------------------------------------------------

CHI2_EXPONENTS = (2.0, 20.0, 200.0)
CHI2_COS_THETA = (0.9, 0.3)
CHI2_CASES = len(LOBES) * len(NORMALIZATIONS) * len(CHI2_EXPONENTS) * len(CHI2_COS_THETA)
CHI2_SAMPLES = 2_000_000
# kd = 0.3, ks = 0.7: the specular lobe is chosen with probability 0.7.
CHI2_PROPS = {"kd": 0.3, "ks": 0.7}


def _wrong_pdf_plugins():
    """Subclasses of lumo_phong whose pdf() lies, registered under test-only names."""
    phong_cls = type(mi.load_dict({"type": "lumo_phong"}))

    class ScaledPdf(phong_cls):
        def pdf(self, ctx, si, wo, active=True):
            return 0.7 * super().pdf(ctx, si, wo, active)

    class WrongExponentPdf(phong_cls):
        # A normalised density of the wrong shape: the lobe of exponent 1.25 n.
        def pdf(self, ctx, si, wo, active=True):
            v, p = si.wi, self._specular_probability(si.wi, self._at(si))
            pdf = (1.0 - p) * mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf += p * model.lobe_pdf(v, wo, 1.25 * self.n, self.lobe)
            return dr.select(active & (v.z > 0) & (wo.z > 0), pdf, 0.0)

    mi.register_bsdf("lumo_phong_test_scaled_pdf", lambda props: ScaledPdf(props))
    mi.register_bsdf("lumo_phong_test_wrong_exponent_pdf", lambda props: WrongExponentPdf(props))
    return {
        "scaled": "lumo_phong_test_scaled_pdf",
        "exponent": "lumo_phong_test_wrong_exponent_pdf",
    }


def _wrong_pdf(wrong):
    return _wrong_pdf_plugins()[wrong]


CHI2 = tuple(
    Chi2(f"{lobe}-{normalization}-n{n:g}-cos{cos_theta:g}",
         {**CHI2_PROPS, "n": n, "lobe": lobe, "normalization": normalization}, cos_theta,
         CHI2_SAMPLES, CHI2_CASES)
    for lobe in LOBES for normalization in NORMALIZATIONS for n in CHI2_EXPONENTS
    for cos_theta in CHI2_COS_THETA
)
CHI2_WRONG_PDF = tuple(
    Chi2(f"{wrong}-{lobe}", {**CHI2_PROPS, "n": 20.0, "lobe": lobe, "normalization": "energy"},
         0.9, CHI2_SAMPLES, CHI2_CASES, wrong_pdf=functools.partial(_wrong_pdf, wrong))
    for lobe in LOBES for wrong in ("scaled", "exponent")
)

# ---------------------------------------------------------------------------
# eval, pdf, eval_pdf and sample; traverse
# ---------------------------------------------------------------------------

PROPS = {"kd": [0.2, 0.4, 0.6], "ks": 0.5, "n": 20.0}
AGREEMENT = [(f"{lobe}-{normalization}", {**PROPS, "lobe": lobe, "normalization": normalization})
             for lobe in LOBES for normalization in NORMALIZATIONS]

# ---------------------------------------------------------------------------
# Energy: directional albedo of the `energy` normalization
# ---------------------------------------------------------------------------

ALBEDO_EXPONENTS = (1.0, 10.0, 100.0)


def _blinn_albedo_at_normal_incidence(n):
    """The closed-form albedo of ks (n+8)/(8 pi) (H.N)^n (N.L) at normal incidence.

    The exact normalisation there is (n+2)(n+4) / (8 pi (2^(-n/2) + n)); the usual
    (n+8)/(8 pi) of MODELS.md is an approximation of it that overshoots by up to 7.5%.
    """
    return (n + 8) * (2 ** (-n / 2) + n) / ((n + 2) * (n + 4))


ALBEDO = (
    # MODELS.md's energy form of the Blinn lobe is the usual approximation: its albedo
    # is the closed form above (1.024, 1.075, 1.018), not at most 1. This pins it down.
    *(Albedo(f"specular-half-n{n:g}",
             {"kd": 0.0, "ks": 1.0, "n": n, "lobe": "half", "normalization": "energy"},
             max_error=5e-3, expected=_blinn_albedo_at_normal_incidence(n))
      for n in ALBEDO_EXPONENTS),
    # The mirror lobe's (n+2)/(2 pi) is exact at normal incidence: albedo <= 1.
    *(Albedo(f"specular-mirror-n{n:g}",
             {"kd": 0.0, "ks": 1.0, "n": n, "lobe": "mirror", "normalization": "energy"},
             max_error=5e-3, at_most=1.0)
      for n in ALBEDO_EXPONENTS),
    Albedo("diffuse", {"kd": 1.0, "ks": 0.0, "n": 20.0, "lobe": "half", "normalization": "energy"},
           max_error=1e-3, expected=1.0),
)

# ---------------------------------------------------------------------------
# Mitsuba's integrators render lumo_phong like lumo_whitted
# ---------------------------------------------------------------------------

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


def _point_light_scene(lobe):
    return lambda integrator: _scene(integrator, POINT_LIGHT, lobe)


CASE = Case(
    name="phong",
    plugin="lumo_phong",
    chi2=CHI2,
    chi2_wrong_pdf=CHI2_WRONG_PDF,
    eval_pdf=tuple(EvalPdf(id, props, seed=1, count=10_000, one_sided=True)
                   for id, props in AGREEMENT),
    sample=tuple(Sample(id, props, seed=2, count=10_000, one_sided=True)
                 for id, props in AGREEMENT),
    traverse=(Traverse("", {**PROPS, "lobe": "half", "normalization": "energy"},
                       keys=("kd", "ks", "n"), objective=harness.eval_at_one_pair),),
    reciprocity=tuple(
        Reciprocity(f"{lobe}-n{n:g}", {"kd": [0.2, 0.4, 0.6], "ks": 0.8, "n": n, "lobe": lobe,
                                       "normalization": "energy"}, seed=3, count=10_000,
                    rtol=1e-5)
        for lobe in LOBES for n in (1.0, 20.0, 200.0)
    ),
    albedo=ALBEDO,
    point_light=tuple(Render(lobe, _point_light_scene(lobe), highlight=2.0) for lobe in LOBES),
    area_light=(Render("half", lambda integrator: _scene(integrator, AREA_LIGHT)),),
)


@pytest.mark.parametrize("n", ALBEDO_EXPONENTS)
def test01_blinn_albedo_overshoots_by_at_most_7_5_percent(n):
    assert _blinn_albedo_at_normal_incidence(n) <= 1.075
