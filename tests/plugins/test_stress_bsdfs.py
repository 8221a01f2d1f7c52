"""lumo_cooktorrance, lumo_hall and lumo_blend at the edges (the stress matrix): eval,
pdf, sample and their forward and reverse derivatives stay finite, and non-negative
where physical, over the whole domain (tests/plugins/test_stress_phong.py does lumo_phong).

The parameters are wide arrays, one value per lane, so that one kernel per choice of
the string options covers the whole grid: every parameter combination crossed with
every direction pair of `geometry()`.

- grids: roughness {1e-3, 3e-3, 1e-2, 0.1, 0.5, 1}, eta {1, 1.0001, 1.33, 1.5, 2.42, 4}
  and their inverses (from inside), exponents to 1e5, `ks = 0`, `kd = 0`,
  `ks + kd = 1`; directions at grazing cosines (1e-7, 1e-4, 1e-2), `wi = -wo`, the
  exact mirror direction, the critical angle and one float step either side, and the
  same with the normal flipped (both directions below the surface, or one).
- properties (hypothesis): any parameters in range and any pair of directions.
"""

from __future__ import annotations

import itertools

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from edges import (
    COEFFICIENTS,
    ETAS_BOTH,
    EXPONENTS,
    ROUGHNESS,
    _float,
    _unit,
    _vector,
    lanes,
)
from hypothesis import given, settings
from hypothesis import strategies as st


def _interaction(wi):
    si = dr.zeros(mi.SurfaceInteraction3f, wi.shape[1])
    si.wi = _vector(wi)
    return si


def _set(bsdf, values: dict[str, np.ndarray]):
    """Assign wide parameter arrays to the plugin's attributes; returns the leaves."""
    leaves = {}
    for name, value in values.items():
        if name in ("kd", "kdt", "ka"):
            leaf = mi.Color3f(_float(value), _float(value), _float(value))
        else:
            leaf = _float(value)
        setattr(bsdf, name, leaf)
        leaves[name] = leaf
    return leaves


def _outputs(bsdf, wi, wo, seed=0):
    ctx = mi.BSDFContext()
    si = _interaction(wi)
    wo_ = _vector(wo)
    value, pdf = bsdf.eval_pdf(ctx, si, wo_)
    rng = np.random.default_rng(seed)
    count = wi.shape[1]
    bs, weight = bsdf.sample(ctx, si, _float(rng.random(count)),
                             mi.Point2f(_float(rng.random(count)), _float(rng.random(count))))
    return {"eval": value, "pdf": pdf, "sample.weight": weight, "sample.pdf": bs.pdf,
            "sample.wo": bs.wo}


def _bad(name, array, nonnegative=True):
    a = np.asarray(array)
    bad = ~np.isfinite(a)
    if nonnegative and name != "sample.wo":
        bad |= a < 0
    return bad.reshape(-1, a.shape[-1]).any(axis=0) if a.ndim > 1 else bad


