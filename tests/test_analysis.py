"""`lumo inspect`: what a scene needs; and `lumo render`/`inspect` import no JAX."""

import subprocess
import sys

import lumo
from lumo.analysis import analyse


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
