"""The pure models of `lumo.models` at the edges (the stress matrix), called directly:
every function's value and its derivatives, forward from each parameter (and from the
directions) and reverse from the sum, finite on a grid of parameters crossed with the
degenerate directions of tests/plugins/test_stress_bsdfs.py (grazing cosines, `wi = -wo`, the
mirror direction, the critical angle and one float step either side, flipped normals);
non-negative where physical; and a property test over the whole domain."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
from edges import ETAS_BOTH, EXPONENTS, ROUGHNESS, _float, _unit, lanes
from hypothesis import given, settings
from hypothesis import strategies as st

import lumo  # noqa: F401  (activates the variant)
from lumo.models import blend, cook_torrance, fresnel, hall, microfacet, optics, phong


def _vec(a):
    return mi.Vector3f(_float(a[0]), _float(a[1]), _float(a[2]))


def _sample(x, y):
    """A sample point in [0, 1)^2 taken from the directions' numbers, as constants (a
    renderer's samples carry no derivative)."""
    return mi.Point2f(dr.minimum(dr.detach(x), 0.999), dr.minimum(dr.detach(y), 0.999))


def _leaves(values):
    out = {k: _float(v) for k, v in values.items()}
    return out


def _check(function, values, wi, wo, nonnegative=()):
    """`function(leaves, v, l) -> {name: output}`: every output and its derivatives (from
    each leaf and from `v`, `l`) finite; the outputs named in `nonnegative` >= 0."""
    failures = []
    leaves = _leaves(values)
    v, l = _vec(wi), _vec(wo)
    out = function(leaves, v, l)
    for name, value in out.items():
        a = np.asarray(value)
        if not np.all(np.isfinite(a)):
            failures.append(f"{name} not finite")
        if name in nonnegative and np.any(a < 0):
            failures.append(f"{name} negative")
    # Reverse from the sum of every output.
    leaves = _leaves(values)
    v, l = _vec(wi), _vec(wo)
    dr.enable_grad(*leaves.values(), v, l)
    out = function(leaves, v, l)
    dr.backward(sum(dr.sum(o, axis=None) for o in out.values()))
    for name, leaf in [*leaves.items(), ("v", v), ("l", l)]:
        if not np.all(np.isfinite(np.asarray(dr.grad(leaf)))):
            bad = np.flatnonzero(~np.isfinite(np.asarray(dr.grad(leaf))).reshape(-1,
                                 wi.shape[1]).all(axis=0))
            failures.append(f"reverse d/d{name} at lanes {bad[:5]}: "
                            + ", ".join(f"{k}={values[k][bad[0]]:.6g}" for k in values)
                            + f", wi={wi[:, bad[0]]}, wo={wo[:, bad[0]]}")
    # Forward from each leaf.
    for name in values:
        leaves = _leaves(values)
        v, l = _vec(wi), _vec(wo)
        dr.enable_grad(leaves[name])
        out = function(leaves, v, l)
        dr.forward(leaves[name])
        for key, value in out.items():
            if not np.all(np.isfinite(np.asarray(dr.grad(value)))):
                failures.append(f"forward d{key}/d{name}")
    assert not failures, "\n".join(failures[:20])


def test_optics_grid():
    grid, wi, wo = lanes({"eta": ETAS_BOTH})

    def function(p, v, l):
        n = mi.Vector3f(0, 0, 1)
        t, _ = optics.refract_heckbert(v, n, p["eta"])
        t_local, _, eta_rel = optics.refract_local(v, p["eta"])
        h_t = optics.transmission_half_vector(l, v, 1.0, p["eta"])
        return {"mirror": optics.mirror(v, n), "heckbert": t, "local": t_local,
                "eta_rel": eta_rel, "h_t": h_t, "critical": optics.critical_angle(p["eta"])}

    _check(function, grid, wi, wo)


def test_fresnel_grid():
    grid, wi, wo = lanes({"eta": ETAS_BOTH})

    def function(p, v, l):
        return {kind: fresnel.fresnel(v.z, p["eta"], kind) for kind in fresnel.FRESNELS}

    _check(function, grid, wi, wo, nonnegative=fresnel.FRESNELS)


