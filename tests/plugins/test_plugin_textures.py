"""Textures on lumo's BSDFs: `lumo_phong`'s `kd`, `ka`, `ks` and `n`,
`lumo_cooktorrance`'s `kd`, `ks`, `roughness` and `eta`, and every coefficient, exponent
and `eta` of `lumo_hall` take a Mitsuba texture, read at the hit's `uv`, as well as a
number.

1. A texture of one value everywhere renders the image of that constant, and a
   checkerboard the constants of its two squares, each where its squares are.
2. A textured scene traces once, and the trace gives `mi.render`'s image; its other
   parameters fit, the texture held.
3. A bitmap's texels are `mi.traverse`'s `<bsdf>.<property>.data`; texels outside the
   property's domain are refused, naming the property; a `Renderer` refuses them as a
   key (it takes one value per key; `lumo.fit` fits texels). `lumo_blend` takes
   numbers only, and refuses a texture by name.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

import lumo


def _scene(bsdf: dict, width: int = 32) -> mi.Scene:
    return mi.load_dict({
        # An ambient light for ka; a light behind the sphere for lumo_hall's
        # transmitted lobes.
        "type": "scene", "integrator": {"type": "lumo_whitted",
                                        "ambient": {"type": "rgb", "value": [0.5, 0.5, 0.5]}},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                              up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": width, "height": width,
                            "rfilter": {"type": "box"}}},
        "mat": bsdf, "sphere": {"type": "sphere", "bsdf": {"type": "ref", "id": "mat"}},
        # A backdrop, which the mirror and refracted rays of lumo_hall reach.
        "backdrop": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate(
            [0, 0, -2]) @ mi.ScalarTransform4f().scale(4), "bsdf": {
                "type": "lumo_phong", "kd": {"type": "rgb", "value": [0.5, 0.5, 0.5]},
                "ks": 0.0}},
        "light": {"type": "point", "position": [2, 2, 4],
                  "intensity": {"type": "rgb", "value": 25}},
        "back": {"type": "point", "position": [0.5, 0.5, -1.6],
                 "intensity": {"type": "rgb", "value": 2}}})


def _bitmap(values) -> dict:
    return {"type": "bitmap", "data": mi.TensorXf(np.asarray(values, dtype=np.float32)),
            "raw": True}


def _render(scene) -> np.ndarray:
    return np.asarray(mi.render(scene, spp=4, seed=1), dtype=np.float64)


CASES = {  # plugin: {property: (constant, texture of that constant)}
    "lumo_phong": {"kd": ([0.3, 0.2, 0.1], np.full((4, 4, 3), [0.3, 0.2, 0.1])),
                   "ka": ([0.1, 0.1, 0.1], np.full((4, 4, 3), 0.1)),
                   "ks": (0.4, np.full((4, 4, 1), 0.4)),
                   "n": (40.0, np.full((4, 4, 1), 40.0))},
    "lumo_cooktorrance": {"kd": ([0.3, 0.2, 0.1], np.full((4, 4, 3), [0.3, 0.2, 0.1])),
                          "ks": (0.6, np.full((4, 4, 1), 0.6)),
                          "roughness": (0.2, np.full((4, 4, 1), 0.2)),
                          "eta": (1.5, np.full((4, 4, 1), 1.5))},
    "lumo_hall": {"kd": ([0.3, 0.2, 0.1], np.full((4, 4, 3), [0.3, 0.2, 0.1])),
                  "ks": (0.3, np.full((4, 4, 1), 0.3)),
                  "n": (30.0, np.full((4, 4, 1), 30.0)),
                  "kdt": ([0.1, 0.2, 0.1], np.full((4, 4, 3), [0.1, 0.2, 0.1])),
                  "kt": (0.4, np.full((4, 4, 1), 0.4)),
                  "nt": (20.0, np.full((4, 4, 1), 20.0)),
                  "ks_mirror": (0.2, np.full((4, 4, 1), 0.2)),
                  "kt_refract": (0.7, np.full((4, 4, 1), 0.7)),
                  "eta": (1.4, np.full((4, 4, 1), 1.4)),
                  "ka": ([0.1, 0.1, 0.1], np.full((4, 4, 3), 0.1))},
}


# The other properties of each case: lumo_hall's lobes are off by default.
BASE = {"lumo_hall": {"ks": 0.3, "kt": 0.4}}


def _value(v):
    return {"type": "rgb", "value": v} if isinstance(v, list) else v


@pytest.mark.parametrize("plugin,name", [(p, n) for p, c in CASES.items() for n in c])
def test_a_uniform_texture_renders_as_its_constant(plugin, name):
    constant, texels = CASES[plugin][name]
    base = {"type": plugin, **BASE.get(plugin, {})}
    plain = _render(_scene({**base, name: _value(constant)}))
    textured = _render(_scene({**base, name: _bitmap(texels)}))
    np.testing.assert_allclose(textured, plain, rtol=1e-5, atol=1e-6)
    # The property shows in the image: another constant renders another image.
    other = [0.8 * c for c in constant] if isinstance(constant, list) else 0.8 * constant
    assert np.abs(_render(_scene({**base, name: _value(other)})) - plain).max() > 1e-3


def test_a_checkerboard_renders_each_squares_constant_where_its_squares_are():
    def checker(a, b):
        return {"type": "checkerboard", "color0": {"type": "rgb", "value": a},
                "color1": {"type": "rgb", "value": b}}

    board = _render(_scene({"type": "lumo_phong", "kd": checker([0.1, 0.2, 0.3],
                                                                [0.6, 0.5, 0.4])}))
    first = _render(_scene({"type": "lumo_phong", "kd": {"type": "rgb",
                                                         "value": [0.1, 0.2, 0.3]}}))
    second = _render(_scene({"type": "lumo_phong", "kd": {"type": "rgb",
                                                          "value": [0.6, 0.5, 0.4]}}))
    # Every pixel wholly on one square is that square's constant; both squares show.
    on_first = np.all(np.isclose(board, first, rtol=1e-5, atol=1e-6), axis=-1)
    on_second = np.all(np.isclose(board, second, rtol=1e-5, atol=1e-6), axis=-1)
    lit = np.any(first > 0, axis=-1)
    assert on_first[lit].mean() > 0.3 and on_second[lit].mean() > 0.3
    assert (on_first | on_second)[lit].mean() > 0.8  # the rest straddle an edge


def test_a_textured_scene_traces_once_and_its_other_parameters_fit():
    kd = _bitmap(np.random.default_rng(0).uniform(0.1, 0.6, (8, 8, 3)))
    scene = _scene({"type": "lumo_cooktorrance", "kd": kd, "ks": 0.6, "roughness": 0.2})
    renderer = lumo.Renderer([scene], ["mat.ks", "mat.roughness"], spp=4, seed=1)
    assert renderer.traceable == [True]
    truth = renderer.values.current()
    target = renderer.render(truth)
    np.testing.assert_allclose(target[0], _render(scene), rtol=1e-5, atol=1e-6)
    # Gauss-Newton on the Jacobian from 20% off: the texture is held, ks and roughness
    # come back.
    x = truth * np.array([1.2, 0.8])
    for _ in range(8):
        image, jacobian = renderer.render_with_jacobian(x)
        J = jacobian.reshape(-1, 2).astype(np.float64)
        r = (image - target).reshape(-1).astype(np.float64)
        x = x - np.linalg.lstsq(J, r, rcond=None)[0]
    np.testing.assert_allclose(x, truth, rtol=1e-5)


def test_a_bitmaps_texels_are_traversed_and_checked():
    scene = _scene({"type": "lumo_phong", "ks": _bitmap(np.full((2, 2, 1), 0.4))})
    params = mi.traverse(scene)
    assert "mat.ks.data" in params.keys() and "mat.ks" not in params.keys()
    with pytest.raises(RuntimeError, match=r"lumo_phong: property 'ks' must be >= 0 in every "
                                           r"texel, got texels from -0.5 to 0.4"):
        _scene({"type": "lumo_phong", "ks": _bitmap([[[0.4], [-0.5]]])})
    with pytest.raises(lumo.SceneError, match=r"'mat.ks.data' is a texture's texels \(4 "
                                              r"values\).*`lumo.fit` fits texels"):
        lumo.Renderer([scene], ["mat.ks.data"])


@pytest.mark.parametrize("plugin", ["lumo_blend"])
def test_the_bsdfs_without_textures_refuse_one_by_name(plugin):
    with pytest.raises(RuntimeError, match=rf"{plugin}: property 'ks' is a texture "
                                           rf"\(Checkerboard\); {plugin} takes a number"):
        mi.load_dict({"type": plugin, "ks": {"type": "checkerboard"}})


def test_a_bitmap_reads_as_mitsubas_own_diffuse():
    """lumo_phong's diffuse lobe with the energy normalisation is Lambert's `kd / pi`,
    Mitsuba's `diffuse`: the same bitmap on either, read at the sphere's `uv` (every
    wrap of the bilinear lookup round the sphere), gives the same image within float32
    rounding."""
    rng = np.random.default_rng(4)
    texels = rng.uniform(0.05, 0.95, (7, 10, 3))

    def render(bsdf):
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": "lumo_whitted"},
            "sensor": {"type": "orthographic", "to_world": mi.ScalarTransform4f().look_at(
                origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                "film": {"type": "hdrfilm", "width": 48, "height": 48,
                         "rfilter": {"type": "box"}}},
            "sphere": {"type": "sphere", "bsdf": bsdf},
            "light": {"type": "point", "position": [2, 2, 4],
                      "intensity": {"type": "rgb", "value": 25}}})
        return _render(scene)

    lumo_image = render({"type": "lumo_phong", "kd": _bitmap(texels), "ks": 0.0,
                         "normalization": "energy"})
    mitsuba_image = render({"type": "diffuse", "reflectance": _bitmap(texels)})
    assert mitsuba_image.max() > 0.1
    np.testing.assert_allclose(lumo_image, mitsuba_image, rtol=1e-5, atol=1e-6)
