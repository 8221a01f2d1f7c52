"""`lumo_whitted`'s recursion, transmissive shadows and soft shadows (MODELS.md 3, 4).

test01  an opaque scene traces no secondary ray: the same kernels whatever max_depth
test02  the local terms at the first hit against the notes' formula in float64: the
        reflected and transmitted highlights, diffuse reflection and transmission, the
        ambient term, and the shadow ray through the object itself filtered by K_t'
test03  a transmissive blocker filters a shadow by K_t' per crossing, without bending;
        an opaque one blocks; max_blockers bounds the crossings
test04  max_depth counts segments as Mitsuba does; -1 is refused
test05  a thin slab shifts what lies behind it by t sin(theta_1 - theta_2) / cos(theta_2)
test06  no energy gain when K_s' + K_t' <= 1; with K_s' + K_t' = 1 nothing is lost either,
        total internal reflection included (a glass cube)
test07  the penumbra of an area light behind a straight edge is as wide as the PCSS
        estimate (d_receiver - d_blocker) w_light / d_blocker
test08  a new eta compiles nothing (the value reaches the kernels as an opaque variable)
test09  the forward-mode derivative of a refraction image in eta against central
        differences, for the glass sphere, the glass mesh and the thin slab: 95% of the
        pixels within 5%, and a median error that a derivative 0.5% off would exceed
"""

from __future__ import annotations

import gc

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lumo
from lumo.render.renderer import Renderer

T = mi.ScalarTransform4f


def _film(width, height):
    return {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"},
            "pixel_format": "rgb"}


def _centres():
    """One sample at each pixel's centre."""
    return {"type": "stratified", "sample_count": 1, "jitter": False}


def _jit_kernels(scene):
    """(operation count, width) of each JIT kernel one render of `scene` launches."""
    mi.render(scene, spp=1)  # compile first
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.eval(mi.render(scene, spp=1, seed=dr.opaque(mi.UInt32, 1)))
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return [(k["operation_count"], k["size"]) for k in history
            if k["type"] == dr.KernelType.JIT]


# ---------------------------------------------------------------------------
# 1. Opaque scenes cost nothing
# ---------------------------------------------------------------------------


def test01_opaque_scene_traces_no_secondary_ray(root, phong_scene_path):
    kernels = {}
    for depth in (2, 6, 20):
        scene = lumo.load_scene(phong_scene_path, {"resolution": 16})
        scene.integrator().max_depth = depth
        kernels[depth] = _jit_kernels(scene)
    assert kernels[2] == kernels[6] == kernels[20]
    # One kernel traces and shades the camera rays, one develops the film.
    assert len(kernels[6]) == 2
    # A transmissive scene does trace more.
    glass = lumo.load_scene(root / "scenes" / "hall_sphere.xml", {"resolution": 16})
    assert len(_jit_kernels(glass)) > 2


# ---------------------------------------------------------------------------
# 2. The local terms at the first hit: an analytic oracle
# ---------------------------------------------------------------------------

W = H = 40
FRONT = np.array([2.0, 3.0, 4.0])
BACK = np.array([-1.0, 1.0, -3.0])
I_FRONT, I_BACK = 30.0, 20.0
HALL = {"kd": np.array([0.2, 0.3, 0.1]), "ks": 0.5, "n": 30.0, "kdt": np.array([0.3, 0.1, 0.2]),
        "kt": 0.7, "nt": 15.0, "ks_mirror": 0.2, "kt_refract": 0.6, "eta": 1.5,
        "ka": np.array([0.1, 0.2, 0.3])}
AMBIENT = 0.25


