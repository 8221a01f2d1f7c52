"""The `lumo_hall` BSDF plugin: its case of the common checks (`CASE`, run by
test_plugin_bsdfs.py), and what is its own.

CASE       chi-square test of the smooth lobes' sampling, from both sides, and its
           rejection of a pdf without the eta^2 of the Jacobian; eval / pdf / eval_pdf /
           sample agree, the smooth part's density is positive for every pair of
           directions, a delta sample weighs the sum of the weights; `mi.traverse`
           exposes all nine coefficients as differentiable, and gradients reach each of
           them; bad property values are refused, naming the property
test01     eval is the notes' formula (a float64 NumPy reference), from either side
test02     the delta components: S with weight K_s', T with K_t' (attached to eta), and
           after total internal reflection all to S
test03     the refracted direction's derivative in eta (forward mode)
test04     Mitsuba's path tracer, branching at random, renders a glass sphere like
           lumo_whitted's deterministic ray tree (lumo_hall's and Mitsuba's dielectric)
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from harness import BadProps, Case, Chi2, EvalPdf, Sample, Traverse, directions, interaction, vec
from references import ref_hall

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)
from lumo.models import hall as model
from lumo.models import optics

SMOOTH = {"kd": [0.3, 0.2, 0.1], "ks": 0.4, "n": 20.0, "kdt": [0.1, 0.2, 0.3], "kt": 0.5,
          "nt": 30.0, "ks_mirror": 0.0, "kt_refract": 0.0}
FULL = {**SMOOTH, "ks_mirror": 0.2, "kt_refract": 0.7, "eta": 1.5}
KEYS = ("kd", "ks", "n", "kdt", "kt", "nt", "ks_mirror", "kt_refract", "eta")

ONLY_S = mi.BSDFContext(mi.TransportMode.Radiance, +mi.BSDFFlags.DeltaReflection)
ONLY_T = mi.BSDFContext(mi.TransportMode.Radiance, +mi.BSDFFlags.DeltaTransmission)


def _bsdf(**props):
    return mi.load_dict({"type": "lumo_hall", **props})


# ---------------------------------------------------------------------------
# The case of the common checks
# ---------------------------------------------------------------------------

# (id, properties, cos(theta_i)): both sides (a negative cosine is a viewer inside), the
# transmitted highlight alone at high and low exponents and large and small eta.
CHI2_CASES = [
    ("smooth-cos0.8", SMOOTH, 0.8),
    ("smooth-cos-0.6", SMOOTH, -0.6),
    ("kt-nt5-eta2.4-cos0.3",
     {"kt": 1.0, "nt": 5.0, "eta": 2.4, "ks_mirror": 0.0, "kt_refract": 0.0}, 0.3),
    ("kt-nt200-eta1.5-cos-0.9",
     {"kt": 1.0, "nt": 200.0, "eta": 1.5, "ks_mirror": 0.0, "kt_refract": 0.0}, -0.9),
    ("kt-nt20-eta1.05-cos0.5",
     {"kt": 1.0, "nt": 20.0, "eta": 1.05, "ks_mirror": 0.0, "kt_refract": 0.0}, 0.5),
]
CHI2_SAMPLES = 1_000_000


def _wrong_jacobian():
    """A subclass of lumo_hall whose transmitted highlight's pdf lacks the eta^2 of the
    Jacobian |d H / d L|, registered under a test-only name, and that name."""
    hall_cls = type(_bsdf())

    class WrongJacobian(hall_cls):
        def _smooth_pdf(self, v, l, p, q):
            pdf = super()._smooth_pdf(v, l, p, q)
            return dr.select(v.z * l.z < 0, pdf / dr.square(q.eta), pdf)

    mi.register_bsdf("lumo_hall_test_wrong_jacobian", lambda props: WrongJacobian(props))
    return "lumo_hall_test_wrong_jacobian"


# A delta sample's weight is K_s' or K_t' over its probability of being chosen,
# w / (w / total) = total, since K_s' + K_t' is the same with or without TIR.
DELTA_WEIGHT = (np.mean(FULL["kd"]) + FULL["ks"] + np.mean(FULL["kdt"]) + FULL["kt"]
                + FULL["ks_mirror"] + FULL["kt_refract"])


def _gradient_objective(bsdf):
    """The smooth part and both delta samples, at directions where every term is alive:
    v above, l above (reflection) and below (transmission), v inside at a steep angle
    (T exists) and at a shallow one (TIR)."""
    v = mi.Vector3f([0.3, 0.2, 0.0], [0.1, 0.0, 0.3], [0.949, 0.98, -0.954])
    l = mi.Vector3f([-0.25, -0.2, 0.1], [-0.1, 0.1, 0.1], [0.963, -0.975, 0.99])
    v_tir = mi.Vector3f(0.9, 0.0, -0.4359)
    si = interaction(dr.normalize(v))
    total = dr.sum(bsdf.eval(mi.BSDFContext(), si, dr.normalize(l)), axis=None)
    for ctx in (ONLY_S, ONLY_T):
        bs, w = bsdf.sample(ctx, si, mi.Float(0.5), mi.Point2f(0.5, 0.5))
        total += dr.sum(w, axis=None) + dr.sum(bs.wo.x + bs.wo.y + bs.wo.z)
    bs, w = bsdf.sample(ONLY_S, interaction(dr.normalize(v_tir)), mi.Float(0.5),
                        mi.Point2f(0.5, 0.5))
    return total + dr.sum(w, axis=None)


CASE = Case(
    name="hall",
    plugin="lumo_hall",
    chi2=tuple(Chi2(id, props, cos_theta, CHI2_SAMPLES, len(CHI2_CASES))
               for id, props, cos_theta in CHI2_CASES),
    chi2_wrong_pdf=(Chi2("jacobian", CHI2_CASES[2][1], CHI2_CASES[2][2], CHI2_SAMPLES,
                         len(CHI2_CASES), wrong_pdf=_wrong_jacobian),),
    # One stream (seed 12) for both: the eval check's wi and wo, then the sample check's
    # random numbers, at the same wi.
    eval_pdf=(EvalPdf("full", FULL, seed=12, count=20_000, one_sided=False),),
    sample=(Sample("full", FULL, seed=12, count=20_000, one_sided=False, weight_rtol=1e-4,
                   skip_wo=True, delta_weight=DELTA_WEIGHT),),
    traverse=(Traverse("", {**FULL, "ka": [0.1, 0.1, 0.1]}, keys=(*KEYS, "ka"),
                       objective=_gradient_objective, gradient_keys=KEYS),),
    bad_props=tuple(BadProps(name, {name: value}, f"property '{name}'")
                    for name, value in [("eta", 0.0), ("ks_mirror", 1.5), ("kt_refract", -0.1),
                                        ("nt", -1.0), ("kd", -0.2)]),
)


# ---------------------------------------------------------------------------
# 1. eval against the notes' formula
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("eta", [1.5, 2.4, 1.2])
def test01_eval_is_the_notes_formula(eta):
    props = {**FULL, "eta": eta}
    bsdf = _bsdf(**props)
    rng = np.random.default_rng(11)
    v, l = directions(rng, 20_000), directions(rng, 20_000)
    value = bsdf.eval(mi.BSDFContext(), interaction(vec(v)), vec(l)).numpy()
    expected = ref_hall(v, l, props["kd"], props["ks"], props["n"], props["kdt"],
                          props["kt"], props["nt"], eta)
    np.testing.assert_allclose(value, expected, rtol=2e-4, atol=2e-6)
    # ... and the model function the plugin wraps gives the same.
    direct = model.hall(vec(v), vec(l), mi.Color3f(props["kd"]), props["ks"], props["n"],
                        mi.Color3f(props["kdt"]), props["kt"], props["nt"], eta).numpy()
    np.testing.assert_allclose(direct, value, rtol=1e-6)
    # Light and viewer on opposite sides: the transmitted terms are used (and appear).
    opposite = v[2] * l[2] < 0
    assert np.all(value[:, opposite] >= 0) and value[:, opposite].max() > 0.1


# ---------------------------------------------------------------------------
# 2. The delta components
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("eta", [1.5, 2.4])
def test02_delta_components(eta):
    props = {**FULL, "eta": eta}
    bsdf = _bsdf(**props)
    rng = np.random.default_rng(13)
    v = directions(rng, 20_000)
    si = interaction(vec(v))
    half = mi.Float(0.5), mi.Point2f(0.5, 0.5)
    bs_s, w_s = bsdf.sample(ONLY_S, si, *half)
    bs_t, w_t = bsdf.sample(ONLY_T, si, *half)
    t_ref, refracts, eta_rel = optics.refract_local(vec(v), mi.Float(eta))
    refracts = refracts.numpy()
    inside = v[2] < 0
    assert refracts[~inside].all() and not refracts[inside].all()  # TIR from inside only
    # S: the mirror direction, always; weight K_s', plus K_t' where T does not exist.
    np.testing.assert_allclose(bs_s.wo.numpy(), v * [[-1], [-1], [1]], atol=1e-6)
    assert np.all(bs_s.pdf.numpy() == 1)
    expected_s = np.where(refracts, props["ks_mirror"], props["ks_mirror"] + props["kt_refract"])
    np.testing.assert_allclose(w_s.numpy(), np.broadcast_to(expected_s, (3, v.shape[1])),
                               rtol=1e-6)
    # T: Heckbert's direction with eta inverted inside, weight K_t'; none under TIR.
    np.testing.assert_allclose(bs_t.wo.numpy()[:, refracts], t_ref.numpy()[:, refracts],
                               atol=1e-6)
    assert np.all(bs_t.pdf.numpy()[refracts] == 1) and np.all(bs_t.pdf.numpy()[~refracts] == 0)
    np.testing.assert_allclose(w_t.numpy()[:, refracts], props["kt_refract"], rtol=1e-6)
    assert np.all(w_t.numpy()[:, ~refracts] == 0)
    np.testing.assert_allclose(bs_t.eta.numpy()[refracts], eta_rel.numpy()[refracts])
    # Energy: the two delta weights sum to K_s' + K_t' everywhere.
    np.testing.assert_allclose((w_s + w_t).numpy(), props["ks_mirror"] + props["kt_refract"],
                               rtol=1e-6)
    # The smooth part has no delta in it.
    assert bsdf.eval(ONLY_S, si, bs_s.wo).numpy().max() == 0


# ---------------------------------------------------------------------------
# 3. The refracted direction is attached to eta
# ---------------------------------------------------------------------------


def test03_refracted_direction_is_attached_to_eta():
    bsdf = _bsdf(**FULL)
    params = mi.traverse(bsdf)
    eta = params["eta"]
    dr.enable_grad(eta)
    params.update()
    v = dr.normalize(mi.Vector3f(0.5, 0.0, 0.8))
    bs, _ = bsdf.sample(ONLY_T, interaction(v), mi.Float(0.5), mi.Point2f(0.5, 0.5))
    # Propagated to the direction itself: the sample's weight reads it too, so after a
    # plain `dr.forward` it is an interior node, whose derivative is cleared.
    dr.set_grad(eta, 1.0)
    dr.forward_to(bs.wo)
    # T_x = -v_x / eta, so d T_x / d eta = v_x / eta^2.
    np.testing.assert_allclose(dr.grad(bs.wo.x).numpy(), v.x.numpy() / 1.5**2, rtol=1e-5)
    # Leave no attached parameter behind: the BSDF stays registered until collected.
    dr.disable_grad(eta)
    params.update()


# ---------------------------------------------------------------------------
# 4. Mitsuba's path tracer against lumo_whitted's ray tree
# ---------------------------------------------------------------------------


def _backdrop_texture():
    u = (np.arange(32) + 0.5) / 32
    uu, vv = np.meshgrid(u, u)
    rgb = np.stack([0.5 + 0.4 * np.sin(2 * np.pi * uu), 0.5 + 0.4 * np.cos(2 * np.pi * vv),
                    0.5 + 0.3 * np.sin(2 * np.pi * (uu + vv))], axis=-1)
    return mi.TensorXf(rgb.astype(np.float32))


GLASS = {
    "hall": {"type": "lumo_hall", "ks_mirror": 0.3, "kt_refract": 0.6, "eta": 1.5},
    "dielectric": {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0},
}


def _glass_scene(integrator, glass, eta=1.5):
    T = mi.ScalarTransform4f
    bsdf = dict(GLASS[glass])
    bsdf["eta" if glass == "hall" else "int_ior"] = eta
    return mi.load_dict({
        "type": "scene",
        "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0, 0.5, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 16}},
        "sphere": {"type": "sphere", "bsdf": bsdf},
        # An emissive, textured backdrop that reflects nothing, and a dim sky: the
        # image is what the delta rays bring back, with no diffuse inter-reflection.
        "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -3]).scale([4, 4, 1]),
                 "bsdf": {"type": "diffuse", "reflectance": 0.0},
                 "emitter": {"type": "area",
                             "radiance": {"type": "bitmap", "data": _backdrop_texture(),
                                          "raw": True}}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.25, 0.3]}},
    })


def _z_scores(a, b):
    """Per 8 x 8 block and channel, and over the image: |mean(a) - mean(b)| over the
    standard error of the difference (from the spread over renders)."""
    scores = []
    for reduce in (lambda r: r.reshape(len(r), 4, 8, 4, 8, 3).mean(axis=(2, 4)),
                   lambda r: r.mean(axis=(1, 2))):
        x, y = reduce(a), reduce(b)
        error = np.sqrt(x.var(axis=0, ddof=1) / len(x) + y.var(axis=0, ddof=1) / len(y))
        assert np.all(error < 0.02 * x.mean(axis=0))  # enough samples to mean much
        scores.append((np.abs(x.mean(axis=0) - y.mean(axis=0)) / error).max())
    return max(scores)


def _renders(scene, seeds, spp=0):
    # Opaque seeds: a literal one would compile the kernels anew for every seed.
    return np.array([np.array(mi.render(scene, seed=dr.opaque(mi.UInt32, s), spp=spp))
                     for s in seeds])


@pytest.mark.parametrize("glass", list(GLASS))
def test04_path_tracer_agrees_with_the_ray_tree(glass):
    depth = 6
    integrator = {"type": "lumo_whitted", "max_depth": depth}
    path = _glass_scene({"type": "path", "max_depth": depth, "rr_depth": 100}, glass)
    # Both estimate per pixel (the pixel footprint is sampled); the path tracer also
    # chooses S or T at random. Independent seeds, means and standard errors over runs.
    img = _renders(path, range(100, 124), spp=64)
    ref = _renders(_glass_scene(integrator, glass), range(8))
    assert _z_scores(ref, img) < 5.0
    # The comparison sees a change of eta by 0.05.
    other = _renders(_glass_scene(integrator, glass, eta=1.55), range(8))
    assert _z_scores(other, img) > 10.0
