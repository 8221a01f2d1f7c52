"""Trace once, shade many: the specialised path gives the general path's
images, Jacobians and fitted values, and does only what the scene needs."""

import dataclasses
import gc

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lumo
from lumo.plugins.scene import occluders
from lumo.render.analysis import trace_once
from lumo.render.renderer import Renderer


def _pair(scenes, keys, **kwargs):
    """The same scenes rendered in full and specialised."""
    general = Renderer([scene() for scene in scenes], keys, specialise=False, **kwargs)
    special = Renderer([scene() for scene in scenes], keys, **kwargs)
    return general, special


def _close(a, b, rtol=1e-6):
    """`|a - b| <= rtol * max|a|`, elementwise."""
    scale = max(float(np.abs(a).max()), 1e-30)
    return float(np.abs(a - b).max()) <= rtol * scale


def _scenes(root, name, sets, **values):
    return [lambda s=s: lumo.load_scene(root / "scenes" / f"{name}.xml", {**values, **s})
            for s in sets]


CASES = {
    # Two lights (targets) and an RGB kd among the keys.
    "phong": ("phong_sphere", [{"light_x": 2}, {"light_x": -3, "light_z": 3}],
              ["mat.ks", "mat.n", "mat.kd"], {"resolution": 24}),
    "phong mirror energy": ("phong_sphere", [{}], ["mat.ks", "mat.n"],
                            {"resolution": 24, "lobe": "mirror", "normalization": "energy"}),
    "cook-torrance": ("cooktorrance_sphere", [{}], ["mat.ks", "mat.roughness", "mat.eta"],
                      {"resolution": 24}),
    # A light's intensity scales its light: traced at 1, shaded times the value.
    "point light's intensity": ("phong_sphere", [{"light_x": 2}, {"light_x": -3}],
                                ["light.intensity.value", "mat.ks"], {"resolution": 24}),
    # Behind glass with eta fitted, the tree traced anew in buffers of fixed sizes: its
    # lights hold their values (not scaled again), and children of weight 0 whose
    # weight carries a derivative are counted in the buffers' sizes.
    "a light's intensity and a mirror weight of 0 behind glass, with eta": (
        "hall_sphere", [{}], ["back.intensity.value", "glass.eta", "glass.ks_mirror"],
        {"resolution": 12, "ks_mirror": 0.0, "max_depth": 4}),
    "directional light's irradiance": ("photometric_phong", [{}],
                                       ["light.irradiance.value", "mat.ks", "mat.n"],
                                       {"width": 24, "height": 24, "half_width": 12.0,
                                        "radius": 10.0, "ks": 0.3}),
}


@pytest.mark.parametrize("case", CASES)
def test_same_images_and_jacobians(root, case):
    name, sets, keys, values = CASES[case]
    general, special = _pair(_scenes(root, name, sets, **values), keys, spp=2, seed=3)
    assert all(special.traceable) and not any(general.traceable)
    x0 = general.values.current()
    for x in (x0, x0 * 1.2):
        ig, jg = general.render_with_jacobian(x)
        is_, js = special.render_with_jacobian(x)
        assert _close(ig, is_) and _close(jg, js)
        assert _close(general.render(x * 0.9), special.render(x * 0.9))
    assert np.abs(jg).max() > 0


@pytest.mark.parametrize("max_depth", [6, 1])
def test_same_images_with_ambient_area_light_and_shadows(max_depth):
    """A mesh that shadows itself, an area light (sampled, so the sampler's draws must
    match) and the ambient term; at max_depth 1, the emitters seen directly alone."""
    def scene():
        return mi.load_dict({
            "type": "scene",
            "integrator": {"type": "lumo_whitted", "ambient": 0.3, "max_depth": max_depth},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": mi.ScalarTransform4f().look_at([0, 1, 4], [0, 0, 0],
                                                                  [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 24, "height": 24}},
            "mat": {"type": "lumo_phong", "id": "mat", "ks": 0.3, "n": 30.0},
            "cube": {"type": "cube", "bsdf": {"type": "ref", "id": "mat"}},
            "floor": {"type": "rectangle", "bsdf": {"type": "ref", "id": "mat"},
                      "to_world": mi.ScalarTransform4f().translate([0, -1, 0])
                      .rotate([1, 0, 0], -90).scale(4)},
            "lamp": {"type": "rectangle", "emitter": {"type": "area", "radiance": 5.0},
                     "to_world": mi.ScalarTransform4f().translate([1, 3, 1])
                     .rotate([1, 0, 0], 90)},
            "sun": {"type": "directional", "direction": [0.3, -1, -0.2], "irradiance": 2.0},
        })

    general, special = _pair([scene], ["mat.ks", "mat.n", "mat.kd"], spp=3)
    assert occluders(general.scenes[0]) and all(special.traceable)
    x = general.values.current() * 1.1
    ig, jg = general.render_with_jacobian(x)
    is_, js = special.render_with_jacobian(x)
    assert _close(ig, is_) and _close(jg, js)
    # At max_depth 1 no local term is added, ambient included: the lamp faces away.
    assert (np.abs(ig).max() > 0) == (max_depth > 1)