def _oracle_scene():
    bsdf = {k: ({"type": "rgb", "value": v.tolist()} if isinstance(v, np.ndarray) else v)
            for k, v in HALL.items()}
    return mi.load_dict({
        "type": "scene",
        # max_depth 2: the local terms at the first hit; the secondary rays meet no emitter.
        "integrator": {"type": "lumo_whitted", "max_depth": 2,
                       "ambient": {"type": "rgb", "value": [AMBIENT] * 3}},
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0.3, 0.2, 5], target=[0, 0, 0], up=[0, 1, 0])
                   @ T().scale([1.3, 1.3, 1]),
                   "sampler": _centres(), "film": _film(W, H)},
        "sphere": {"type": "sphere", "bsdf": {"type": "lumo_hall", **bsdf}},
        "front": {"type": "point", "position": FRONT.tolist(),
                  "intensity": {"type": "rgb", "value": [I_FRONT] * 3}},
        "back": {"type": "point", "position": BACK.tolist(),
                 "intensity": {"type": "rgb", "value": [I_BACK] * 3}},
    })


def _camera_rays(scene):
    sensor = scene.sensors()[0]
    j, i = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    film = mi.Point2f(((i + 0.5) / W).ravel(), ((j + 0.5) / H).ravel())
    ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5, 0.5))
    o = np.stack([np.asarray(c, dtype=np.float64) for c in (ray.o.x, ray.o.y, ray.o.z)], -1)
    d = np.stack([np.asarray(c, dtype=np.float64) for c in (ray.d.x, ray.d.y, ray.d.z)], -1)
    return o, d / np.linalg.norm(d, axis=-1, keepdims=True)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def test02_local_terms_at_the_first_hit():
    scene = _oracle_scene()
    image = np.asarray(mi.render(scene, spp=1), dtype=np.float64).reshape(-1, 3)
    o, d = _camera_rays(scene)
    b = _dot(o, d)
    disc = b * b - (_dot(o, o) - 1.0)
    hit = disc > 0
    p = o + (-b - np.sqrt(np.where(hit, disc, 0)))[:, None] * d
    N, V = _unit(p), -d
    expected = AMBIENT * HALL["ka"] + 0 * p
    for position, intensity in ((FRONT, I_FRONT), (BACK, I_BACK)):
        to_light = position - p
        L = _unit(to_light)
        I_p = intensity / _dot(to_light, to_light)
        n_l = _dot(N, L)
        n_h = np.maximum(_dot(N, _unit(L + V)), 0)
        reflected = HALL["kd"] * n_l[:, None] + HALL["ks"] * (n_h ** HALL["n"])[:, None]
        # The light beyond the surface: H_t with eta_1 = 1 (the viewer's side), eta_2 = eta,
        # sign(eta_1 - eta_2) = -1; and the shadow ray crosses the sphere once more, at
        # its far side, so K_t' filters it (Hall's unbent shadow ray).
        h_t = -_unit(HALL["eta"] * L + V)
        n_ht = np.maximum(_dot(N, h_t), 0)
        transmitted = HALL["kdt"] * -n_l[:, None] + HALL["kt"] * (n_ht ** HALL["nt"])[:, None]
        transmitted *= HALL["kt_refract"]
        expected += I_p[:, None] * np.where((n_l > 0)[:, None], reflected, transmitted)
    inside = hit & (disc > 0.05)  # the pixel's footprint is wholly on the sphere
    assert inside.sum() > 0.4 * W * H
    # Both sides appear: many pixels see the back light through the surface.
    assert ((_dot(N, _unit(BACK - p)) < 0) & inside).sum() > 200
    rel = np.abs(image[inside] - expected[inside]) / np.maximum(expected[inside], 1e-6)
    assert rel.max() < 2e-4, rel.max()
    assert np.all(image[~hit] == 0)


# ---------------------------------------------------------------------------
# 3. Shadows through a transmissive blocker
# ---------------------------------------------------------------------------

LIGHT = np.array([3.0, 0.0, 4.0])
SLAB_LO, SLAB_HI = np.array([1.2, -3.0, 1.9]), np.array([2.6, 3.0, 2.1])


