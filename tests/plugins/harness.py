"""The checks that every BSDF plugin of lumo's is put through, each written once, in the
manner of pbrt-v4's `TestBSDF`: a `Case` names a plugin and lists, per check, the inputs
that check runs on (none where it does not apply). Each plugin's test file defines its
case; `test_plugin_bsdfs.py` runs every check over every case.

- `Chi2`: Mitsuba's chi-square test of sample() against pdf() at one incidence; with
  `wrong_pdf`, a subclass whose pdf() lies, which the test must reject.
- `EvalPdf`, `Sample`: eval, pdf, eval_pdf and sample agree with each other, on random
  directions.
- `Traverse`: `mi.traverse` exposes the keys as differentiable, and gradients reach them.
- `BadProps`: a bad property raises, naming the plugin and the property.
- `Reciprocity`, `Albedo`: eval(wi, wo) / cos(wo) is symmetric; the directional albedo.
- `Render`: Mitsuba's integrators (direct, path, prb) render a scene like `lumo_whitted`.

The checks' assertions are not rewritten by pytest (this is no test module): those that
compare arrays go through `np.testing`, and the others carry their values in a message.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)

# ---------------------------------------------------------------------------
# Directions and interactions
# ---------------------------------------------------------------------------


def directions(rng, count, upper=False):
    """`count` uniformly distributed unit vectors, shape (3, count) (upper hemisphere
    only if `upper`)."""
    d = rng.normal(size=(3, count))
    d /= np.linalg.norm(d, axis=0)
    if upper:
        d[2] = np.abs(d[2])
    return d


def interaction(wi):
    """A surface interaction whose only content is the local direction `wi`."""
    si = dr.zeros(mi.SurfaceInteraction3f, dr.width(wi))
    si.wi = wi
    return si


def vec(d):
    """A `mi.Vector3f` from an array of shape (3, count)."""
    return mi.Vector3f(d[0], d[1], d[2])


def eval_at_one_pair(bsdf):
    """eval() at one pair of directions above the horizon, summed over the channels: a
    scalar through which the gradients of a reflection BSDF's parameters pass."""
    si = interaction(mi.Vector3f(0.3, 0.1, 0.9**0.5))
    wo = mi.Vector3f(-0.25, -0.1, (1 - 0.0725) ** 0.5)
    return dr.sum(bsdf.eval(mi.BSDFContext(), si, wo), axis=None)


# ---------------------------------------------------------------------------
# A plugin case
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """A plugin (its registered type, of which `bsdf_dict` makes a BSDF's dictionary)
    and, per check, the inputs that check runs on: none where it does not apply."""

    name: str
    plugin: str
    chi2: tuple[Chi2, ...] = ()
    chi2_wrong_pdf: tuple[Chi2, ...] = ()
    eval_pdf: tuple[EvalPdf, ...] = ()
    sample: tuple[Sample, ...] = ()
    traverse: tuple[Traverse, ...] = ()
    bad_props: tuple[BadProps, ...] = ()
    reciprocity: tuple[Reciprocity, ...] = ()
    albedo: tuple[Albedo, ...] = ()
    point_light: tuple[Render, ...] = ()
    area_light: tuple[Render, ...] = ()

    def bsdf_dict(self, props):
        return {"type": self.plugin, **props}

    def load(self, props):
        return mi.load_dict(self.bsdf_dict(props))


# ---------------------------------------------------------------------------
# 1. Chi-square test of sample() against pdf()
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Chi2:
    id: str
    props: dict
    cos_theta: float  # of the incident direction (x, 0, cos_theta); below 0: from inside
    sample_count: int
    test_count: int  # the tests in the series, for the Sidak correction of the level
    # Registers a subclass whose pdf() lies and returns its plugin type: the test rejects it.
    wrong_pdf: Callable[[], str] | None = None


def chi2_test(plugin, props, cos_theta, sample_count):
    wi = [float(np.sqrt(1.0 - cos_theta**2)), 0.0, float(cos_theta)]
    sample_func, pdf_func = BSDFAdapter(plugin, {"type": plugin, **props}, wi=wi)
    # ires = 16: the narrowest lobes tested (Phong's n = 200, Cook-Torrance's m = 0.05)
    # span about two bins of the 101-bin grid, and the default 4-point rule for the pdf's
    # integral over a bin misses them by enough to reject a correct pdf.
    return ChiSquareTest(domain=SphericalDomain(), sample_func=sample_func, pdf_func=pdf_func,
                         sample_dim=3, sample_count=sample_count, res=101, ires=16)