def test_teapot_with_self_shadowing(root):
    general, special = _pair(_scenes(root, "cooktorrance_teapot", [{}], resolution=24),
                             ["mat.roughness", "mat.ks"])
    assert occluders(general.scenes[0])
    x = general.values.current()
    assert _close(general.render_with_jacobian(x)[1], special.render_with_jacobian(x)[1])


def test_what_cannot_be_traced_once_is_rendered_in_full(root, phong_scene_path):
    # A spot light's cone changes which hits its light reaches (a point light's
    # position is lit anew at each shading, its intensity only scales it); new samples
    # every evaluation change the trace; Mitsuba's own integrators do not split
    # tracing from shading.
    phong = lumo.load_scene(phong_scene_path, {"resolution": 8})
    assert trace_once(phong, ["light.position"]) is None
    assert Renderer([phong], ["light.intensity.value"]).traceable == [True]
    spot = mi.load_dict({"type": "scene", "integrator": {"type": "lumo_whitted"},
                         "ball": {"type": "sphere"}, "spot": {"type": "spot"}})
    assert "'spot.cutoff_angle' is not a BSDF's parameter" in trace_once(
        spot, ["spot.cutoff_angle"])
    assert Renderer([phong], ["mat.ks"], reseed=True).traceable == [False]
    assert Renderer([phong], ["mat.ks"]).traceable == [True]
    prb = mi.load_dict({"type": "scene", "integrator": {"type": "prb"},
                        "sensor": {"type": "perspective", "film": {"type": "hdrfilm",
                                                                   "width": 4, "height": 4}},
                        "mat": {"type": "lumo_phong", "id": "mat"},
                        "ball": {"type": "sphere", "bsdf": {"type": "ref", "id": "mat"}},
                        "light": {"type": "point", "position": [0, 0, 3]}})
    assert Renderer([prb], ["mat.ks"]).traceable == [False]


def test_traced_once_per_fit(phong_scene_path, monkeypatch):
    scene = lumo.load_scene(phong_scene_path, {"resolution": 16})
    integrator = scene.integrator()
    calls = []
    trace = integrator.schedule_trace
    monkeypatch.setattr(integrator, "schedule_trace",
                        lambda *a, **k: calls.append(1) or trace(*a, **k))
    r = Renderer([scene], ["mat.ks", "mat.n"])
    for k in range(4):
        r.render_with_jacobian(np.array([0.3 + 0.01 * k, 30.0 + k]))
        r.render(np.array([0.2, 10.0 + k]))
    assert len(calls) == 1


def _kernel_ops(renderer, x):
    # A BSDF call traces every live BSDF: the scenes of earlier tests must be gone.
    gc.collect()
    renderer.render_with_jacobian(x)  # compiles
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        renderer.render_with_jacobian(x * 1.01)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return sum(k["operation_count"] for k in history if k["type"] == dr.KernelType.JIT)


def test_shading_the_cache_costs_fewer_operations(root):
    general, special = _pair(_scenes(root, "phong_sphere", [{}], resolution=16),
                             ["mat.ks", "mat.n"])
    x = general.values.current()
    assert _kernel_ops(special, x) < 0.7 * _kernel_ops(general, x)


def test_coverage_is_where_the_jacobian_can_be_nonzero(root):
    general, special = _pair(_scenes(root, "phong_sphere", [{}], resolution=32),
                             ["mat.ks", "mat.n", "mat.kd"])
    covered = special.coverage()
    _, jac = general.render_with_jacobian(general.values.current())
    assert covered.shape == jac.shape[:-1]
    assert not np.any(jac[~covered])
    # The sphere of radius 1 in an orthographic view 2.4 wide covers pi / 2.4^2.
    assert abs(covered.mean() - np.pi / 2.4**2) < 0.03
    assert general.coverage() is None


def test_same_fitted_values(root):
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    results = [lumo.fit(spec.replace(render=dataclasses.replace(spec.render, specialise=s)))
               for s in (False, True)]
    general, special = results
    assert general.status == special.status == "successful"
    for name, p in general.parameters.items():
        assert abs(p["value"] - special.parameters[name]["value"]) <= 1e-6 * abs(p["value"])
    # The specialised fit's residuals are the covered pixels only.
    assert special.residual_count < general.residual_count


@pytest.mark.parametrize("plugin, extra", [("lumo_phong", {"n": 30.0}),
                                           ("lumo_cooktorrance", {"roughness": 0.3})])