def _shadow_scene(blocker, max_blockers=4):
    centre, half = (SLAB_LO + SLAB_HI) / 2, (SLAB_HI - SLAB_LO) / 2
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "lumo_whitted", "max_blockers": max_blockers},
        # Looking down at the floor from below the slab: the camera sees only the floor.
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0, 0, 1], target=[0, 0, 0], up=[0, 1, 0])
                   @ T().scale([2.0, 0.5, 1]),
                   "sampler": _centres(), "film": _film(64, 16)},
        "floor": {"type": "rectangle", "to_world": T().scale([4, 4, 1]),
                  "bsdf": {"type": "lumo_phong", "kd": 1.0, "ks": 0.0}},
        "slab": {"type": "cube", "to_world": T().translate(centre.tolist()).scale(half.tolist()),
                 "bsdf": blocker},
        "light": {"type": "point", "position": LIGHT.tolist(),
                  "intensity": {"type": "rgb", "value": [10.0] * 3}},
    })


def _floor_points(scene):
    sensor = scene.sensors()[0]
    width, height = sensor.film().size()
    j, i = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(((i + 0.5) / width).ravel(),
                                                    ((j + 0.5) / height).ravel()),
                               mi.Point2f(0.5, 0.5))
    return np.stack([np.asarray(ray.o.x), np.asarray(ray.o.y), 0 * np.asarray(ray.o.x)], -1)


def _crosses_slab(p, margin):
    """Whether the straight segment from each floor point to the light passes through
    the slab (-1 no, 1 yes, 0 within `margin` of its edge, undecided)."""
    d = LIGHT - p
    with np.errstate(divide="ignore"):
        t0, t1 = (SLAB_LO - p) / d, (SLAB_HI - p) / d
    near = np.max(np.minimum(t0, t1), axis=-1)
    far = np.min(np.maximum(t0, t1), axis=-1)
    inside_by = far - near  # > 0: crosses
    length = np.linalg.norm(d, axis=-1)
    return np.where(inside_by * length > margin, 1, np.where(inside_by * length < -margin, -1, 0))


@pytest.mark.parametrize("kt_refract", [0.3, 0.8])
def test03_transmissive_shadow(kt_refract):
    glass = {"type": "lumo_hall", "kt_refract": kt_refract, "ks_mirror": 0.1}
    lit = np.asarray(mi.render(_shadow_scene({"type": "lumo_hall", "kt_refract": 1.0,
                                              "ks_mirror": 0.0}), spp=1)).reshape(-1, 3)
    filtered = np.asarray(mi.render(_shadow_scene(glass), spp=1)).reshape(-1, 3)
    opaque = np.asarray(mi.render(_shadow_scene({"type": "diffuse"}), spp=1)).reshape(-1, 3)
    one = np.asarray(mi.render(_shadow_scene(glass, max_blockers=1), spp=1)).reshape(-1, 3)
    crossing = _crosses_slab(_floor_points(_shadow_scene(glass)), margin=0.02)
    assert (crossing == 1).sum() > 100 and (crossing == -1).sum() > 100
    assert np.all(lit > 0)
    shadow, outside = crossing == 1, crossing == -1
    # Two crossings (into the slab and out), each filtering by K_t', along the straight
    # line: the unbent shadow's outline is the slab's projection from the light.
    np.testing.assert_allclose(filtered[shadow], kt_refract**2 * lit[shadow], rtol=1e-5)
    np.testing.assert_allclose(filtered[outside], lit[outside], rtol=1e-6)
    assert np.all(opaque[shadow] == 0)
    np.testing.assert_allclose(opaque[outside], lit[outside], rtol=1e-6)
    assert np.all(one[shadow] == 0)  # a second crossing is past max_blockers = 1


# ---------------------------------------------------------------------------
# 4. max_depth
# ---------------------------------------------------------------------------


def _sphere_in_sky(depth, glass, sky=1.0, shape=None):
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "lumo_whitted", "max_depth": depth},
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": T().look_at(origin=[0, 0, 6], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": _centres(), "film": _film(32, 32)},
        "object": {**(shape or {"type": "sphere"}), "bsdf": glass},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [sky] * 3}},
    })


