"""A light's position fitted through the trace-once path, per target: the cached
first hits lit anew at each shading, shadow rays included, give the images, Jacobians
and sums of rendering in full."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from references import central_difference
from test_specialise import _close, _host_sums, _scenes, _weights

import lumo
from lumo.errors import SceneError
from lumo.plugins.scene import occluders
from lumo.render.renderer import Renderer
from lumo.render.values import own_keys

# Two targets, each under its own light, whose position is that target's own parameter;
# the lights' intensity is one parameter of both (which also scales the light).
SETS = [{"light_x": 1.5, "light_y": -1.0}, {"light_x": -2.0, "light_y": 0.5, "light_z": 2.5}]
KEYS = ["mat.ks", "mat.n", "light.position", "light.position", "light.intensity.value"]
SCOPES = [None, None, 0, 1, None]


def _renderers(root, *options):
    """The pebble's two targets rendered with each of `options` (default: in full,
    traced once and frozen, and traced once, not frozen)."""
    scenes = _scenes(root, "phong_shadow", SETS, resolution=24)
    return [Renderer([s() for s in scenes], KEYS, scopes=SCOPES, spp=2, seed=3, **option)
            for option in options or ({"specialise": False}, {}, {"freeze": False})]


def test_a_moved_light_lights_the_cached_hits_as_a_full_render_does(root):
    general, special, traced = _renderers(root)
    assert occluders(general.scenes[0])  # the pebble shadows the floor
    assert all(special.traceable) and not any(general.traceable)
    assert special.traces.moved == [(0,), (0,)]
    x0 = general.values.current()
    np.testing.assert_allclose(x0[2:], [1.5, -1.0, 3.0, -2.0, 0.5, 2.5, 20.0, 20.0, 20.0])
    for x in (x0, x0 + np.array([0.1, 5.0, 0.3, -0.2, 0.4, 0.2, 0.3, -0.5, 2.0, 3.0, 1.0])):
        ig, jg = general.render_with_jacobian(x)
        for renderer in (special, traced):  # frozen (two BSDFs: through pointers), and not
            i, j = renderer.render_with_jacobian(x)
            assert _close(ig, i) and _close(jg, j)
        # A target's light moves its image alone.
        assert np.abs(jg[0, ..., 2:5]).max() > 0 and np.abs(jg[1, ..., 2:5]).max() == 0
        assert np.abs(jg[1, ..., 5:8]).max() > 0 and np.abs(jg[0, ..., 5:8]).max() == 0
    # The shadow moved with the light: some floor pixels lit at one point, dark at the other.
    lit = general.render(x0)[0].sum(axis=-1) > 0
    assert np.any(lit != (general.render(x)[0].sum(axis=-1) > 0))


def _check_against_differences(renderer, columns, h, edges=0.01):
    """Assert that the Jacobian's `columns` at the renderer's values are the images'
    central differences (step `h`). A pixel whose stencil straddles the terminator,
    where `max(0, N.L)` has a kink, or a shadow's edge, where visibility jumps (no
    derivative), has no difference to compare with: those whose second-order
    differences at h and 2h disagree by over 1e-3 of the column's largest, or 1% of
    their own, are left out (at most a share `edges` of them). The bar, 1.1e-3 of the
    column's largest, is three times the largest error measured (3.7e-4, a directional
    light's `phi`, llvm_ad_rgb); a column 0.5% off fails."""
    x = renderer.values.current()
    _, jacobian = renderer.render_with_jacobian(x)
    for k in columns:
        difference = central_difference(renderer, x, k, h)
        scale = np.abs(difference).max()
        assert scale > 0
        near = central_difference(renderer, x, k, h, order=2)
        gap = np.abs(near - central_difference(renderer, x, k, 2 * h, order=2))
        kink = (gap > 1e-3 * scale) | (gap > 1e-2 * np.abs(near))
        assert kink.sum() <= edges * kink.size
        for off, fails in ((1.0, False), (1.005, True)):
            err = np.abs(off * jacobian[..., k] - difference)[~kink].max() / scale
            assert (err >= 1.1e-3) == fails, (renderer.values.components[k].label, off, err)


def test_the_positions_jacobian_matches_central_differences(root):
    """The Jacobian in a light's position is the images' derivative (the sphere alone,
    no shadow edge)."""
    scenes = _scenes(root, "phong_sphere", SETS, resolution=24)
    renderer = Renderer([s() for s in scenes], KEYS, scopes=SCOPES, spp=2, seed=3)
    assert all(renderer.traceable)
    _check_against_differences(renderer, range(2, 8), 0.005)


def _directional(root, **options):
    """The photometric sphere under a directional light, its direction fitted."""
    scene = lumo.load_scene(root / "scenes" / "photometric_phong.xml", {
        "width": 24, "height": 24, "half_width": 12.0, "radius": 10.0, "ks": 0.3,
        "n": 20.0, "light_x": 0.4, "light_y": 0.3, "light_z": 0.8})
    return Renderer([scene], ["light.theta", "light.phi", "mat.ks"], spp=2, seed=3,
                    **options)