def check_chi2(case, spec: Chi2):
    chi2 = chi2_test(case.plugin, spec.props, spec.cos_theta, spec.sample_count)
    assert chi2.run(significance_level=0.01, test_count=spec.test_count, quiet=True), \
        chi2.messages


def check_chi2_rejects_wrong_pdf(spec: Chi2):
    chi2 = chi2_test(spec.wrong_pdf(), spec.props, spec.cos_theta, spec.sample_count)
    assert not chi2.run(significance_level=0.01, test_count=spec.test_count, quiet=True), \
        chi2.messages


# ---------------------------------------------------------------------------
# 2. eval, pdf, eval_pdf and sample agree
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalPdf:
    id: str
    props: dict
    seed: int
    count: int
    # A reflection BSDF: zero below the horizon, positive above it; otherwise the density
    # is positive for every pair of directions.
    one_sided: bool


def check_eval_pdf(case, spec: EvalPdf):
    bsdf = case.load(spec.props)
    rng = np.random.default_rng(spec.seed)
    wi_np, wo_np = directions(rng, spec.count), directions(rng, spec.count)
    ctx, si, wo = mi.BSDFContext(), interaction(vec(wi_np)), vec(wo_np)

    value = bsdf.eval(ctx, si, wo).numpy()
    pdf = bsdf.pdf(ctx, si, wo).numpy()
    value_2, pdf_2 = bsdf.eval_pdf(ctx, si, wo)
    np.testing.assert_allclose(value_2.numpy(), value, rtol=1e-6, atol=0)
    np.testing.assert_allclose(pdf_2.numpy(), pdf, rtol=1e-6, atol=0)
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(pdf)), "eval or pdf not finite"

    if spec.one_sided:
        below = (wi_np[2] < 0) | (wo_np[2] < 0)
        assert 0 < below.sum() < below.size, below.sum()
        assert np.all(pdf[below] == 0) and np.all(value[:, below] == 0), "nonzero below"
        assert np.all(pdf[~below] > 0) and np.all(value[:, ~below] > 0), "zero above"
    else:
        assert np.all(pdf > 0), f"{np.sum(pdf <= 0)} pairs of directions without density"


@dataclass(frozen=True)
class Sample:
    id: str
    props: dict
    seed: int
    count: int
    # A reflection BSDF of smooth lobes: no delta sample, every sampled direction a unit
    # vector, bs.pdf equal to pdf() for every sample (0 where it is invalid), and every
    # sample from below the horizon or landing below it invalid.
    one_sided: bool
    weight_rtol: float = 1e-5
    # Draw a set of directions between wi and the random numbers, as `EvalPdf` draws its
    # wo: the two checks then read one stream, wi shared.
    skip_wo: bool = False
    # {component index: BSDF flag}: samples of that type are some but not all, and are
    # labelled with that component.
    labels: dict = field(default_factory=dict)
    # The weight of every valid delta sample; with it, more than a tenth are delta samples.
    delta_weight: float | None = None


