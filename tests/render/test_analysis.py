"""`lumo inspect`: what a scene needs; and `lumo render`/`inspect` import no JAX."""

import subprocess
import sys

import mitsuba as mi
import pytest

import lumo
from lumo.render.analysis import analyse


def test_lobes_fitted_parameters_and_coverage(phong_scene_path):
    scene = lumo.load_scene(phong_scene_path, {"resolution": 32, "ks": 0.0})
    a = analyse(scene, ["mat.kd"])
    (m,) = a.materials
    assert (m.id, m.plugin, m.lobes, m.unused_lobes, m.fitted) == (
        "mat", "PhongBSDF", ("diffuse",), ("specular",), ("kd",))
    # The sphere of radius 1 in an orthographic view 2.4 wide: pi / 2.4^2 of the film.
    assert abs(m.coverage - 3.14159 / 2.4**2) < 0.02
    assert not a.recursion and not a.shadows
    assert analyse(lumo.load_scene(phong_scene_path, {"resolution": 32}), []).materials[0].lobes \
        == ("diffuse", "specular")


def test_inspect_and_render_import_no_jax(tmp_path, phong_scene_path, root):
    code = (
        "import sys, time\n"
        "t = time.perf_counter()\n"
        "import lumo.cli\n"
        "print(f'import lumo: {time.perf_counter() - t:.3f} s', file=sys.stderr)\n"
        f"assert lumo.cli.main(['inspect', r'{phong_scene_path}', "
        f"r'{root / 'fits' / 'phong_sphere.toml'}']) == 0\n"
        f"assert lumo.cli.main(['render', r'{phong_scene_path}', '-o', r'{tmp_path / 'a.exr'}',"
        " '--set', 'resolution=8']) == 0\n"
        "assert 'jax' not in sys.modules, 'jax was imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "fitted: ks, n" in proc.stdout
    assert "import lumo:" in proc.stderr


def test_depth_and_whether_a_fit_traces_once(root, phong_scene_path):
    phong = lumo.load_scene(phong_scene_path, {"resolution": 8})
    a = analyse(phong, ["mat.ks", "mat.n"])
    assert a.depth == 1 and a.trace_once is None
    assert "trace once, shade each step: yes" in a.lines()
    moved = analyse(phong, ["light.position", "light.intensity.value"])
    assert moved.trace_once is None
    assert ("emitters: light (PointLight; fitted: position (lit anew at each step), "
            "intensity.value (scales its light))") in moved.lines()
    assert analyse(phong, ["light.intensity.value", "mat.ks"]).trace_once is None
    glass = lumo.load_scene(root / "scenes" / "hall_sphere.xml", {"resolution": 8})
    g = analyse(glass, ["glass.eta"])
    assert g.recursion and g.depth == glass.integrator().max_depth - 1
    assert g.trace_once is None
    assert ("trace once, shade each step: the first hits and their shadow rays; mirror and "
            "refracted rays anew") in g.lines()


def test_whether_a_fits_sums_stay_in_drjit_and_how_shading_calls(root, phong_scene_path,
                                                                 tmp_path):
    phong = analyse(lumo.load_scene(phong_scene_path, {"resolution": 8}), ["mat.ks"])
    assert phong.sums is None
    assert "shading: calls mat directly (the only material seen)" in phong.lines()
    glass = analyse(lumo.load_scene(root / "scenes" / "hall_sphere.xml", {"resolution": 8}),
                    ["glass.eta"])
    assert glass.sums is None  # the tree traced anew in a frozen pass
    assert ("trace once, shade each step: the first hits and their shadow rays; mirror "
            "and refracted rays anew" in glass.lines())
    highlight = analyse(lumo.load_scene(root / "scenes" / "hall_sphere.xml",
                                        {"resolution": 8}), ["glass.kt", "glass.nt"])
    assert highlight.sums is None and highlight.tree and not glass.tree
    assert ("shading: calls the BSDFs through per-sample pointers (2 materials seen)"
            in glass.lines())
    gaussian = tmp_path / "gaussian.xml"
    gaussian.write_text(phong_scene_path.read_text().replace('<rfilter type="box"/>',
                                                             '<rfilter type="gaussian"/>'))
    a = analyse(lumo.load_scene(gaussian, {"resolution": 8}), ["mat.ks"])
    assert "not a box" in a.sums
    assert f"a fit's step: images and Jacobians to the host ({a.sums})" in a.lines()


def test_a_fit_logs_its_analysis(root):
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    result = lumo.fit(spec.replace(solver=spec.solver.__class__(method="lm", max_steps=2)))
    assert "trace once, shade each step: yes" in result.analysis
    assert result.to_json()["analysis"] == list(result.analysis)


def test_inspect_checks_a_fit_files_keys_as_fit_does(tmp_path, root):
    text = (root / "fits" / "phong_sphere.toml").read_text()
    text = text.replace('file = "../scenes/phong_sphere.xml"',
                        f'file = "{root / "scenes" / "phong_sphere.xml"}"')
    (tmp_path / "fit.toml").write_text(text.replace('key = "mat.n"', 'key = "mat.nn"'))
    proc = subprocess.run([sys.executable, "-m", "lumo.cli", "inspect",
                           str(root / "scenes" / "phong_sphere.xml"), "fit.toml"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "fit.toml, field 'parameters.n.key': the scene has no parameter 'mat.nn' " \
        "(did you mean 'mat.n'?)" in proc.stderr


def test_a_renderer_takes_scene_paths(phong_scene_path):
    renderer = lumo.Renderer(str(phong_scene_path), ["mat.ks"], spp=1)
    assert renderer.size == 1 and len(renderer.scenes) == 1
    with pytest.raises(TypeError, match="Renderer takes mi.Scene objects or scene file paths, "
                                        "got int"):
        lumo.Renderer([3], ["mat.ks"])


def test_mitsubas_builtin_bsdfs_have_their_lobes_and_texture_keys_trace_once(tmp_path):
    scene = tmp_path / "builtin.xml"
    scene.write_text(
        '<scene version="3.0.0"><integrator type="lumo_whitted"/>'
        '<sensor type="orthographic"><film type="hdrfilm"><integer name="width" value="16"/>'
        '<integer name="height" value="16"/></film></sensor>'
        '<bsdf type="roughplastic" id="mat"><rgb name="diffuse_reflectance" value="0.2"/>'
        '</bsdf><shape type="sphere"><ref id="mat"/></shape>'
        '<bsdf type="roughconductor" id="metal"/>'
        '<shape type="rectangle"><transform name="to_world"><translate z="-2"/>'
        '<scale value="3"/></transform><ref id="metal"/></shape>'
        '<emitter type="point"><point name="position" x="0" y="0" z="5"/></emitter></scene>')
    analysis = analyse(lumo.load_scene(scene), ["mat.diffuse_reflectance.value",
                                                "metal.alpha.value"])
    materials = {m.id: m for m in analysis.materials}
    assert materials["mat"].plugin == "RoughPlastic"
    assert materials["mat"].lobes == ("diffuse", "specular")
    assert materials["mat"].fitted == ("diffuse_reflectance",)
    assert materials["metal"].lobes == ("specular",) and materials["metal"].fitted == ("alpha",)
    assert analysis.trace_once is None  # a texture's value is its BSDF's parameter


@pytest.mark.parametrize("bsdf_id", ["", ' id="plastic"'])
def test_a_bsdf_inline_in_its_shape_is_named_and_its_fitted_keys_found(tmp_path, bsdf_id):
    """Mitsuba names the keys of a BSDF inline in its shape after the shape
    (`ball.bsdf.alpha`), with an id of its own or not: the material is the BSDF's id or
    the shape's, and lists what is fitted, its lobes read from the same keys."""
    scene = tmp_path / "inline.xml"
    scene.write_text(
        '<scene version="3.0.0"><integrator type="lumo_whitted"/>'
        '<sensor type="orthographic"><film type="hdrfilm"><integer name="width" value="16"/>'
        '<integer name="height" value="16"/></film></sensor>'
        f'<shape type="sphere" id="ball"><bsdf type="roughplastic"{bsdf_id}>'
        '<rgb name="diffuse_reflectance" value="0.2"/></bsdf></shape>'
        '<emitter type="point"><point name="position" x="0" y="0" z="5"/></emitter></scene>')
    keys = ["ball.bsdf.diffuse_reflectance.value", "ball.bsdf.alpha"]
    loaded = lumo.load_scene(scene)
    assert all(key in mi.traverse(loaded) for key in keys)
    analysis = analyse(loaded, keys)
    (material,) = analysis.materials
    assert material.id == ("plastic" if bsdf_id else "ball")
    assert material.fitted == ("diffuse_reflectance", "alpha")
    assert material.lobes == ("diffuse", "specular")
    assert analysis.trace_once is None


def test_a_missing_key_never_suggests_an_id_mitsuba_made_up(root):
    """The Cornell box's camera and its cube carry no id: Mitsuba names them
    `object_<address>`, a name that changes with every run. A key the scene lacks is
    not told to use one (`did you mean 'object_94414237354112.vertex_positions'`), and
    the list of keys says how many it left out and why."""
    import mitsuba as mi

    from lumo.render.scene import check_key

    params = mi.traverse(lumo.load_scene(root / "scenes" / "cornell_box.xml"))
    assert any(k.startswith("object_") for k in params.keys())  # the case exists
    with pytest.raises(lumo.SceneError) as error:
        check_key(params, "cube.vertex_positions")
    message = str(error.value)
    assert "object_" not in message and "did you mean" not in message
    assert "white.reflectance.value" in message
    assert "under ids Mitsuba made up" in message
    with pytest.raises(lumo.SceneError, match=r"did you mean 'white\.reflectance\.value'"):
        check_key(params, "white.reflectance.valeu")


def test_mitsubas_path_tracers_are_said_to_render_every_bounce_and_every_pixel(root):
    # `prb` renders the full path, and every pixel takes part in the fit: not lumo's
    # "ray depth 1" of direct light, nor the share a fitted material covers first.
    box = lumo.load_scene(root / "scenes" / "cornell_box.xml", {"resolution": 16})
    lines = analyse(box, ["red.reflectance.value"]).lines()
    assert ("paths: the integrator's own, every bounce (interreflections included) to a "
            "depth of up to 7 (the integrator's max_depth, 8)") in lines
    assert any(line.startswith("pixels taking part: all") for line in lines), lines
    assert not any("ray depth 1" in line or line.startswith("pixels covered") for line in lines)


def test_inspect_lists_the_scenes_dollar_parameters(root):
    # What `[scene.set]`, a target's `set` and `--set` may give, with the values in use.
    proc = subprocess.run([sys.executable, "-m", "lumo.cli", "inspect",
                           str(root / "scenes" / "cornell_box.xml"), "--set", "spp=4",
                           "--set", "resolution=8"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    line = next(x for x in proc.stdout.splitlines() if x.startswith("$ parameters"))
    assert "integrator = prb" in line and "spp = 4 (set)" in line, line
    assert "large_box = white" in line and "alpha = 0.2" in line, line
