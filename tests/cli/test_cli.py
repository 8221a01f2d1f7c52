"""(f) The CLI as a user runs it: the default fit, `lumo render`, and bad input."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from lumo.io import read_exr

LUMO = [sys.executable, "-m", "lumo.cli"]


def run(args, cwd, **kwargs):
    return subprocess.run(LUMO + args, cwd=cwd, capture_output=True, text=True, timeout=600,
                          **kwargs)


@pytest.mark.slow
def test_default_fit_recovers_the_truth(tmp_path):
    proc = run(["fit", "--quiet", "-o", "out"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "successful" in proc.stdout
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    for key in ("status", "steps", "renders", "seconds", "parameters"):
        assert key in result
    for name in ("ks", "n"):
        p = result["parameters"][name]
        assert set(p) >= {"value", "init", "truth"}
        assert abs(p["value"] - p["truth"]) / p["truth"] < 1e-3
    assert (tmp_path / "out" / "render_0.exr").is_file()


def test_a_fit_stopped_short_shows_no_standard_errors_as_meaningful(tmp_path):
    proc = run(["fit", "--quiet", "--max-steps", "2", "-o", "out"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "max_steps_reached" in proc.stdout and "not meaningful" in proc.stdout
    assert "standard errors not meaningful: the fit ended max_steps_reached" in proc.stdout
    uncertainty = json.loads((tmp_path / "out" / "result.json").read_text())["uncertainty"]
    assert uncertainty["meaningful"] is False and "not at a minimum" in uncertainty["caveat"]


def test_labels_and_reasons_print_their_brackets(tmp_path, root):
    """What `lumo fit` prints is not read as rich's markup: a colour's channel keeps
    its `[r]` (a light with no red leaves kd's red unidentifiable)."""
    (tmp_path / "unlit.toml").write_text(
        f'[scene]\nfile = "{root / "scenes" / "phong_sphere.xml"}"\n'
        '[scene.set]\nresolution = 16\nintensity = "0, 25, 25"\n'
        "[[targets]]\nsynthetic = true\n"
        '[parameters.kd]\nkey = "mat.kd"\ninit = [0.3, 0.3, 0.3]\nbounds = [0.0, 1.0]\n'
        "truth = [0.2, 0.3, 0.6]\n")
    proc = run(["fit", "--quiet", "unlit.toml"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "unidentifiable: kd[r] unidentifiable: the targets do not depend on it" in proc.stdout
    assert "the targets carry no information about: kd[r]" in proc.stdout


def test_render_writes_an_exr_and_applies_sets(tmp_path, phong_scene_path):
    out = tmp_path / "a.exr"
    proc = run(["render", str(phong_scene_path), "-o", str(out), "--set", "resolution=20",
                "--set", "mat.ks=0.0"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    image = read_exr(out)
    assert image.shape == (20, 20, 3)
    proc = run(["render", str(phong_scene_path), "-o", str(tmp_path / "b.exr"), "--set",
                "resolution=20", "--set", "mat.ks=0.9"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert read_exr(tmp_path / "b.exr").max() > image.max()  # the highlight appears


@pytest.mark.parametrize(
    "args,message",
    [
        (["fit", "missing.toml"], "missing.toml: no such fit file"),
        (["render", "missing.xml", "-o", "x.exr"], "missing.xml: no such scene file"),
        (["fit", "--variant", "llvm_ad_rbg"], "did you mean 'llvm_ad_rgb'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    proc = run(args, cwd=tmp_path)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args,message", [
    (["fit", "--max-steps", "0"], "field '--max-steps': must be >= 1, got 0"),
    (["fit", "--max-steps", "-5"], "field '--max-steps': must be >= 1, got -5"),
    (["render", "{scene}", "-o", "x.exr", "--spp", "-3"], "field '--spp': must be >= 1, got -3"),
    (["render", "{scene}", "-o", "x.exr", "--spp", "0"], "field '--spp': must be >= 1, got 0"),
    (["render", "{scene}", "-o", "x.exr", "--spp", "100000000", "--set", "resolution=16"],
     "field '--spp': 100000000 samples per pixel over 16x16 pixels exceed Mitsuba's 2^32 "
     "samples per render; at most 16777216"),
    (["render", "{scene}", "-o", "x.exr", "--set", "mat.ks=-1"],
     "field '--set': mat.ks=-1: ks must be >= 0"),
    (["render", "{scene}", "-o", "x.exr", "--set", "mat.kd=[0.5,-0.1,0.2]"],
     "field '--set': mat.kd=[0.5, -0.1, 0.2]: kd must be >= 0"),
    (["render", "{cornell}", "-o", "x.exr", "--set", "white.reflectance.value=1.5"],
     "field '--set': white.reflectance.value=1.5: reflectance must be in [0, 1]"),
    (["render", "{cornell}", "-o", "x.exr", "--set", "conductor.alpha.value=0"],
     "field '--set': conductor.alpha.value=0: alpha must be > 0"),
    (["render", "{scene}", "-o", "out.png"],
     "field '--output': lumo render writes OpenEXR: name the file .exr, got 'out.png'"),
    (["render", "{scene}", "-o", "x.exr", "--set", "mat.ks=abc"],
     "field '--set': mat.ks='abc': expected a number, or numbers separated by commas"),
    (["render", "{scene}", "-o", "x.exr", "--set", "mat.kd=0.1,0.2"],
     "field '--set': mat.kd=0.1,0.2: its Color3f takes 1 or 3 number(s), not 2"),
    (["render", "{scene}", "-o", "x.exr", "--set", "mat.ks=1,2"],
     "field '--set': mat.ks=1,2: its Float takes 1 number(s), not 2"),
])
def test_numbers_and_formats_the_cli_cannot_use_are_refused(tmp_path, root, args, message):
    args = [a.format(scene=root / "scenes" / "phong_sphere.xml",
                     cornell=root / "scenes" / "cornell_box.xml") for a in args]
    proc = run(args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())  # nothing written


def test_bad_fit_file_names_the_field(tmp_path, root):
    text = (root / "fits" / "phong_sphere.toml").read_text()
    text = text.replace('file = "../scenes/phong_sphere.xml"',
                        f'file = "{root / "scenes" / "phong_sphere.xml"}"')
    (tmp_path / "bad.toml").write_text(text.replace("bounds = [1.0, 1000.0]",
                                                    "bounds = [1000.0, 1.0]"))
    proc = run(["fit", "bad.toml"], cwd=tmp_path)
    assert proc.returncode == 2
    assert "bad.toml, field 'parameters.n.bounds': lo must be < hi" in proc.stderr
    proc = run(["fit", "bad.toml", "--debug"], cwd=tmp_path)
    assert "Traceback" in proc.stderr


def test_a_key_the_scene_lacks_lists_the_keys(tmp_path, root):
    text = (root / "fits" / "phong_sphere.toml").read_text()
    text = text.replace('file = "../scenes/phong_sphere.xml"',
                        f'file = "{root / "scenes" / "phong_sphere.xml"}"')
    (tmp_path / "key.toml").write_text(text.replace('key = "mat.n"', 'key = "mat.nn"'))
    proc = run(["fit", "key.toml"], cwd=tmp_path)
    assert proc.returncode == 2
    assert "no parameter 'mat.nn' (did you mean 'mat.n'?)" in proc.stderr
    assert "mat.ks" in proc.stderr


def test_variant_from_the_environment(tmp_path, phong_scene_path):
    env = {**os.environ, "LUMO_VARIANT": "cuda_ad_rgbx"}
    proc = run(["render", str(phong_scene_path), "-o", "x.exr"], cwd=tmp_path, env=env)
    assert proc.returncode == 2
    assert "LUMO_VARIANT: unknown variant 'cuda_ad_rgbx'" in proc.stderr
    assert not pathlib.Path(tmp_path / "x.exr").exists()


def test_an_output_folder_over_the_targets_is_refused_before_the_fit(tmp_path, root):
    """A target named as a file the fit writes (`render_0.exr`) inside the `-o` folder:
    refused before the fit runs (nothing printed of the fit, nothing written), not
    after it, when its result would be lost."""
    from lumo.io import write_exr

    out = tmp_path / "out"
    out.mkdir()
    target = write_exr(out / "render_0.exr", np.full((16, 16, 3), 0.1, np.float32))
    before = target.read_bytes()
    (tmp_path / "over.toml").write_text(
        f'[scene]\nfile = "{root / "scenes" / "phong_sphere.xml"}"\n'
        '[scene.set]\nresolution = 16\n'
        '[[targets]]\nimage = "out/render_0.exr"\n'
        '[parameters.ks]\nkey = "mat.ks"\ninit = 0.2\nbounds = [0.0, 1.0]\n')
    proc = run(["fit", "--quiet", "over.toml", "-o", "out"], cwd=tmp_path)
    assert proc.returncode == 2
    assert "render_0.exr: the fit reads this file" in proc.stderr
    assert proc.stdout == ""  # the fit never started
    assert sorted(p.name for p in out.iterdir()) == ["render_0.exr"]
    assert target.read_bytes() == before


def test_a_set_the_scene_does_not_take_names_the_scenes_parameters(tmp_path, root):
    """`--set nosuch=3` (no dot: a `$name` of the scene's XML) that the scene does not
    use says so, with the `$` parameters it has (its `<default>` names) and the
    closest of them, on one line."""
    proc = run(["render", str(root / "scenes" / "phong_sphere.xml"), "-o", "x.exr",
                "--set", "nosuch=3", "--set", "resolutoin=8"], cwd=tmp_path)
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    assert ("the scene has no $ parameters 'nosuch', 'resolutoin' (did you mean "
            "'resolution'?); its $ parameters (<default> names) are: ks, n, kd, light_x, "
            "light_y, light_z, intensity, resolution, spp, lobe, normalization") in line
    assert not list(tmp_path.iterdir())