@pytest.mark.parametrize("zero", ["kd", "ks"])
def test_a_zero_lobe_is_left_out_and_changes_nothing(plugin, extra, zero):
    values = {"kd": {"type": "rgb", "value": [0.3, 0.4, 0.5]}, "ks": 0.4, **extra}
    values[zero] = {"type": "rgb", "value": [0.0] * 3} if zero == "kd" else 0.0
    bsdf = mi.load_dict({"type": plugin, **values})
    assert (bsdf.diffuse_on, bsdf.specular_on) == (zero != "kd", zero != "ks")
    si = dr.zeros(mi.SurfaceInteraction3f, 64)
    rng = np.random.default_rng(1)
    si.wi = dr.normalize(mi.Vector3f(*(rng.normal(size=(3, 64)) + [[0], [0], [2]])))
    wo = dr.normalize(mi.Vector3f(*(rng.normal(size=(3, 64)) + [[0], [0], [1]])))
    ctx = mi.BSDFContext()
    left_out = bsdf.eval(ctx, si, wo)
    left_out_pdf = bsdf.pdf(ctx, si, wo)
    # A derivative on the zero weight brings its lobe back into the kernel.
    params = mi.traverse(bsdf)
    weight = params[zero]
    dr.enable_grad(weight)
    params.update()
    assert bsdf.diffuse_on and bsdf.specular_on
    with dr.suspend_grad():
        traced = bsdf.eval(ctx, si, wo)
        traced_pdf = bsdf.pdf(ctx, si, wo)
    assert np.array_equal(np.asarray(left_out), np.asarray(traced))
    assert np.allclose(np.asarray(left_out_pdf), np.asarray(traced_pdf), rtol=1e-6, atol=0)
    dr.disable_grad(weight)  # the BSDF stays registered until collected
    params.update()


def test_a_zero_lobe_costs_no_operations(phong_scene_path):
    def ops(ks):
        scene = lumo.load_scene(phong_scene_path, {"resolution": 16, "ks": ks})
        return _kernel_ops(Renderer([scene], ["mat.kd"]), np.array([0.2, 0.3, 0.6]))

    assert ops(0.0) < 0.8 * ops(0.4)


def test_resolution_reaches_a_sensor_without_an_id(phong_scene_path):
    # The film's key is `object_<address>.film.size` when the sensor has no id.
    r = Renderer([lumo.load_scene(phong_scene_path)], ["mat.ks"], resolution=(12, 8))
    assert r.render(np.array([0.3])).shape == (1, 8, 12, 3)


@pytest.mark.parametrize("name, keys", [("hall_sphere", ["glass.eta"]),
                                        ("hall_slab", None)])
def test_refraction_traces_the_first_hits_once(root, name, keys):
    """Behind glass only the mirror and refracted rays are traced anew: the same
    images and Jacobians (eta's through where the refracted rays land)."""
    scenes = _scenes(root, name, [{}], resolution=16)
    if keys is None:
        params = mi.traverse(scenes[0]())
        keys = [k for k in params.keys() if k.endswith((".eta", ".kt_refract"))][:2]
    general, special = _pair(scenes, keys, spp=2)
    assert all(special.traceable) and special.coverage() is None
    x = general.values.current() * 1.02
    ig, jg = general.render_with_jacobian(x)
    is_, js = special.render_with_jacobian(x)
    assert _close(ig, is_) and _close(jg, js)
    assert np.abs(jg).max() > 0


def _check_sums(renderer, x, images, jacobian):
    """The renderer's sums in Dr.Jit at `x` against NumPy's from `images` and
    `jacobian`, for targets 10% above the images."""
    targets = images * 1.1
    sums = renderer.residual_sums(targets, np.ones_like(targets))
    assert sums is not None
    squares, g, gram = sums.sums(x)
    r = (images - targets).reshape(-1).astype(np.float64)
    J = jacobian.reshape(-1, len(x)).astype(np.float64)
    assert np.isclose(squares, r @ r, rtol=1e-5)
    assert np.allclose(g, J.T @ r, rtol=1e-4, atol=1e-6 * np.abs(J.T @ r).max())
    assert np.allclose(gram, J.T @ J, rtol=1e-4, atol=1e-6 * np.abs(J.T @ J).max())


@pytest.mark.parametrize("name, keys, values", [
    ("hall_sphere", ["glass.kt", "glass.nt"], {"kt": 0.5, "nt": 40, "max_depth": 4}),
    ("hall_slab", ["glass.ks_mirror", "glass.kt_refract", "glass.kd"], {})])
def test_a_fit_that_bends_no_ray_traces_the_whole_tree_once(root, name, keys, values):
    """Where no fitted parameter moves a mirror or refracted ray (`eta`), their tree is
    traced with the first hits: the same images and Jacobians as traced anew, from a
    pass that is frozen and whose sums stay in Dr.Jit. A fit of `eta` traces it anew."""
    scenes = _scenes(root, name, [{}], resolution=16, **values)
    general, special = _pair(scenes, keys, spp=2)
    assert special.traces.trees == [True] and special.traces.of(0).tree is not None
    for k in (1.02, 0.97):  # recorded, then replayed
        x = general.values.current() * k
        ig, jg = general.render_with_jacobian(x)
        is_, js = special.render_with_jacobian(x)
        assert _close(ig, is_) and _close(jg, js)
        assert np.all(np.abs(jg).reshape(-1, len(x)).max(axis=0) > 0)
    assert list(special.jacobians.frozen) == [(0, None)]
    _check_sums(special, x, ig, jg)
    bent = Renderer([scenes[0]()], ["glass.eta", *keys[:1]], spp=2)
    assert bent.traces.trees == [False] and bent.traces.of(0).draws is not None