def test_a_directional_lights_angles_are_its_direction(root):
    special, general = _directional(root), _directional(root, specialise=False)
    assert special.traceable == [True] and special.traces.moved == [(0,)]
    toward = np.array([0.4, 0.3, 0.8]) / np.linalg.norm([0.4, 0.3, 0.8])
    x0 = special.values.current()
    np.testing.assert_allclose(x0[:2], [np.degrees(np.arccos(toward[2])),
                                        np.degrees(np.arctan2(0.3, 0.4))], rtol=1e-5)
    for x in (x0, x0 + np.array([5.0, -20.0, 0.1])):
        ig, jg = general.render_with_jacobian(x)
        i, j = special.render_with_jacobian(x)
        assert _close(ig, i) and _close(jg, j)
    # Written back, the angles are those the scene's light shines from.
    np.testing.assert_allclose(special.values.current(), x, rtol=1e-5)
    _check_against_differences(special, [0, 1], 0.05)


def test_residual_sums_of_moved_lights_are_the_images_and_jacobians(root):
    _, special, traced = _renderers(root)
    x = special.values.current()
    targets = traced.render(x * 1.05).astype(np.float64)
    scale = _weights(targets)
    sums = special.residual_sums(targets, scale)
    assert sums is not None and sums.groups == [[0], [1]]  # a light of its own each
    ys = [x * (1 - 0.03 * k) for k in range(3)]
    got = [sums.sums(y) for y in ys]  # one call after another, as in a fit
    assert [f.n_recordings for f in sums.passes] == [1, 1]
    for y, sums_y in zip(ys, got, strict=True):
        for a, b in zip(sums_y, _host_sums(traced, y, targets, scale), strict=True):
            assert _close(np.asarray(b), np.asarray(a), rtol=1e-5)


def test_a_moved_light_compiles_nothing_after_the_first_step(root):
    (special,) = _renderers(root, {})
    x = special.values.current()
    special.render_with_jacobian(x)
    special.render_with_jacobian(x * 1.01)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        special.render_with_jacobian(x * 1.02)
        compiled = [k for k in dr.kernel_history() if not k.get("cache_hit", True)]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert compiled == []


def test_one_key_fitted_twice_in_a_scene_is_refused(root):
    scenes = _scenes(root, "phong_sphere", SETS, resolution=8)
    with pytest.raises(SceneError, match="'light.position' is fitted twice in target 0"):
        Renderer([s() for s in scenes], ["light.position", "light.position"], scopes=[None, 0])


def test_a_mistyped_light_key_names_lumos_own_keys(root):
    """Keys Mitsuba does not list as differentiable but lumo fits (a point light's
    position, a directional light's angles) are offered for a key that is not there."""
    point = _scenes(root, "phong_shadow", SETS[:1], resolution=8)[0]()
    with pytest.raises(SceneError, match=r"'light.positon' \(did you mean 'light.position'"
                                         r"\?\).*, and lumo's own: light.position$"):
        Renderer([point], ["light.positon"])
    sun = lumo.load_scene(root / "scenes" / "photometric_phong.xml")
    with pytest.raises(SceneError, match=r"\(did you mean 'light.theta'\?\).*lumo's own: "
                                         r"light.theta, light.phi$"):
        Renderer([sun], ["light.thet"])
    # Unnamed lights have no key of lumo's own to offer (`mi.traverse` names them by
    # address).
    unnamed = mi.load_string(
        '<scene version="3.0.0"><integrator type="lumo_whitted"/>'
        '<emitter type="point"><point name="position" x="0" y="0" z="1"/></emitter>'
        '<emitter type="constant"/></scene>')
    assert own_keys(unnamed, mi.traverse(unnamed)) == []


def test_exposure_white_balance_and_ambient_shade_the_cached_hits(root):
    """The integrator's exposure (each target's own), white balance and ambient term
    act at shading: traced once, the images and Jacobians of rendering in full."""
    keys = ["integrator.exposure", "integrator.exposure", "integrator.white_balance",
            "integrator.ambient", "mat.ks"]
    scopes = [0, 1, None, None, None]
    scenes = _scenes(root, "phong_shadow", SETS, resolution=24)
    general, special = (Renderer([s() for s in scenes], keys, scopes=scopes, spp=2, seed=3,
                                 **option) for option in ({"specialise": False}, {}))
    assert all(special.traceable) and special.coverage() is None  # every pixel moves
    x0 = general.values.current()
    np.testing.assert_allclose(x0, [1, 1, 1, 1, 1, 0, 0, 0, 0.4])
    x = np.array([0.8, 1.3, 1.1, 0.9, 1.2, 0.1, 0.2, 0.05, 0.5])
    ig, jg = general.render_with_jacobian(x)
    i, j = special.render_with_jacobian(x)
    assert _close(ig, i) and _close(jg, j)
    # The exposure is a scale on the image: its column is the image over it.
    np.testing.assert_allclose(jg[0, ..., 0], ig[0] / 0.8, rtol=1e-5, atol=1e-7)
    assert np.abs(jg[1, ..., 0]).max() == 0 and np.abs(jg[0, ..., 1]).max() == 0
    assert np.abs(jg[..., 5:8]).max() > 0  # the ambient term, on from 0
    # White balance: channel c's gain moves channel c alone.
    assert np.abs(jg[..., 0, 2]).max() > 0 and np.abs(jg[..., 1, 2]).max() == 0