def test04_max_depth():
    glass = {"type": "lumo_hall", "ks_mirror": 0.3, "kt_refract": 0.7, "kd": 0.5}
    images = {d: np.asarray(mi.render(_sphere_in_sky(d, glass), spp=1)) for d in (1, 2, 3, 4)}
    background = images[1][0, 0, 0]
    assert background == 1.0
    # 1: the emitters seen directly only; the sphere is black.
    assert images[1].min() == 0 and set(np.unique(images[1])) <= {0.0, 1.0}
    # 2: the local terms at the first hit (kd under the sky) and what the first
    # reflection sees; 3: also what the ray through the sphere sees.
    assert np.all(images[2] >= images[1]) and images[2].max() > images[1].min()
    assert np.all(images[3] >= images[2] - 1e-6) and np.any(images[3] > images[2] + 0.1)
    assert np.all(images[4] >= images[3] - 1e-6)
    with pytest.raises(RuntimeError, match="max_depth"):
        _sphere_in_sky(-1, glass)


# ---------------------------------------------------------------------------
# 5. A thin slab's lateral shift
# ---------------------------------------------------------------------------


def _ramp_scene(glass, tilt, thickness):
    # An emissive backdrop whose red channel is x, exactly: a ramp bilinearly
    # interpolated between its texel centres, u = (x + 4) / 8 across [-4, 4].
    texels = 64
    u = (np.arange(texels) + 0.5) / texels
    ramp = np.stack(np.broadcast_arrays(u[None, :], 0.5 + 0 * u[:, None], 1.0), axis=-1)
    scene = {
        "type": "scene",
        "integrator": {"type": "lumo_whitted", "max_depth": 4, "hide_emitters": False},
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": _centres(), "film": _film(64, 8)},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -2]).scale([4, 4, 1]),
                 "bsdf": {"type": "diffuse", "reflectance": 0.0},
                 "emitter": {"type": "area", "radiance": {
                     "type": "bitmap", "raw": True, "filter_type": "bilinear",
                     "data": mi.TensorXf(ramp.astype(np.float32))}}},
    }
    if glass is not None:
        scene["slab"] = {"type": "cube", "bsdf": glass,
                         "to_world": T().rotate([0, 1, 0], tilt).scale([3, 3, thickness / 2])}
    return mi.load_dict(scene)


@pytest.mark.parametrize("tilt,eta", [(30.0, 1.5), (60.0, 1.5), (45.0, 2.4)])
def test05_slab_shift(tilt, eta):
    thickness = 0.5
    glass = {"type": "lumo_hall", "ks_mirror": 0.0, "kt_refract": 1.0, "eta": eta}
    behind = np.asarray(mi.render(_ramp_scene(None, tilt, thickness), spp=1))[..., 0]
    through = np.asarray(mi.render(_ramp_scene(glass, tilt, thickness), spp=1))[..., 0]
    x = 8 * behind - 4  # where each pixel's ray meets the wall without the slab
    shift = 8 * (through - behind)
    theta_1 = np.radians(tilt)
    theta_2 = np.arcsin(np.sin(theta_1) / eta)
    expected = -thickness * np.sin(theta_1 - theta_2) / np.cos(theta_2)
    # The pixels well inside the slab's shadow on the wall (the slab spans |x| < 3 cos).
    inner = np.abs(x) < 2.5 * np.cos(theta_1)
    assert inner.sum() > 100
    # Mitsuba's spawn_ray starts each new ray RayEpsilon (1 + max|p|) off the surface,
    # along its normal, so that it does not meet the surface again. The one into the slab
    # moves the exit point along the face by that times tan(theta_2), the one out of it
    # the ray by that times sin(theta_1) across: the tolerance is their sum (|p| <= 2.2
    # where the camera's rays meet the slab).
    offset = mi.math.RayEpsilon * (1 + 2.2)
    tolerance = offset * (np.tan(theta_2) * np.cos(theta_1) + np.sin(theta_1))
    np.testing.assert_allclose(shift[inner], expected, rtol=0, atol=tolerance)
    assert np.abs(expected) > 0.05