def _with_backdrop(root, tmp_path):
    """The Phong sphere in front of a diffuse rectangle: two BSDFs at the first hits,
    so shading calls them through pointers."""
    source = (root / "scenes" / "phong_sphere.xml").read_text()
    backdrop = ('    <shape type="rectangle" id="backdrop">\n'
                '        <transform name="to_world"><scale x="3" y="3"/>'
                '<translate z="-2"/></transform>\n'
                '        <bsdf type="diffuse"/>\n    </shape>\n</scene>')
    path = tmp_path / "phong_backdrop.xml"
    path.write_text(source.replace("</scene>", backdrop))
    return path


def test_a_trace_keeps_what_its_bsdfs_read_and_is_one_kernel(root, tmp_path):
    """lumo's BSDFs read only `wi` of an interaction, and a trace of their scenes keeps
    only that (the rest are literals); a scene with a BSDF that does not say what it
    reads keeps all of it. Every target is traced in one kernel. The images equal the
    general path's (`test_same_images_and_jacobians`, and the backdrop's tests)."""
    scenes = _scenes(root, "phong_sphere", [{"light_x": 2}, {"light_x": -3}, {}],
                     resolution=8)
    renderer = Renderer([s() for s in scenes], ["mat.ks", "mat.n"], spp=2)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history()
        traces = [renderer.traces.of(i) for i in range(3)]
        history = dr.kernel_history()
    intersecting = [k for k in history if k["type"] == dr.KernelType.JIT
                    and k["operation_count"] > 100]
    assert len(intersecting) == 1
    for traced in traces:
        assert traced.read == ("wi",) and dr.width(traced.si.wi) == 8 * 8 * 2
        assert traced.si.p.x.state == dr.VarState.Literal and dr.width(traced.si.n) == 1
        # A frozen pass is handed the fields kept, and rebuilds the rest as zeros.
        packed = traced.packed()
        assert list(packed[0]) == ["wi"]
        rebuilt = type(traced).unpacked(packed).si
        assert dr.all(rebuilt.wi == traced.si.wi, axis=None) and dr.width(rebuilt.p) == 1
    backdrop = lumo.load_scene(_with_backdrop(root, tmp_path), {"resolution": 8})
    full = Renderer([backdrop], ["mat.ks"], spp=2).traces.of(0)
    assert full.read is None and dr.width(full.si.p) == dr.width(full.si.n) == 8 * 8 * 2
    assert full.packed()[0] is full.si


@pytest.mark.parametrize("case", ["phong", "cook-torrance"])
def test_one_bsdf_is_called_directly_and_its_pass_traced(root, case):
    """Where one BSDF covers every first hit, shading calls it directly, and the
    Jacobian pass is traced rather than frozen (cheaper than traversing a frozen
    pass's inputs); the images and Jacobians are the same either way."""
    name, sets, keys, values = CASES[case]
    scenes = _scenes(root, name, sets, **values)
    renderer = Renderer([s() for s in scenes], keys, spp=2, seed=3)
    reference = Renderer([s() for s in scenes], keys, spp=2, seed=3, freeze=False)
    assert all(isinstance(renderer.traces.of(i).shader, mi.BSDF) for i in range(len(sets)))
    x = renderer.values.current()
    for k in range(3):
        image, jac = renderer.render_with_jacobian(x * (1 + 0.1 * k))
        expected_image, expected_jac = reference.render_with_jacobian(x * (1 + 0.1 * k))
        assert _close(image, expected_image) and _close(jac, expected_jac)
    assert renderer.jacobians.frozen == {}


@pytest.mark.parametrize("case", ["phong", "phong mirror energy"])
def test_a_frozen_pass_replays_the_same_jacobians(root, tmp_path, case):
    """From the third step on, the traced-once Jacobian pass of a scene whose shading
    calls its BSDFs through pointers replays recorded kernels (`dr.freeze`); it gives
    the images and Jacobians of the pass traced anew."""
    _, sets, keys, values = CASES[case]
    path = _with_backdrop(root, tmp_path)
    scenes = [lambda s=s: lumo.load_scene(path, {**values, **s}) for s in sets]
    assert not isinstance(Renderer([scenes[0]()], keys).traces.of(0).shader, mi.BSDF)
    traced = Renderer([s() for s in scenes], keys, spp=2, seed=3, freeze=False)
    frozen = Renderer([s() for s in scenes], keys, spp=2, seed=3)
    x0 = traced.values.current()
    for k in range(5):
        x = x0 * (1 + 0.1 * k)
        it, jt = traced.render_with_jacobian(x)
        if_, jf = frozen.render_with_jacobian(x)
        assert _close(it, if_) and _close(jt, jf)
        # The scene holds the values of this step, not those of a recording.
        np.testing.assert_allclose(frozen.values.current(), x, rtol=1e-6)
    recordings = [f.n_recordings for f in frozen.jacobians.frozen.values()]
    assert len(recordings) == len(sets) and max(recordings) <= 2


def _with_kd(path, kd):
    """The Phong sphere with `kd[r]` set as an evaluated (opaque) value."""
    s = lumo.load_scene(path, {"resolution": 16})
    params = mi.traverse(s)
    params["mat.kd"] = mi.Color3f(dr.opaque(mi.Float, kd), 0.2, 0.1)
    params.update()
    return s