def test_microfacet_and_cook_torrance_grid():
    grid, wi, wo = lanes({"m": ROUGHNESS, "eta": [1.0, 1.0001, 1.5, 1 / 1.5]})

    def function(p, v, l):
        h, ok = cook_torrance.half_vector(v, l)
        h = dr.select(ok, h, mi.Vector3f(0, 0, 1))  # D and G take a unit h
        out = {}
        for d in microfacet.DISTRIBUTIONS:
            out[f"D {d}"] = microfacet.distribution_d(h, p["m"], d, normalized=False)
            out[f"G smith {d}"] = microfacet.masking_g(v, l, h, p["m"], "smith", d)
            out[f"pdf {d}"] = cook_torrance.specular_pdf(v, l, p["m"], d)
            out[f"ct {d}"] = cook_torrance.cook_torrance(
                v, l, mi.Color3f(0.5), 0.5, p["m"], p["eta"], "modern", d, "exact", "smith")
            sample = _sample(dr.clip(dr.abs(v.x), 0, 0.999), dr.abs(l.y))
            out[f"sample {d}"] = cook_torrance.sample_specular(v, p["m"], sample, d)
        out["G vcavity"] = microfacet.v_cavity_g(v, l, h)
        return out

    _check(function, grid, wi, wo, nonnegative=[
        f"{k} {d}" for k in ("D", "G smith", "pdf") for d in microfacet.DISTRIBUTIONS])


def test_phong_hall_blend_grid():
    grid, wi, wo = lanes({"n": EXPONENTS, "eta": [1.0001, 1.5, 1 / 1.5]})

    def function(p, v, l):
        out = {}
        for lobe in phong.LOBES:
            for norm in phong.NORMALIZATIONS:
                out[f"phong {lobe} {norm}"] = phong.phong(v, l, mi.Color3f(0.3), 0.5, p["n"],
                                                          lobe, norm)
            out[f"pdf {lobe}"] = phong.lobe_pdf(v, l, p["n"], lobe)
            sample = _sample(dr.abs(v.x), dr.abs(l.y))
            out[f"sample {lobe}"] = phong.sample_lobe(v, p["n"], sample, lobe)
        out["hall"] = hall.hall(v, l, mi.Color3f(0.3), 0.4, p["n"], mi.Color3f(0.2), 0.5,
                                p["n"], p["eta"])
        s, w_s, t, w_t, _, _ = hall.delta_directions(v, 0.1, 0.9, p["eta"])
        out.update({"S": s, "w_s": w_s, "T": t, "w_t": w_t})
        v_side, l_side, eta_rel = hall.viewer_side(v, l, p["eta"])
        out["pdf_t"] = hall.transmitted_highlight_pdf(v_side, l_side, p["n"], eta_rel)
        sample = _sample(dr.abs(v.y), dr.abs(l.x))
        out["sample_t"] = hall.sample_transmitted_highlight(v_side, p["n"], eta_rel, sample)[0]
        out["t normal"] = blend.normal_transparency(v.z, 0.1, 0.9)
        return out

    _check(function, grid, wi, wo, nonnegative=[
        "hall", "w_s", "w_t", "pdf_t", "t normal",
        *(f"phong {lobe} {norm}" for lobe in phong.LOBES for norm in phong.NORMALIZATIONS),
        *(f"pdf {lobe}" for lobe in phong.LOBES)])


@settings(max_examples=40, deadline=None)
@given(m=st.floats(1e-3, 1.0), eta=st.floats(0.25, 4.0), n=st.floats(0, 1e5),
       wi=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)),
       wo=st.tuples(st.floats(-1, 1), st.floats(0, 6.3)))
def test_models_property(m, eta, n, wi, wo):
    v = _unit(abs(wi[0]), wi[1]) * [1, 1, np.sign(wi[0]) or 1]
    l = _unit(abs(wo[0]), wo[1]) * [1, 1, np.sign(wo[0]) or 1]
    values = {"m": np.array([m, m]), "eta": np.array([eta, eta]), "n": np.array([n, n])}
    wi_, wo_ = np.repeat(v[:, None], 2, axis=1), np.repeat(l[:, None], 2, axis=1)

    def function(p, v, l):
        return {
            "ct": cook_torrance.cook_torrance(v, l, mi.Color3f(0.5), 0.5, p["m"], p["eta"]),
            "fresnel": fresnel.fresnel(dr.abs(v.z), p["eta"]),
            "phong": phong.phong(v, l, mi.Color3f(0.3), 0.5, p["n"]),
            "hall": hall.hall(v, l, mi.Color3f(0.3), 0.4, p["n"], mi.Color3f(0.2), 0.5,
                              p["n"], p["eta"]),
            "T": optics.refract_local(v, p["eta"])[0],
        }

    _check(function, values, wi_, wo_, nonnegative=["ct", "fresnel", "phong", "hall"])