# ---------------------------------------------------------------------------
# 6. Energy
# ---------------------------------------------------------------------------

# The cube turned so that the camera sees three faces (a rotation's axis must be a unit
# vector: Mitsuba's `rotate` does not normalise it, and shears the cube otherwise).
SHAPES = {"sphere": {"type": "sphere"},
          "cube": {"type": "cube", "to_world": T().rotate([0.5**0.5, 0.5**0.5, 0], 35)
                   .rotate([0, 0, 1], 20).scale(0.9)}}


@pytest.mark.parametrize("shape", list(SHAPES))
def test06_no_energy_gain(shape):
    def render(depth, ks_mirror, kt_refract):
        glass = {"type": "lumo_hall", "ks_mirror": ks_mirror, "kt_refract": kt_refract}
        return np.asarray(mi.render(_sphere_in_sky(depth, glass, shape=SHAPES[shape]), spp=1))

    # In a uniform sky of radiance 1 nothing may come out brighter than 1 ...
    lossy = render(12, 0.3, 0.5)
    assert lossy.max() <= 1.0 + 1e-5
    on_object = lossy < 1.0
    assert on_object.mean() > 0.2
    assert lossy[on_object].max() <= 0.8 + 1e-5  # every path pays K_s' + K_t' at least once
    # ... and with K_s' + K_t' = 1 nothing is lost either, but what the cut tree misses:
    # the image rises toward 1 with depth.
    previous = np.zeros_like(lossy)
    for depth in (3, 6, 12, 20):
        image = render(depth, 0.3, 0.7)
        assert image.max() <= 1.0 + 1e-5
        assert np.all(image >= previous - 1e-5)
        previous = image
    assert np.mean(previous[on_object] > 0.99) > 0.97, np.sort(previous[on_object])[:10]


def test06_total_internal_reflection_happens_in_the_cube():
    # Without a mirror ray (K_s' = 0) light is lost only to the missing T under total
    # internal reflection ... except that lumo_hall gives that share to S: with K_t' = 1
    # the cube still comes out at 1 where rays are totally reflected inside.
    glass = {"type": "lumo_hall", "ks_mirror": 0.0, "kt_refract": 1.0}
    image = np.asarray(mi.render(_sphere_in_sky(20, glass, shape=SHAPES["cube"]), spp=1))
    shallow = np.asarray(mi.render(_sphere_in_sky(3, glass, shape=SHAPES["cube"]), spp=1))
    # At depth 3 (in, out, the sky) only rays that leave at once are complete: TIR ones are
    # not, so TIR does occur; at depth 20 they have found their way out.
    on_cube = shallow < 1.0
    assert on_cube.mean() > 0.05
    assert np.mean(image[on_cube] > 0.99) > 0.9


# ---------------------------------------------------------------------------
# 7. Soft shadows: penumbra width against the PCSS estimate
# ---------------------------------------------------------------------------

Z_LIGHT, W_LIGHT = 4.0, 1.0


def _penumbra_scene(z_blocker, blocked):
    scene = {
        "type": "scene",
        "integrator": {"type": "lumo_whitted"},
        # Between the blocker and the floor, looking down: the camera sees only the floor.
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0, 0, 1], target=[0, 0, 0], up=[0, 1, 0])
                   @ T().scale([1.5, 0.05, 1]),
                   "sampler": {"type": "independent", "sample_count": 1}, "film": _film(240, 8)},
        "floor": {"type": "rectangle", "to_world": T().scale([4, 4, 1]),
                  "bsdf": {"type": "lumo_phong", "kd": 1.0, "ks": 0.0}},
        # A square light W_LIGHT wide, facing down.
        "light": {"type": "rectangle",
                  "to_world": T().translate([0, 0, Z_LIGHT]).rotate([1, 0, 0], 180)
                  .scale(W_LIGHT / 2),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0] * 3}}},
    }
    if blocked:
        # A wide opaque plate whose straight edge, along y, lies at x = 0.
        scene["blocker"] = {"type": "rectangle",
                            "to_world": T().translate([-3, 0, z_blocker]).scale([3, 4, 1]),
                            "bsdf": {"type": "diffuse"}}
    return mi.load_dict(scene)