def test_a_frozen_pass_reads_the_parameters_not_fitted(root, tmp_path):
    """A parameter that is not fitted is an input of the frozen pass, not baked into
    it: a kd set as an evaluated value, then changed, reaches the replayed kernels."""
    path = _with_backdrop(root, tmp_path)

    def scene(kd):
        return _with_kd(path, kd)

    frozen = Renderer([scene(0.3)], ["mat.ks", "mat.n"], spp=1)
    x = frozen.values.current()
    for k in range(3):
        frozen.render_with_jacobian(x * (1 + 0.1 * k))
    params = mi.traverse(frozen.scenes[0])
    params["mat.kd"] = mi.Color3f(dr.opaque(mi.Float, 0.6), 0.2, 0.1)
    params.update()
    traced = Renderer([scene(0.6)], ["mat.ks", "mat.n"], spp=1, freeze=False)
    frozen.forget()
    image, jac = frozen.render_with_jacobian(x * 1.3)
    expected_image, expected_jac = traced.render_with_jacobian(x * 1.3)
    assert _close(image, expected_image) and _close(jac, expected_jac)


def _host_sums(renderer, x, targets, scale):
    """`(|r|^2, J^T r, J^T J)` of `r = scale (image - targets)` in float64 NumPy."""
    images, jac = renderer.render_with_jacobian(x)
    r = (scale * (images - targets)).reshape(-1)
    J = (scale[..., None] * jac.astype(np.float64)).reshape(-1, renderer.size)
    return r @ r, J.T @ r, J.T @ J


def _weights(images, seed=0):
    """Per pixel and channel weights in [0.5, 1.5], a fifth of them 0, and a third of
    the pixels 0 in every channel (masked out: the sums leave them, with their
    samples)."""
    rng = np.random.default_rng(seed)
    pixels = rng.uniform(size=images.shape[:-1] + (1,)) > 1 / 3
    return rng.uniform(0.5, 1.5, images.shape) * (rng.uniform(size=images.shape) > 0.2) * pixels


@pytest.mark.parametrize("case", ["phong", "cook-torrance"])
def test_residual_sums_in_drjit_are_the_images_and_jacobians(root, case):
    """A fit's sums over its residual, computed in Dr.Jit from the cached trace by a
    frozen pass, are those of the images and Jacobian in float64 NumPy."""
    name, sets, keys, values = CASES[case]
    scenes = _scenes(root, name, sets, **values)
    renderer = Renderer([s() for s in scenes], keys, spp=2, seed=3)
    reference = Renderer([s() for s in scenes], keys, spp=2, seed=3, freeze=False)
    x0 = renderer.values.current()
    targets = reference.render(x0 * 1.1).astype(np.float64)
    scale = _weights(targets)
    sums = renderer.residual_sums(targets, scale)
    # Targets that differ only in their lights are shaded in one pass.
    assert sums is not None and sums.groups == [list(range(len(sets)))]
    for k in range(4):  # one call after another, as in a fit
        x = x0 * (1 - 0.05 * k)
        got, expected = sums.sums(x), _host_sums(reference, x, targets, scale)
        for a, b in zip(got, expected, strict=True):
            assert _close(np.asarray(b), np.asarray(a), rtol=1e-5)
        assert expected[0] > 0 and np.abs(expected[1]).max() > 0
    # Recorded once: the inputs keep their layout from call to call (a scene that the
    # pass captured changed it after the first, and was traversed at every call; the
    # BSDF as an input held the recording's leaves after a replay).
    assert [f.n_recordings for f in sums.passes] == [1]
    # Read after the calls, the scenes hold the last call's values.
    np.testing.assert_allclose(renderer.values.current(), x, rtol=1e-6)
    assert _close(renderer.render(x), reference.render(x))


def test_residual_sums_of_weights_made_a_target_at_a_time(root):
    """The weights as a fit passes them (`MaskedScale`: each target's `sqrt(w)` where
    its mask keeps the pixel, made when indexed) give the sums of the whole array."""
    from lumo.fitting.residuals import MaskedScale

    name, sets, keys, values = CASES["phong"]
    scenes = _scenes(root, name, sets, **values)
    renderer = Renderer([s() for s in scenes], keys, spp=2, seed=3)
    x0 = renderer.values.current()
    targets = renderer.render(x0 * 1.1).astype(np.float64)
    mask = _weights(targets) > 0
    weights = np.array([0.5, 2.0])
    whole = renderer.residual_sums(targets, weights[:, None, None, None] * mask).sums(x0)
    made = renderer.residual_sums(targets, MaskedScale(weights, mask)).sums(x0)
    # To float64 rounding: the same sums' passes differ by 1e-16 of |r|^2 from one
    # recording to another.
    for a, b in zip(made, whole, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=0)
    assert whole[0] > 0


