"""`lumo_blend`: the two early transparency models of MODELS.md section 3. Its case of the
common checks (`CASE`, run by test_plugin_bsdfs.py), and what is its own.

CASE    the smooth lobes' chi-square test (t = 0: no delta component to leave out), from
        both sides; `mi.traverse` exposes kd, ks, n, t_min and t_max as differentiable;
        bad t and blending raise
test01  colour blending: lumo_whitted renders t I_b + (1 - t) I_a, I_a the front
        surface's own (Phong) intensity and I_b what lies behind, unbent
test02  normal-based blending: t = t_min + (t_max - t_min) N_z on tilted plates
test03  the straight-through delta ray: -V, weight t
test04  a blend plate filters a shadow by t, without bending it
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest
from harness import BadProps, Case, Chi2, Traverse, directions, interaction, vec

import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)
from lumo.models import blend as model

T = mi.ScalarTransform4f
FRONT = {"kd": [0.6, 0.3, 0.2], "ks": 0.4, "n": 20.0}

CASE = Case(
    name="blend",
    plugin="lumo_blend",
    chi2=tuple(Chi2(f"cos{cos_theta:g}", {**FRONT, "t": 0.0}, cos_theta, 500_000, 2)
               for cos_theta in (0.8, -0.4)),
    traverse=(Traverse("", {**FRONT, "blending": "normal"},
                       keys=("kd", "ks", "n", "t_min", "t_max")),),
    bad_props=(BadProps("t", {"t": 1.5}, "property 't'"),
               BadProps("blending", {"blending": "alpha"}, "property 'blending'")),
)


def _backdrop_texture():
    u = (np.arange(16) + 0.5) / 16
    uu, vv = np.meshgrid(u, u)
    rgb = np.stack([0.2 + 0.6 * uu, 0.2 + 0.6 * vv, 0.5 + 0 * uu], axis=-1)
    return mi.TensorXf(rgb.astype(np.float32))


def _scene(plate, tilt=0.0):
    scene = {
        "type": "scene",
        "integrator": {"type": "lumo_whitted"},
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                   "film": {"type": "hdrfilm", "width": 24, "height": 24,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"}},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -2]).scale([3, 3, 1]),
                 "bsdf": {"type": "diffuse", "reflectance": 0.0},
                 "emitter": {"type": "area", "radiance": {"type": "bitmap", "raw": True,
                                                          "data": _backdrop_texture()}}},
        "light": {"type": "point", "position": [1.0, 2.0, 4.0],
                  "intensity": {"type": "rgb", "value": [20.0] * 3}},
    }
    if plate is not None:
        scene["plate"] = {"type": "rectangle", "bsdf": plate,
                          "to_world": T().rotate([0, 1, 0], tilt).scale([3, 3, 1])}
    return mi.load_dict(scene)


def _render(plate, tilt=0.0):
    return np.asarray(mi.render(_scene(plate, tilt), spp=1), dtype=np.float64)


@pytest.mark.parametrize("t", [0.0, 0.3, 0.75, 1.0])
def test01_colour_blending(t):
    behind = _render(None)
    front = _render({"type": "lumo_phong", **FRONT, "normalization": "lecture"})
    image = _render({"type": "lumo_blend", **FRONT, "t": t})
    assert behind.min() > 0.1 and np.ptp(front) > 0.1  # both vary over the image
    np.testing.assert_allclose(image, model.colour_blend(t, front, behind), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("tilt", [0.0, 40.0, 70.0])
def test02_normal_blending(tilt):
    t_min, t_max = 0.1, 0.8
    plate = {"type": "lumo_blend", **FRONT, "blending": "normal", "t_min": t_min,
             "t_max": t_max}
    behind = _render(None)
    front = _render({"type": "lumo_phong", **FRONT, "normalization": "lecture"}, tilt)
    image = _render(plate, tilt)
    # The orthographic camera looks along -z: N_z = cos(tilt) at every pixel.
    t = t_min + (t_max - t_min) * np.cos(np.radians(tilt))
    on_plate = np.abs(np.linspace(-1, 1, 24, endpoint=False) + 1 / 24) < 3 * np.cos(
        np.radians(tilt)) - 0.1
    expected = model.colour_blend(t, front, behind)
    # The ray on through a tilted plate starts RayEpsilon (1 + |p|) off it along its
    # normal (Mitsuba's spawn_ray), sideways by that times sin(tilt): on a backdrop whose
    # radiance changes by 0.1 per unit, 2e-5 at most.
    np.testing.assert_allclose(image[:, on_plate], expected[:, on_plate], rtol=1e-5, atol=2e-5)
    # From behind (the plate is two-sided) it is the same t.
    assert model.normal_transparency(mi.Float(-np.cos(np.radians(tilt))), t_min,
                                     t_max).numpy()[0] == pytest.approx(t, rel=1e-6)


def test03_straight_through_delta():
    bsdf = mi.load_dict({"type": "lumo_blend", **FRONT, "blending": "normal"})
    d = directions(np.random.default_rng(3), 1000)
    si = interaction(vec(d))
    ctx = mi.BSDFContext(mi.TransportMode.Radiance, +mi.BSDFFlags.DeltaTransmission)
    bs, weight = bsdf.sample(ctx, si, mi.Float(0.5), mi.Point2f(0.5, 0.5))
    np.testing.assert_allclose(bs.wo.numpy(), -d, atol=1e-7)  # no bending
    t = 0.1 + (0.9 - 0.1) * np.abs(d[2])
    np.testing.assert_allclose(weight.numpy(), np.broadcast_to(t, (3, 1000)), rtol=1e-6)


@pytest.mark.parametrize("t", [0.25, 0.6])
def test04_shadow_through_a_blend_plate(t):
    def scene(plate):
        d = {
            "type": "scene",
            "integrator": {"type": "lumo_whitted"},
            "sensor": {"type": "orthographic",
                       "to_world": T().look_at(origin=[0, 0, 1], target=[0, 0, 0],
                                               up=[0, 1, 0]),
                       "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                       "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                "rfilter": {"type": "box"}, "pixel_format": "rgb"}},
            "floor": {"type": "rectangle", "to_world": T().scale([3, 3, 1]),
                      "bsdf": {"type": "lumo_phong", "kd": 1.0, "ks": 0.0}},
            "light": {"type": "point", "position": [0.0, 0.0, 4.0],
                      "intensity": {"type": "rgb", "value": [10.0] * 3}},
        }
        if plate is not None:
            # A plate at z = 2 that covers the whole view's shadow.
            d["plate"] = {"type": "rectangle", "bsdf": plate,
                          "to_world": T().translate([0, 0, 2]).scale([2, 2, 1])}
        return np.asarray(mi.render(mi.load_dict(d), spp=1))

    lit = scene(None)
    shaded = scene({"type": "lumo_blend", "t": t})
    assert lit.min() > 0
    np.testing.assert_allclose(shaded, t * lit, rtol=1e-5)