def _visible_fraction(x, z_blocker, samples=400):
    """The exact fraction of the light that the floor point (x, 0, 0) receives past the
    plate's edge, each point of the light weighted by cos(theta_r) cos(theta_l) / r^2:
    a midpoint rule over the light, float64."""
    s = ((np.arange(samples) + 0.5) / samples - 0.5) * W_LIGHT
    lx, ly = np.meshgrid(s, s, indexing="ij")
    fractions = []
    for xr in x:
        r2 = (lx - xr) ** 2 + ly**2 + Z_LIGHT**2
        weight = Z_LIGHT**2 / r2**2
        # The segment to (lx, ly, Z_LIGHT) crosses the plate's height at this x.
        crossing = xr + (lx - xr) * z_blocker / Z_LIGHT
        fractions.append(np.sum(weight * (crossing > 0)) / np.sum(weight))
    return np.array(fractions)


def _fitted_width(x, fraction):
    """The penumbra's width from a line fitted to its middle (20% to 80%) part: the
    distance over which the line rises from 0 to 1; and the line's centre."""
    middle = (fraction > 0.2) & (fraction < 0.8)
    slope, intercept = np.polyfit(x[middle], fraction[middle], 1)
    return 1.0 / slope, (0.5 - intercept) / slope


@pytest.mark.parametrize("z_blocker", [1.5, 2.5])
def test07_penumbra_width_matches_pcss(z_blocker):
    spp = 512
    seed = dr.opaque(mi.UInt32, 7)
    shadowed = np.asarray(mi.render(_penumbra_scene(z_blocker, True), spp=spp, seed=seed))
    open_ = np.asarray(mi.render(_penumbra_scene(z_blocker, False), spp=spp, seed=seed))
    # The visible fraction of the light, per column (8 rows of 512 samples each).
    fraction = shadowed[..., 0].mean(axis=0) / open_[..., 0].mean(axis=0)
    x = (np.arange(240) + 0.5) / 240 * 3.0 - 1.5
    d_receiver, d_blocker = Z_LIGHT, Z_LIGHT - z_blocker
    w_pcss = (d_receiver - d_blocker) * W_LIGHT / d_blocker

    # The rendered profile is the exact one, within the Monte Carlo noise: a sample sees
    # the light or not, so a column's fraction has a standard error of about
    # sqrt(f (1 - f) / 4096).
    exact = _visible_fraction(x, z_blocker)
    sigma = np.sqrt(np.maximum(exact * (1 - exact), 1e-4) / (8 * spp))
    assert np.all(np.abs(fraction - exact) < 5 * sigma + 1e-3)
    # The umbra and the lit side, beyond the penumbra: no light and all of it.
    assert np.all(fraction[x < -w_pcss / 2 - 0.02] < 1e-6)
    assert np.all(fraction[x > w_pcss / 2 + 0.02] > 1 - 1e-6)

    # The width. PCSS's estimate is exact for the penumbra's extent between parallel
    # planes; measured as the 20-80% line's rise from 0 to 1 it differs from the extent
    # by the ramp's curvature (the light is not uniformly bright as seen from the floor:
    # cos(theta_r) cos(theta_l) / r^2 varies over it), which the exact profile gives.
    # Tolerance: that bias, 1% for the noise of the fitted columns (sigma < 0.008 each,
    # over 40 or more of them), and half a pixel (1.5/240 of the view).
    width, centre = _fitted_width(x, fraction)
    exact_width, _ = _fitted_width(x, exact)
    bias = abs(exact_width / w_pcss - 1)
    assert bias < 0.05
    tolerance = bias + 0.01 + (1.5 / 240) / w_pcss
    assert abs(width / w_pcss - 1) < tolerance, (width, w_pcss, tolerance)
    # ... centred on the edge's shadow, x = 0.
    assert abs(centre) < tolerance * w_pcss