def test_an_inline_bsdfs_texture_that_bends_rays_traces_the_tree_anew(root, tmp_path):
    """A BSDF inline in its shape names its keys by the shape (`sphere.bsdf.eta.value`,
    the glass's `eta` a texture): the property is the key's part after the shape's
    `bsdf`, so `eta` bends the rays and the tree is traced anew at every render, giving
    the images and Jacobians of rendering in full."""
    text = (root / "scenes" / "hall_sphere.xml").read_text()
    eta = '<float name="eta" value="$eta"/>'
    glass = text[text.index('    <bsdf type="lumo_hall" id="glass">'):
                 text.index('    <bsdf type="diffuse" id="backdrop">')]
    inline = glass.replace(' id="glass"', "").replace(
        eta, '<texture type="uniform" name="eta"><float name="value" value="$eta"/></texture>')
    assert eta in glass and '        <ref id="glass"/>\n' in text
    path = tmp_path / "scenes" / "inline_glass.xml"
    path.parent.mkdir()
    (tmp_path / "scenes" / "textures").symlink_to(root / "scenes" / "textures")
    path.write_text(text.replace(glass, "").replace('        <ref id="glass"/>\n', inline))
    keys = ["sphere.bsdf.eta.value", "sphere.bsdf.ks_mirror"]
    general, special = _pair([lambda: lumo.load_scene(path, {"resolution": 12,
                                                             "max_depth": 4})], keys, spp=2)
    assert special.traceable == [True] and special.traces.trees == [False]
    x0 = general.values.current()
    for x in (x0, x0 * np.array([1.1, 1.0])):
        (ig, jg), (i, j) = general.render_with_jacobian(x), special.render_with_jacobian(x)
        assert _close(ig, i) and _close(jg, j)
        assert np.abs(jg[..., 0]).max() > 0


def test_films_hold_no_image_after_a_render(root):
    """A scene's film lets its storage go once it has developed (`film.let_go`): a
    scene per target holds no image, nor a Jacobian's channels, between renders."""
    name, sets, keys, values = CASES["phong"]
    # The pebble on its floor: two materials, so that its Jacobian pass is frozen.
    pebble = _scenes(root, "phong_shadow", [{}], resolution=16)
    for scenes, specialise in ((_scenes(root, name, sets, **values), True),
                               (_scenes(root, name, sets, **values), False), (pebble, True)):
        renderer = Renderer([s() for s in scenes], keys, spp=2, specialise=specialise)
        x = renderer.values.current()
        images, _ = renderer.render_with_jacobian(x)
        renderer.render_all()
        assert images.max() > 0 and bool(renderer.jacobians.frozen) == (scenes is pebble)
        for scene in renderer.scenes:
            assert not np.asarray(scene.sensors()[0].film().bitmap()).any()


def test_residual_sums_of_targets_that_shade_differently(root):
    """Targets whose BSDFs differ in a parameter not fitted (ks) get a pass each, with
    the same sums as the images and Jacobians."""
    scenes = _scenes(root, "phong_sphere", [{"ks": 0.3}, {"ks": 0.5, "light_x": -3}],
                     resolution=16)
    renderer = Renderer([s() for s in scenes], ["mat.n", "mat.kd"], spp=2)
    reference = Renderer([s() for s in scenes], ["mat.n", "mat.kd"], spp=2, freeze=False)
    x = renderer.values.current()
    targets = reference.render(x * 1.1).astype(np.float64)
    scale = _weights(targets, seed=1)
    sums = renderer.residual_sums(targets, scale)
    assert sums.groups == [[0], [1]]
    got, expected = sums.sums(x * 0.95), _host_sums(reference, x * 0.95, targets, scale)
    for a, b in zip(got, expected, strict=True):
        assert _close(np.asarray(b), np.asarray(a), rtol=1e-5)


def test_residual_sums_read_the_parameters_not_fitted(phong_scene_path):
    """The sums' frozen pass reads a BSDF parameter that is not fitted at each call: kd
    changed after the recording reaches the replayed kernels."""
    def scene(kd):
        return _with_kd(phong_scene_path, kd)

    keys = ["mat.ks", "mat.n"]
    renderer = Renderer([scene(0.3)], keys, spp=1)
    x = renderer.values.current()
    targets = renderer.render(x * 1.2).astype(np.float64)
    scale = np.ones_like(targets)
    sums = renderer.residual_sums(targets, scale)
    for k in range(3):
        sums.sums(x * (1 + 0.1 * k))
    params = mi.traverse(renderer.scenes[0])
    params["mat.kd"] = mi.Color3f(dr.opaque(mi.Float, 0.6), 0.2, 0.1)
    params.update()
    reference = Renderer([scene(0.6)], keys, spp=1, freeze=False)
    got, expected = sums.sums(x * 0.9), _host_sums(reference, x * 0.9, targets, scale)
    for a, b in zip(got, expected, strict=True):
        assert _close(np.asarray(b), np.asarray(a), rtol=1e-5)


def test_residual_sums_only_where_the_pixels_are_their_samples_means(root, tmp_path):
    """No sums in Dr.Jit where a pixel is not the mean of its own samples (a Gaussian
    reconstruction filter)."""
    source = (root / "scenes" / "phong_sphere.xml").read_text()
    assert '<rfilter type="box"/>' in source
    gaussian = tmp_path / "gaussian.xml"
    gaussian.write_text(source.replace('<rfilter type="box"/>', '<rfilter type="gaussian"/>'))
    renderer = Renderer([lumo.load_scene(gaussian, {"resolution": 8})], ["mat.ks"], spp=1)
    assert all(renderer.traceable)
    images = renderer.render(renderer.values.current()).astype(np.float64)
    assert renderer.residual_sums(images, np.ones_like(images)) is None