def check_finite(bsdf, values: dict[str, np.ndarray], wi, wo, describe):
    """eval, pdf, sample and the derivatives of each, forward from every parameter and
    reverse from their sum, finite (and non-negative but for `wo`) on every lane."""
    failures = []
    if wi.shape[1] == 1:
        # A width-1 array would reach the kernel as a literal and compile a new kernel
        # for every example; two lanes are an array like any other.
        values = {k: np.repeat(v, 2) for k, v in values.items()}
        wi, wo = np.repeat(wi, 2, axis=1), np.repeat(wo, 2, axis=1)
        describe_one = describe

        def describe(lane):
            return describe_one(lane // 2)

    def report(what, bad):
        for lane in np.flatnonzero(bad)[:5]:
            failures.append(f"{what}: {describe(lane)}")

    leaves = _set(bsdf, values)
    out = _outputs(bsdf, wi, wo)
    for name, value in out.items():
        report(name, _bad(name, value))
    # Reverse mode: the gradient of the sum of every output, per lane.
    leaves = _set(bsdf, values)
    for leaf in leaves.values():
        dr.enable_grad(leaf)
    out = _outputs(bsdf, wi, wo)
    total = sum(dr.sum(v, axis=None) for k, v in out.items() if k != "sample.wo")
    dr.backward(total)
    for name, leaf in leaves.items():
        report(f"reverse d/d{name}", _bad("grad", dr.grad(leaf), nonnegative=False))
    # Forward mode from each parameter in turn.
    for name in values:
        leaves = _set(bsdf, values)
        dr.enable_grad(leaves[name])
        out = _outputs(bsdf, wi, wo)
        dr.forward(leaves[name])
        for key, value in out.items():
            report(f"forward d{key}/d{name}", _bad("grad", dr.grad(value), nonnegative=False))
    assert not failures, "\n".join(failures[:30])


def _describe(values, wi, wo):
    def describe(lane):
        params = ", ".join(f"{k}={v[lane]:.6g}" for k, v in values.items())
        return f"{params}, wi={wi[:, lane].tolist()}, wo={wo[:, lane].tolist()}"
    return describe


def _kd_for(ks):
    return np.select([ks == c[0] for c in COEFFICIENTS], [c[1] for c in COEFFICIENTS])


# --------------------------------------------------------------------------------------
# lumo_phong (the derivatives of sample and pdf, and from every parameter; the rest is
# in tests/plugins/test_stress_phong.py)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("lobe", ["half", "mirror"])
@pytest.mark.parametrize("normalization", ["lecture", "energy"])
def test_phong_grid(lobe, normalization):
    bsdf = mi.load_dict({"type": "lumo_phong", "lobe": lobe, "normalization": normalization})
    grid, wi, wo = lanes({"n": EXPONENTS, "ks": [c[0] for c in COEFFICIENTS]},
                         with_critical=None)
    grid["kd"] = _kd_for(grid["ks"])
    check_finite(bsdf, grid, wi, wo, _describe(grid, wi, wo))


# --------------------------------------------------------------------------------------
# lumo_cooktorrance
# --------------------------------------------------------------------------------------

CT_OPTIONS = list(itertools.product(["cook1982", "modern"], ["beckmann", "ggx"],
                                    ["exact", "schlick"], ["vcavity", "smith"]))


@pytest.mark.parametrize("convention,distribution,fresnel,masking", CT_OPTIONS)
def test_cooktorrance_grid(convention, distribution, fresnel, masking):
    bsdf = mi.load_dict({"type": "lumo_cooktorrance", "convention": convention,
                         "distribution": distribution, "fresnel": fresnel,
                         "masking": masking})
    grid, wi, wo = lanes({"roughness": ROUGHNESS, "eta": ETAS_BOTH,
                          "ks": [c[0] for c in COEFFICIENTS]})
    grid["kd"] = _kd_for(grid["ks"])
    check_finite(bsdf, grid, wi, wo, _describe(grid, wi, wo))


@settings(max_examples=60, deadline=None)
@given(m=st.floats(1e-3, 1.0), eta=st.floats(0.25, 4.0), ks=st.floats(0, 1),
       kd=st.floats(0, 1), wi=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)),
       wo=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)),
       options=st.sampled_from(CT_OPTIONS))
def test_cooktorrance_property(m, eta, ks, kd, wi, wo, options):
    convention, distribution, fresnel, masking = options
    bsdf = mi.load_dict({"type": "lumo_cooktorrance", "convention": convention,
                         "distribution": distribution, "fresnel": fresnel,
                         "masking": masking})
    v = _unit(abs(wi[0]), wi[1]) * [1, 1, np.sign(wi[0]) or 1]
    l = _unit(abs(wo[0]), wo[1]) * [1, 1, np.sign(wo[0]) or 1]
    values = {k: np.array([x]) for k, x in
              {"roughness": m, "eta": eta, "ks": ks, "kd": kd}.items()}
    check_finite(bsdf, values, v[:, None], l[:, None], _describe(values, v[:, None],
                                                                 l[:, None]))
    if v[2] <= 0 or l[2] <= 0:
        _set(bsdf, values)
        out = _outputs(bsdf, v[:, None], l[:, None])
        assert np.all(np.asarray(out["eval"]) == 0) and np.all(np.asarray(out["pdf"]) == 0)


# --------------------------------------------------------------------------------------
# lumo_hall
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("kt_refract", [0.0, 0.9])
def test_hall_grid(kt_refract):
    bsdf = mi.load_dict({"type": "lumo_hall"})
    grid, wi, wo = lanes({"eta": ETAS_BOTH, "n": EXPONENTS[::2], "nt": [0.0, 10.0, 1e5],
                          "ks": [0.0, 0.5]})
    count = len(grid["eta"])
    grid.update({"kd": np.where(grid["ks"] == 0, 0.5, 0.0), "kdt": np.full(count, 0.2),
                 "kt": np.where(grid["ks"] == 0, 0.0, 0.5),
                 "ks_mirror": np.full(count, 0.1), "kt_refract": np.full(count, kt_refract)})
    check_finite(bsdf, grid, wi, wo, _describe(grid, wi, wo))