# ---------------------------------------------------------------------------
# 8. Kernel caching
# ---------------------------------------------------------------------------


def test08_new_eta_compiles_nothing(root):
    # The renders call the BSDFs through pointers, which traces every live instance:
    # those of earlier tests' scenes that only the collector frees would change that set
    # between the two renders.
    gc.collect()
    scene = lumo.load_scene(root / "scenes" / "hall_sphere.xml", {"resolution": 16})
    params = mi.traverse(scene)
    params["glass.eta"] = dr.opaque(mi.Float, 1.4)
    params.update()
    dr.eval(mi.render(scene, spp=1))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        params["glass.eta"] = dr.opaque(mi.Float, 1.7)
        params.update()
        dr.eval(mi.render(scene, spp=1))
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    jit = [k for k in history if k["type"] == dr.KernelType.JIT]
    assert len(jit) > 2 and all(k["cache_hit"] for k in jit)


# ---------------------------------------------------------------------------
# 9. The derivative in eta against central differences
# ---------------------------------------------------------------------------


# The central differences' step: 2 h J must stand well clear of float32's rounding of
# the image; the slab's shift moves the image 50 times less than a sphere's refraction.
# The median's tolerance: about three times the median measured (llvm_ad_rgb), which
# the images' rounding over 2 h sets (a fourth-order difference does no better), so
# that a derivative 0.5% off (a median of 5e-3) fails.
@pytest.mark.parametrize("name,eta,resolution,h,median", [
    ("sphere", 1.5, 48, 1e-3, 6e-4),  # measured 2.0e-4
    ("sphere", 2.2, 32, 1e-3, 1.5e-3),  # measured 5.2e-4
    ("mesh", 1.4, 32, 1e-3, 3.5e-4),  # measured 1.2e-4
    ("slab", 1.5, 32, 1e-2, 1.5e-3),  # measured 4.7e-4
])
def test09_derivative_in_eta(root, name, eta, resolution, h, median):
    scene = lumo.load_scene(root / "scenes" / f"hall_{name}.xml", {"resolution": resolution})
    renderer = Renderer([scene], ["glass.eta"], spp=1)
    _, jacobian = renderer.render_with_jacobian(np.array([eta]))
    forward = jacobian[..., 0]
    plus, minus = renderer.render(np.array([eta + h])), renderer.render(np.array([eta - h]))
    central = (plus - minus) / (2 * h)
    agree, error = _agreement(forward, central)
    print(f"{name} eta {eta}: {agree:.4f} agree within 5%, median relative error {error:.2e}")
    assert agree > 0.95, agree
    assert error < median, error
    # ... which a derivative 0.5% off would not meet.
    assert _agreement(forward * (1 + 5e-3), central)[1] > median


def _agreement(forward, central):
    """Over the pixels where the derivative is not small next to the image's typical
    one: the fraction where `forward` is within 5% of `central`, and the median relative
    error.

    Pixels whose refracted rays change what they hit between eta - h and eta + h (the
    object's outline, the slab's edges, the onset of total internal reflection) have no
    local derivative; they are few, and the fraction allows for them (measured 0.990 to
    0.995 over test09's cases, where 0.95 must agree)."""
    scale = np.percentile(np.abs(forward), 90)
    assert scale > 1e-3
    significant = np.abs(forward) > 0.05 * scale
    assert significant.sum() > 0.1 * forward.size
    rel = np.abs(forward - central) / np.maximum(np.abs(central), 0.05 * scale)
    return np.mean(rel[significant] < 0.05), np.median(rel[significant])