def check_sample(case, spec: Sample):
    bsdf = case.load(spec.props)
    rng = np.random.default_rng(spec.seed)
    count = spec.count
    wi_np = directions(rng, count)
    if spec.skip_wo:
        directions(rng, count)
    u = rng.random(size=(3, count))
    ctx, si = mi.BSDFContext(), interaction(vec(wi_np))
    bs, weight = bsdf.sample(ctx, si, mi.Float(u[0]), mi.Point2f(u[1], u[2]))

    value, pdf = bsdf.eval_pdf(ctx, si, bs.wo)
    weight, value, pdf = weight.numpy(), value.numpy(), pdf.numpy()
    wo, bs_pdf = bs.wo.numpy(), bs.pdf.numpy()
    delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta).numpy()
    valid = bs_pdf > 0
    smooth = valid & ~delta  # the valid samples that eval and pdf describe

    assert np.all(np.isfinite(weight)), "weight not finite"
    assert smooth.sum() > count // 3, smooth.sum()
    np.testing.assert_allclose(np.linalg.norm(wo[:, valid], axis=0), 1.0, rtol=1e-5)
    np.testing.assert_allclose(bs_pdf[smooth], pdf[smooth], rtol=1e-5, atol=0)
    np.testing.assert_allclose(weight[:, smooth], value[:, smooth] / pdf[smooth],
                               rtol=spec.weight_rtol, atol=0)
    assert np.all(weight[:, ~valid] == 0), "an invalid sample has a weight"

    if spec.one_sided:
        assert not delta.any(), f"{delta.sum()} delta samples"
        np.testing.assert_allclose(np.linalg.norm(wo, axis=0), 1.0, rtol=1e-5)
        np.testing.assert_allclose(bs_pdf, pdf, rtol=1e-5, atol=0)
        below = (wi_np[2] < 0) | (wo[2] < 0)
        assert np.all(~valid[below]), f"{valid[below].sum()} valid samples below the horizon"
    for component, flag in spec.labels.items():
        of_type = bs.sampled_type.numpy() == int(flag)
        assert 0 < of_type.sum() < count, (flag, of_type.sum())
        np.testing.assert_array_equal(bs.sampled_component.numpy()[of_type], component)
    if spec.delta_weight is not None:
        assert delta.sum() > count // 10, delta.sum()
        np.testing.assert_allclose(weight[:, delta & valid], spec.delta_weight, rtol=1e-5)


# ---------------------------------------------------------------------------
# 3. traverse
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Traverse:
    id: str
    props: dict
    keys: tuple[str, ...]  # exposed, and differentiable
    # A scalar of the BSDF's outputs: gradients reach each of `gradient_keys` (by default
    # `keys`) through it.
    objective: Callable | None = None
    gradient_keys: tuple[str, ...] | None = None


def check_traverse(case, spec: Traverse):
    bsdf = case.load(spec.props)
    params = mi.traverse(bsdf)
    assert set(spec.keys) <= set(params.keys()), set(spec.keys) - set(params.keys())
    for key in spec.keys:
        # ParamFlags.Differentiable is 0: differentiable means no NonDifferentiable bit.
        assert params.flags(key) == mi.ParamFlags.Differentiable, key
        assert not params.flags(key) & mi.ParamFlags.NonDifferentiable, key
    if spec.objective is None:
        return
    for key in spec.gradient_keys or spec.keys:
        dr.enable_grad(params[key])
        params.update()
        dr.backward(spec.objective(bsdf))
        grad = dr.grad(params[key])
        assert dr.all(dr.isfinite(grad), axis=None) and dr.any(grad != 0, axis=None), key
        dr.disable_grad(params[key])


# ---------------------------------------------------------------------------
# 4. Bad properties
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class BadProps:
    id: str
    props: dict
    message: str  # a pattern of the error's text after "<plugin>: "


def check_bad_props(case, spec: BadProps):
    with pytest.raises(RuntimeError, match=f"{case.plugin}: {spec.message}"):
        case.load(spec.props)


# ---------------------------------------------------------------------------
# 5. Reciprocity and energy
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Reciprocity:
    id: str
    props: dict
    seed: int
    count: int
    rtol: float


def check_reciprocity(case, spec: Reciprocity):
    bsdf = case.load(spec.props)
    rng = np.random.default_rng(spec.seed)
    wi_np = directions(rng, spec.count, upper=True)
    wo_np = directions(rng, spec.count, upper=True)
    wi, wo, ctx = vec(wi_np), vec(wo_np), mi.BSDFContext()
    f_io = bsdf.eval(ctx, interaction(wi), wo).numpy() / wo_np[2]
    f_oi = bsdf.eval(ctx, interaction(wo), wi).numpy() / wi_np[2]
    assert np.all(f_io > 0), f"{np.sum(f_io <= 0)} values not positive"
    np.testing.assert_allclose(f_io, f_oi, rtol=spec.rtol, atol=0)


@dataclass(frozen=True)
class Albedo:
    id: str
    props: dict
    max_error: float  # the Monte Carlo estimate's standard error is below this
    expected: float | None = None  # within 4 standard errors of this
    at_most: float | None = None  # at most 4 standard errors above this