@pytest.mark.parametrize("component", range(6))
def test_hall_each_component_alone(component):
    """lumo_whitted samples the delta components one at a time (a context that enables
    one alone); each on its own stays finite at the critical angle and grazing."""
    bsdf = mi.load_dict({"type": "lumo_hall", "kd": 0.3, "ks": 0.4, "kdt": 0.2, "kt": 0.5,
                         "n": 1e4, "nt": 1e4})
    grid, wi, wo = lanes({"eta": ETAS_BOTH})
    ctx = mi.BSDFContext()
    ctx.component = component
    eta = mi.Float(grid["eta"])
    dr.enable_grad(eta)
    bsdf.eta = eta
    si = _interaction(wi)
    rng = np.random.default_rng(1)
    bs, weight = bsdf.sample(ctx, si, mi.Float(rng.random(wi.shape[1])),
                             mi.Point2f(rng.random(wi.shape[1]), rng.random(wi.shape[1])))
    dr.backward(dr.sum(weight, axis=None) + dr.sum(bs.wo.x + bs.wo.y + bs.wo.z))
    for name, array in (("weight", weight), ("pdf", bs.pdf), ("wo", bs.wo),
                        ("d/deta", dr.grad(eta))):
        a = np.asarray(array)
        assert np.all(np.isfinite(a)), name
    assert np.all(np.asarray(weight) >= 0) and np.all(np.asarray(bs.pdf) >= 0)


@settings(max_examples=60, deadline=None)
@given(eta=st.floats(0.25, 4.0), n=st.floats(0, 1e5), nt=st.floats(0, 1e5),
       ks=st.floats(0, 1), kt=st.floats(0, 1), kd=st.floats(0, 1),
       ks_mirror=st.floats(0, 1), kt_refract=st.floats(0, 1),
       wi=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)),
       wo=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)))
def test_hall_property(eta, n, nt, ks, kt, kd, ks_mirror, kt_refract, wi, wo):
    bsdf = mi.load_dict({"type": "lumo_hall"})
    v = _unit(abs(wi[0]), wi[1]) * [1, 1, np.sign(wi[0]) or 1]
    l = _unit(abs(wo[0]), wo[1]) * [1, 1, np.sign(wo[0]) or 1]
    values = {k: np.array([x]) for k, x in
              {"eta": eta, "n": n, "nt": nt, "ks": ks, "kt": kt, "kd": kd, "kdt": kd,
               "ks_mirror": ks_mirror, "kt_refract": kt_refract}.items()}
    check_finite(bsdf, values, v[:, None], l[:, None], _describe(values, v[:, None],
                                                                 l[:, None]))


# --------------------------------------------------------------------------------------
# lumo_blend
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("blending", ["colour", "normal"])
def test_blend_grid(blending):
    bsdf = mi.load_dict({"type": "lumo_blend", "blending": blending})
    names = {"colour": {"t": [0.0, 0.5, 1.0]},
             "normal": {"t_min": [0.0, 0.1], "t_max": [0.9, 1.0]}}[blending]
    grid, wi, wo = lanes({"n": EXPONENTS, "ks": [0.0, 0.3, 1.0], **names}, with_critical=None)
    grid["kd"] = _kd_for(grid["ks"])
    check_finite(bsdf, grid, wi, wo, _describe(grid, wi, wo))


@settings(max_examples=40, deadline=None)
@given(n=st.floats(0, 1e5), ks=st.floats(0, 1), kd=st.floats(0, 1), t=st.floats(0, 1),
       wi=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)),
       wo=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)))
def test_blend_property(n, ks, kd, t, wi, wo):
    bsdf = mi.load_dict({"type": "lumo_blend"})
    v = _unit(abs(wi[0]), wi[1]) * [1, 1, np.sign(wi[0]) or 1]
    l = _unit(abs(wo[0]), wo[1]) * [1, 1, np.sign(wo[0]) or 1]
    values = {k: np.array([x]) for k, x in {"n": n, "ks": ks, "kd": kd, "t": t}.items()}
    check_finite(bsdf, values, v[:, None], l[:, None], _describe(values, v[:, None],
                                                                 l[:, None]))