@pytest.mark.parametrize("keys", [["light.position", "mat.ks"], ["mat.ks", "mat.n"]])
def test_sums_that_call_one_bsdf_directly_read_the_scene_where_they_light_it(keys):
    """One material on a sphere and the floor it shadows: shading calls it directly, yet
    a light lit anew reads the scene (the light's intensity, not fitted; the shapes its
    shadow rays meet), as the ambient term, not fitted, reads the integrator: the pass
    takes the scene as its input, recorded once, and gives the host's sums."""
    def scene():
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "lumo_whitted", "ambient": 0.1},
            "sensor": {"type": "perspective", "fov": 40, "to_world": mi.ScalarTransform4f()
                       .look_at(origin=[0, -5.5, 4], target=[0, 0, 0.3], up=[0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                "rfilter": {"type": "box"}}},
            "mat": {"type": "lumo_phong", "id": "mat", "ks": 0.3, "n": 20.0},
            "ball": {"type": "sphere", "center": [0, 0, 1], "bsdf": {"type": "ref", "id": "mat"}},
            "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([4, 4, 1]),
                      "bsdf": {"type": "ref", "id": "mat"}},
            "light": {"type": "point", "position": [1.5, -1, 3],
                      "intensity": {"type": "rgb", "value": 20}}})

    special = Renderer([scene()], keys, spp=2, seed=1)
    reference = Renderer([scene()], keys, spp=2, seed=1, freeze=False)
    assert occluders(special.scenes[0]) and isinstance(special.traces.of(0).shader, mi.BSDF)
    x = special.values.current()
    targets = reference.render(x * 1.02).astype(np.float64)
    scale = _weights(targets)
    sums = special.residual_sums(targets, scale)
    ys = [x * (1 - 0.01 * k) for k in range(3)]
    got = [sums.sums(y) for y in ys]
    assert [f.n_recordings for f in sums.passes] == [1]
    for y, sums_y in zip(ys, got, strict=True):
        for a, b in zip(sums_y, _host_sums(reference, y, targets, scale), strict=True):
            assert _close(np.asarray(b), np.asarray(a), rtol=1e-5)


def test_a_spot_lights_position_is_lit_anew_and_its_cone_turns_with_it(root, tmp_path):
    """A spot light's `position` (lumo's key: its `to_world`'s translation, its
    orientation kept) over the pebble and its floor: the cone's edge and the shadow move
    with it, the same images and Jacobians as rendering in full, the position read back
    as written, and the Jacobian the images' derivative away from the shadow's and the
    cone's edges (measured: 33 to 43 of the 1728 pixel channels left out, 2.5% at most)."""
    text = (root / "scenes" / "phong_shadow.xml").read_text()
    start, end = text.index('    <emitter type="point"'), text.index("</emitter>") + 10
    spot = ('    <emitter type="spot" id="spot">\n'
            '        <float name="cutoff_angle" value="40"/>\n'
            '        <float name="beam_width" value="30"/>\n'
            '        <rgb name="intensity" value="30"/>\n'
            '        <transform name="to_world">\n'
            '            <lookat origin="1, -1.5, 3.5" target="0, 0, 0" up="0, 0, 1"/>\n'
            '        </transform>\n    </emitter>')
    path = tmp_path / "spot.xml"
    path.write_text(text[:start] + spot + text[end:])
    (tmp_path / "meshes").symlink_to(root / "scenes" / "meshes")
    special, general = (Renderer([lumo.load_scene(path, {"resolution": 24})],
                                 ["spot.position", "mat.ks"], spp=2, seed=3, **option)
                        for option in ({}, {"specialise": False}))
    assert special.traceable == [True] and special.traces.moved == [(0,)]
    x0 = special.values.current()
    np.testing.assert_allclose(x0, [1.0, -1.5, 3.5, 0.4], rtol=1e-6)
    for x in (x0, x0 + np.array([0.2, 0.3, -0.1, 0.1])):
        ig, jg = general.render_with_jacobian(x)
        i, j = special.render_with_jacobian(x)
        assert _close(ig, i) and _close(jg, j)
    np.testing.assert_allclose(special.values.current(), x, rtol=1e-6)
    special.render_with_jacobian(x0)
    _check_against_differences(special, [0, 1, 2], 0.005, edges=0.03)