def albedo(bsdf, cos_theta=1.0, count=1 << 22):
    """MC estimate (uniform hemisphere sampling) of the integral of eval(), and its error."""
    rng = mi.PCG32(size=count, initstate=7)
    wo = mi.warp.square_to_uniform_hemisphere(mi.Point2f(rng.next_float32(), rng.next_float32()))
    wi = mi.Vector3f((1 - cos_theta**2) ** 0.5, 0.0, cos_theta)
    f = bsdf.eval(mi.BSDFContext(), interaction(wi), wo).numpy() * (2 * np.pi)
    return f.mean(axis=1), f.std(axis=1) / np.sqrt(count)


def check_albedo(case, spec: Albedo):
    value, error = albedo(case.load(spec.props))
    assert np.all(error < spec.max_error), error
    if spec.expected is not None:
        assert np.all(np.abs(value - spec.expected) < 4 * error), (value, spec.expected, error)
    if spec.at_most is not None:
        assert np.all(value <= spec.at_most + 4 * error), (value, error)


# ---------------------------------------------------------------------------
# 6. Mitsuba's integrators render the plugin like lumo_whitted
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Render:
    id: str
    scene: Callable[[dict], mi.Scene]  # the scene, given its integrator
    # With a point light: the brightest pixel is more than this times the lit median.
    highlight: float | None = None


INTEGRATORS = {
    "direct": {"type": "direct", "hide_emitters": True},
    "path": {"type": "path", "max_depth": 2, "hide_emitters": True},
    "prb": {"type": "prb", "max_depth": 2, "hide_emitters": True},
}
WHITTED = {"type": "lumo_whitted", "hide_emitters": True}


def check_render_point_light(spec: Render, integrator):
    ref = np.array(mi.render(spec.scene(WHITTED), seed=5, spp=4))
    img = np.array(mi.render(spec.scene(INTEGRATORS[integrator]), seed=5, spp=4))
    lit = ref > 1e-3 * ref.max()
    assert lit.sum() > 0.2 * ref.size, lit.sum()  # the object is lit over much of the image
    if spec.highlight is not None:  # ... and has a highlight
        assert ref.max() > spec.highlight * np.median(ref[lit]), (ref.max(), np.median(ref[lit]))
    # Measured: bit-identical (max relative difference 0) on LLVM.
    rel = np.abs(img - ref)[lit] / ref[lit]
    assert rel.max() < 1e-5, rel.max()
    assert np.abs(img - ref)[~lit].max() <= 1e-5 * ref.max(), np.abs(img - ref)[~lit].max()


def _renders(scene, seeds, spp=64):
    """Independent renders of `scene`, one per seed, as an array."""
    return np.array([np.array(mi.render(scene, seed=seed, spp=spp)) for seed in seeds])


def _mean_and_error(samples):
    """Mean over the first axis and its standard error, from the spread of the samples."""
    return samples.mean(axis=0), samples.std(axis=0, ddof=1) / np.sqrt(len(samples))


def check_render_area_light(spec: Render, integrator):
    # Independent seeds for the two integrators, so that their errors are independent.
    ref_renders = _renders(spec.scene(WHITTED), range(16))
    img_renders = _renders(spec.scene(INTEGRATORS[integrator]), range(100, 116))
    # Compared in 4 x 4 blocks of 8 x 8 pixels (RGB), and over the whole image.
    for reduce in (
        lambda r: r.reshape(len(r), 4, 8, 4, 8, 3).mean(axis=(2, 4)),
        lambda r: r.mean(axis=(1, 2)),
    ):
        ref, ref_error = _mean_and_error(reduce(ref_renders))
        img, img_error = _mean_and_error(reduce(img_renders))
        error = np.sqrt(ref_error**2 + img_error**2)
        lit = ref > 1e-3 * ref.max()
        assert lit.sum() >= 3, lit.sum()
        # Enough samples for the test to mean much.
        assert np.all(error[lit] < 0.02 * ref[lit]), (error[lit] / ref[lit]).max()
        z = np.abs(img - ref)[lit] / error[lit]
        assert z.max() < 5.0, z.max()
        unlit = np.abs(img - ref)[~lit].max(initial=0)
        assert unlit <= 1e-3 * ref.max(), unlit
