"""The wheel: built, installed into a clean virtual environment, used from outside the
repository, it registers the plugins with `import lumo` and holds every file of the
scenes (their meshes and textures too), so that they load from it.

The new environment takes lumo from the wheel alone; its dependencies (Mitsuba, Dr.Jit,
JAX: hundreds of MB) come from this test run's environment through a `.pth` line
rather than a second download, and that line adds no copy of lumo itself.
"""

import pathlib
import site
import subprocess
import sys
import venv

import pytest

XML = """<scene version="3.0.0">
    <integrator type="lumo_whitted"/>
    <sensor type="orthographic"><film type="hdrfilm"><integer name="width" value="8"/>
        <integer name="height" value="8"/></film></sensor>
    <bsdf type="lumo_phong" id="mat"><float name="ks" value="0.5"/></bsdf>
    <shape type="sphere"><ref id="mat"/><transform name="to_world">
        <translate z="3"/></transform></shape>
    <emitter type="point"><point name="position" x="0" y="0" z="0"/></emitter>
</scene>"""

# The scenes' files that the wheel must hold, beside them or under their folders.
SHIPPED = {".xml", ".ply", ".exr"}

CHECK = f"""
import importlib.resources, lumo, mitsuba as mi, numpy as np
SHIPPED = {SHIPPED!r}
scene = mi.load_string('''{XML}''')
image = np.asarray(mi.render(scene, spp=1))
print(lumo.__file__)
print(image.shape, float(image.max()) > 0)
print(pathlib.Path(lumo.fitting.spec.default_spec_path()).is_file())
scenes = pathlib.Path(str(importlib.resources.files("lumo.scenes")))
print(sorted(str(p.relative_to(scenes)) for p in scenes.rglob("*") if p.suffix in SHIPPED))
for name in ("cooktorrance_teapot.xml", "hall_mesh.xml"):  # their meshes ship too
    lumo.load_scene(scenes / name, {{"resolution": 8}})
print("meshes loaded")
"""


@pytest.mark.slow
def test_wheel_in_a_clean_venv_registers_the_plugins(tmp_path, root):
    dist = tmp_path / "dist"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(dist), str(root)],
        capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr
    (wheel,) = dist.glob("lumo-*.whl")

    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    code = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    purelib = subprocess.run([python, "-c", code], capture_output=True, text=True,
                             check=True).stdout.strip()
    # Every site-packages this interpreter sees (its own, and any a .pth file added).
    deps = list(dict.fromkeys(
        p for p in [*site.getsitepackages(), *sys.path]
        if p.endswith("site-packages") and pathlib.Path(p).is_dir()))
    (pathlib.Path(purelib) / "_lumo_test_deps.pth").write_text("\n".join(deps) + "\n")
    install = subprocess.run([python, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet",
                              str(wheel)], capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr

    outside = tmp_path / "elsewhere"
    outside.mkdir()
    proc = subprocess.run([python, "-c", "import pathlib\n" + CHECK], cwd=outside,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith(str(pathlib.Path(purelib)))  # lumo came from the wheel
    assert lines[1:3] == ["(8, 8, 3) True", "True"]
    scenes = root / "scenes"
    files = sorted(str(p.relative_to(scenes)) for p in scenes.rglob("*") if p.suffix in SHIPPED)
    assert lines[3:] == [repr(files), "meshes loaded"]