def test_a_tree_traced_anew_replays_frozen_at_every_eta(root):
    """Where `eta` bends the refracted rays, the frozen passes lay each level of the tree
    out in buffers of fixed capacities, so that they replay at any `eta`: the same
    images, Jacobians and sums as the tree compacted and traced in Python, at values of
    `eta` whose levels hold other numbers of rays (the pebble's: the sphere's hold the
    same at every `eta`); capacities too small for a level are found, grown and the
    pass run again."""
    scene = _scenes(root, "hall_mesh", [{}], resolution=16, max_depth=4)[0]
    keys = ["glass.eta", "glass.ks_mirror"]
    traced = Renderer([scene()], keys, spp=2, freeze=False)
    frozen = Renderer([scene()], keys, spp=2)
    x0 = frozen.values.current()
    widths = set()
    for k, eta in enumerate((1.3, 1.6, 1.45, 2.2)):
        if k == 2:  # room for a quarter of the rays of each level: too little
            frozen.traces._capacities[0] = tuple(c // 4 for c in frozen.traces.capacities(0))
        x = np.array([eta, x0[1]])
        it, jt = traced.render_with_jacobian(x)
        if_, jf = frozen.render_with_jacobian(x)
        assert _close(it, if_) and _close(jt, jf)
        assert np.abs(jf[..., 0]).max() > 0
        widths.add(frozen.scenes[0].integrator().tree_widths(frozen.scenes[0],
                                                             frozen.traces.of(0)))
        _check_sums(frozen, x, it, jt)
    assert len(widths) == 4  # each eta its own level sizes
    # Passes for the first capacities, the quarter and those grown from it; at new
    # values of eta they replay.
    assert len(frozen.jacobians.frozen) == 3
    recordings = [f.n_recordings for f in frozen.jacobians.frozen.values()]
    for eta in (1.35, 1.9):
        frozen.render_with_jacobian(np.array([eta, x0[1]]))
    assert [f.n_recordings for f in frozen.jacobians.frozen.values()] == recordings


def test_residual_sums_of_targets_whose_scaled_light_is_another_in_the_list(root, tmp_path):
    """A fitted light's intensity in targets whose emitters come in another order (one
    target has a fill light first): each light scaled by its own value, the sums those
    of the images and Jacobians."""
    source = (root / "scenes" / "phong_sphere.xml").read_text()
    fill = ('    <emitter type="point" id="afill">\n'
            '        <point name="position" x="-3" y="1" z="3"/>\n'
            '        <rgb name="intensity" value="10"/>\n    </emitter>\n')
    first = tmp_path / "fill_first.xml"
    first.write_text(source.replace('    <emitter type="point" id="light">',
                                    fill + '    <emitter type="point" id="light">', 1))
    assert first.read_text() != source
    keys = ["light.intensity.value", "mat.ks"]

    def scenes():
        return [lumo.load_scene(first, {"resolution": 16}),
                lumo.load_scene(root / "scenes" / "phong_sphere.xml", {"resolution": 16})]

    renderer = Renderer(scenes(), keys, spp=2)
    reference = Renderer(scenes(), keys, spp=2, freeze=False)
    x = renderer.values.current() * 1.1
    images, jacobian = reference.render_with_jacobian(x)
    _check_sums(renderer, x, images, jacobian)


def test_residual_sums_join_targets_with_different_lights(root, tmp_path):
    """Targets lit by different numbers of lights still share one pass (the fewer
    lights padded with unlit ones), with the sums of the images and Jacobians."""
    source = (root / "scenes" / "phong_sphere.xml").read_text()
    extra = ('    <emitter type="point" id="second">\n'
             '        <point name="position" x="-3" y="1" z="3"/>\n'
             '        <rgb name="intensity" value="10"/>\n    </emitter>\n</scene>')
    two = tmp_path / "two_lights.xml"
    two.write_text(source.replace("</scene>", extra))
    keys = ["mat.ks", "mat.n"]

    def scenes():
        return [lumo.load_scene(root / "scenes" / "phong_sphere.xml", {"resolution": 16}),
                lumo.load_scene(two, {"resolution": 16})]

    renderer = Renderer(scenes(), keys, spp=2)
    reference = Renderer(scenes(), keys, spp=2, freeze=False)
    assert [len(renderer.traces.of(i).lights) for i in range(2)] == [1, 2]
    x = renderer.values.current()
    targets = reference.render(x * 1.1).astype(np.float64)
    scale = _weights(targets, seed=2)
    sums = renderer.residual_sums(targets, scale)
    assert sums.groups == [[0, 1]]
    got, expected = sums.sums(x * 0.9), _host_sums(reference, x * 0.9, targets, scale)
    for a, b in zip(got, expected, strict=True):
        assert _close(np.asarray(b), np.asarray(a), rtol=1e-5)


def test_residual_sums_do_not_depend_on_the_thread_count(root):
    """The same bits with one Dr.Jit thread as with several: a batch's workers run with
    fewer threads than a serial fit, and must land where it does."""
    name, sets, keys, values = CASES["cook-torrance"]
    renderer = Renderer([s() for s in _scenes(root, name, sets, **values)], keys, spp=2)
    x = renderer.values.current()
    targets = renderer.render(x * 1.1).astype(np.float64)
    sums = renderer.residual_sums(targets, _weights(targets))
    threads = dr.thread_count()
    try:
        results = []
        for count in (1, 3):
            dr.set_thread_count(count)
            results.append(sums.sums(x * 0.9))
    finally:
        dr.set_thread_count(threads)
    for a, b in zip(*results, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_residual_sums_where_shading_calls_bsdfs_through_pointers(root, tmp_path):
    """Two BSDFs at the first hits (the sphere's and a backdrop's): the sums' pass calls
    them through pointers, with the scene as its input, and gives the sums of the images
    and Jacobians; a pass each, since such targets are not joined."""
    path = _with_backdrop(root, tmp_path)
    keys = ["mat.ks", "mat.n", "mat.kd"]

    def scenes():
        return [lumo.load_scene(path, {"resolution": 16, "light_x": lx}) for lx in (2, -3)]

    renderer = Renderer(scenes(), keys, spp=2)
    reference = Renderer(scenes(), keys, spp=2, freeze=False)
    x = renderer.values.current()
    targets = reference.render(x * 1.1).astype(np.float64)
    scale = _weights(targets, seed=3)
    sums = renderer.residual_sums(targets, scale)
    assert sums.groups == [[0], [1]]
    xs = [x * (1 - 0.05 * k) for k in range(3)]
    got = [sums.sums(xk) for xk in xs]  # one call after another, as in a fit
    # The scene is the pass's input: left holding the recording's leaves, the next
    # call would record again. (The reference's work between two calls records them
    # again too, so it comes after.)
    assert [f.n_recordings for f in sums.passes] == [1, 1]
    for xk, sums_k in zip(xs, got, strict=True):
        expected = _host_sums(reference, xk, targets, scale)
        for a, b in zip(sums_k, expected, strict=True):
            assert _close(np.asarray(b), np.asarray(a), rtol=1e-5)


def test_a_second_fits_sums_compile_nothing(root):
    """Each fit records its own pass; a second one of the same scene finds all its
    kernels compiled (arrays from NumPy are copied to aligned memory, whose alignment
    would otherwise change the kernels by chance)."""
    name, sets, keys, values = CASES["cook-torrance"]

    def first_call():
        renderer = Renderer([s() for s in _scenes(root, name, sets, **values)], keys, spp=2)
        x = renderer.values.current()
        targets = renderer.render(x * 1.1).astype(np.float64)
        sums = renderer.residual_sums(targets, _weights(targets))
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        try:
            sums.sums(x)
            history = dr.kernel_history()
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        return [k for k in history if k["type"] == dr.KernelType.JIT]

    first_call()
    for _ in range(3):
        kernels = first_call()
        assert kernels and all(k["cache_hit"] for k in kernels)


def _blas_threads():
    from threadpoolctl import threadpool_info

    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_a_fit_holds_blas_to_one_thread(root):
    """`lumo.fit` runs the BLAS libraries on one thread (an idle OpenBLAS worker spins
    and takes a core from Dr.Jit's kernels), and gives them their threads back after."""
    lumo.fit(root / "fits" / "phong_sphere.toml")  # loads every library a fit uses
    before = _blas_threads()
    during = []
    lumo.fit(root / "fits" / "phong_sphere.toml", on_step=lambda entry: during.append(
        _blas_threads()))
    assert before and during and all(counts == [1] * len(before) for counts in during)
    assert _blas_threads() == before


def test_a_jacobian_pass_that_cannot_be_recorded_runs_as_it_is():
    """Two BSDFs at the first hits (a Jacobian pass through pointers, frozen), one of
    them Mitsuba's `roughplastic` with `alpha` fitted, which it reads on the host when
    it changes: the pass cannot be recorded, and runs unfrozen, with the Jacobian of a
    renderer that never freezes (it stopped the fit's analysis before)."""
    def scene():
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "lumo_whitted"},
            "sensor": {"type": "perspective", "fov": 45, "to_world": mi.ScalarTransform4f()
                       .look_at(origin=[0, 2, 5], target=[0, 0.5, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                "rfilter": {"type": "box"}}},
            "paint": {"type": "roughplastic", "id": "paint", "alpha": 0.2},
            "box": {"type": "cube", "bsdf": {"type": "ref", "id": "paint"},
                    "to_world": mi.ScalarTransform4f().translate([0, 0.5, 0]).scale(0.5)},
            "floor": {"type": "rectangle", "bsdf": {"type": "diffuse"},
                      "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(4)},
            "lamp": {"type": "point", "position": [1, 3, 2], "intensity": 30.0}})

    frozen = Renderer([scene()], ["paint.alpha", "lamp.position"], spp=2)
    traced = Renderer([scene()], ["paint.alpha", "lamp.position"], spp=2, freeze=False)
    assert not isinstance(frozen.traces.of(0).shader, mi.BSDF)  # through pointers
    x = frozen.values.current()
    for y in (x, x * 1.05):
        image, jacobian = frozen.render_with_jacobian(y)
        expected_image, expected_jacobian = traced.render_with_jacobian(y)
        assert _close(image, expected_image) and _close(jacobian, expected_jacobian)
    assert frozen.jacobians._unfrozen == {0}
