"""(a) The analytic oracle: a lumo_phong sphere under a point light, orthographic view.

Each pixel's one sample sits at the pixel's centre (the `stratified` sampler without
jitter, one sample per pixel, a box filter), so the rendered value must equal the
notes' formula `I_a K_a + I_p (K_d (L.N) + K_s (H.N)^n)` evaluated in float64 NumPy at
the point where that pixel's ray meets the sphere. Only the camera's ray generation is
taken from Mitsuba; the intersection and the shading are computed here.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

W = H = 48
CENTER = np.array([0.0, 0.0, 0.0])
RADIUS = 1.0
LIGHT = np.array([2.0, 3.0, 4.0])
INTENSITY = 30.0
KD = np.array([0.2, 0.35, 0.6])
KA = np.array([0.5, 0.1, 0.1])
AMBIENT = 0.3


def scene_dict(lobe, ks, n):
    return {
        "type": "scene",
        "integrator": {"type": "lumo_whitted", "ambient": {"type": "rgb", "value": [AMBIENT] * 3}},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0.3, 0.2, 5], target=[0, 0, 0],
                                                       up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([1.3, 1.3, 1]),
            "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
            "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
        },
        "mat": {"type": "lumo_phong", "id": "mat", "kd": {"type": "rgb", "value": KD.tolist()},
                "ka": {"type": "rgb", "value": KA.tolist()}, "ks": ks, "n": n, "lobe": lobe,
                "normalization": "lecture"},
        "sphere": {"type": "sphere", "center": CENTER.tolist(), "radius": RADIUS,
                   "bsdf": {"type": "ref", "id": "mat"}},
        "light": {"type": "point", "position": LIGHT.tolist(),
                  "intensity": {"type": "rgb", "value": [INTENSITY] * 3}},
    }


def camera_rays(scene):
    """Ray origins and directions through the pixel centres, float64 (H*W, 3)."""
    sensor = scene.sensors()[0]
    j, i = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    film = mi.Point2f(((i + 0.5) / W).ravel(), ((j + 0.5) / H).ravel())
    ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5, 0.5))
    o = np.array([np.asarray(ray.o.x), np.asarray(ray.o.y), np.asarray(ray.o.z)]).T
    d = np.array([np.asarray(ray.d.x), np.asarray(ray.d.y), np.asarray(ray.d.z)]).T
    return o.astype(np.float64), d.astype(np.float64)


def normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def reference(o, d, lobe, ks, n):
    """The notes' formula in float64, and the mask of rays that hit the sphere."""
    d = normalize(d)
    oc = o - CENTER
    b = np.sum(oc * d, axis=-1)
    c = np.sum(oc * oc, axis=-1) - RADIUS**2
    disc = b * b - c
    hit = disc > 0
    t = -b - np.sqrt(np.where(hit, disc, 0))
    p = o + t[:, None] * d
    N = normalize(p - CENTER)
    V = -d
    to_light = LIGHT - p
    r2 = np.sum(to_light * to_light, axis=-1)
    L = normalize(to_light)
    ndl = np.sum(N * L, axis=-1)
    if lobe == "half":
        spec = np.sum(N * normalize(L + V), axis=-1)
    else:
        R = 2 * N * ndl[:, None] - L
        spec = np.sum(R * V, axis=-1)
    lit = ndl > 0
    I_p = INTENSITY / r2
    direct = I_p[:, None] * (KD[None, :] * ndl[:, None] + ks * np.maximum(spec, 0)[:, None] ** n)
    value = AMBIENT * KA[None, :] + np.where(lit[:, None], direct, 0.0)
    return value, hit, disc


@pytest.mark.parametrize("lobe", ["half", "mirror"])
@pytest.mark.parametrize("ks,n", [(0.5, 10.0), (0.8, 200.0)])
def test_render_matches_lecture_formula(lobe, ks, n):
    scene = mi.load_dict(scene_dict(lobe, ks, n))
    image = np.asarray(mi.render(scene, spp=1), dtype=np.float64).reshape(-1, 3)
    o, d = camera_rays(scene)
    expected, hit, disc = reference(o, d, lobe, ks, n)
    # Every pixel whose ray meets the sphere: its one sample, at the pixel's centre, is
    # the only one the box filter gives it. The rim is among them: disc = (N.V)^2 for
    # the unit sphere, and 40 pixels see it at N.V < 0.22 (down to 0.083).
    assert hit.sum() > 0.4 * W * H and np.sum(hit & (disc < 0.05)) > 20
    rel = np.abs(image[hit] - expected[hit]) / np.maximum(np.abs(expected[hit]), 1e-6)
    # Measured: 1.9e-5 at most (the rim's), 2.1e-5 for the mirror lobe at n = 200.
    assert rel.max() < 1e-4, f"max relative error {rel.max():.3e}"
    # Background pixels see nothing.
    assert np.all(image[~hit] == 0)


def test_shadow_factor_blocks_the_light():
    d = scene_dict("half", 0.5, 10.0)
    # A small sphere between the light and the big one casts a shadow on it.
    d["blocker"] = {"type": "sphere", "center": (0.5 * LIGHT).tolist(), "radius": 0.4,
                    "bsdf": {"type": "ref", "id": "mat"}}
    shadowed = np.asarray(mi.render(mi.load_dict(d), spp=1)).reshape(-1, 3)
    d["integrator"]["shadows"] = False
    unshadowed = np.asarray(mi.render(mi.load_dict(d), spp=1)).reshape(-1, 3)
    darker = np.all(shadowed < unshadowed - 1e-6, axis=1)
    assert darker.sum() > 10
    # In the umbra only the ambient term is left.
    ambient = AMBIENT * KA
    assert np.any(np.all(np.abs(shadowed - ambient) < 1e-6, axis=1) & darker)
    dr.eval()
