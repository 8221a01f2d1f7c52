"""Bad input gets a typed error naming the file, the field and the value; the readers
of user files (TOML fit files, EXR images) raise nothing else, whatever the bytes."""

import dataclasses
import pathlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lumo
from lumo.fitting.problem import Problem
from lumo.fitting.spec import load_spec
from lumo.io import read_exr, write_exr

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(data=st.binary(max_size=400))
def test_fit_file_reader_raises_only_spec_errors(tmp_path, data):
    path = tmp_path / "fuzz.toml"
    path.write_bytes(data)
    try:
        load_spec(path)
    except lumo.SpecError as exc:
        assert "fuzz.toml" in str(exc)


TOML_PIECES = st.sampled_from([
    "[scene]\n", 'file = "s.xml"\n', "[[targets]]\n", "synthetic = true\n", 'image = "t.exr"\n',
    "[parameters.n]\n", 'key = "mat.n"\n', "init = 10\n", "init = -1\n", "bounds = [1, 100]\n",
    "bounds = [100, 1]\n", 'bounds = ["a", 2]\n', "truth = 5\n", "[solver]\n", 'method = "lm"\n',
    "max_steps = 0\n", "[render]\n", "spp = 4\n", "resolution = [8, 8]\n", "weight = 0\n",
    'transform = "log"\n', "noise = -1\n",
])


@FUZZ
@given(pieces=st.lists(TOML_PIECES, max_size=14))
def test_structured_fit_files_raise_only_spec_errors(tmp_path, pieces):
    path = tmp_path / "fit.toml"
    path.write_text("".join(pieces))
    try:
        spec = load_spec(path)
    except lumo.SpecError as exc:
        assert "fit.toml" in str(exc)
    else:
        assert spec.parameters and spec.targets


@FUZZ
@given(data=st.binary(max_size=600))
def test_exr_reader_raises_only_image_errors(tmp_path, data):
    path = tmp_path / "fuzz.exr"
    path.write_bytes(data)
    with pytest.raises(lumo.ImageError, match="fuzz.exr"):
        read_exr(path)


@FUZZ
@given(data=st.binary(min_size=1, max_size=64), offset=st.integers(0, 400))
def test_corrupted_exr_files_raise_only_image_errors(tmp_path, data, offset):
    path = tmp_path / "c.exr"
    write_exr(path, np.ones((6, 5, 3), dtype=np.float32))
    raw = bytearray(path.read_bytes())
    raw[offset:offset + len(data)] = data
    path.write_bytes(bytes(raw))
    try:
        image = read_exr(path, shape=(6, 5, 3))
    except lumo.ImageError as exc:
        assert "c.exr" in str(exc)
    else:
        assert image.shape == (6, 5, 3) and np.isfinite(image).all()


def test_plugin_properties_are_checked(tmp_path):
    xml = pathlib.Path(tmp_path / "s.xml")
    xml.write_text('<scene version="3.0.0"><bsdf type="lumo_phong"><float name="n" value="-2"/>'
                   "</bsdf></scene>")
    with pytest.raises(lumo.SceneError, match=r"s\.xml.*'n' must be >= 0, got -2"):
        lumo.load_scene(xml)
    xml.write_text('<scene version="3.0.0"><bsdf type="lumo_phong"><string name="lobe" '
                   'value="halfway"/></bsdf></scene>')
    with pytest.raises(lumo.SceneError, match=r"'lobe' must be one of \('half', 'mirror'\)"):
        lumo.load_scene(xml)


def test_a_target_that_does_not_match_the_sensor(tmp_path, root):
    write_exr(tmp_path / "t.exr", np.zeros((10, 12, 3)))
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(targets=(lumo.TargetSpec(image=tmp_path / "t.exr"),),
                        scene_set={"resolution": 16})
    with pytest.raises(lumo.ImageError, match=r"t\.exr, field 'targets\[0\]\.image'.*12x10"):
        lumo.fit(spec)


def test_a_mask_keeps_the_pixels_where_any_channel_is_above_0(tmp_path, root):
    """An EXR mask reads as a PNG one does (any channel above 0); one that keeps no
    pixel is bad input, named."""
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(scene_set={"resolution": 16})
    green = np.zeros((16, 16, 3), dtype=np.float32)
    green[:, :8, 1] = 1.0  # the left half, in the green channel alone
    write_exr(tmp_path / "green.exr", green)
    masked = spec.replace(targets=tuple(dataclasses.replace(t, mask=tmp_path / "green.exr")
                                        for t in spec.targets))
    problem = Problem(masked)
    assert problem.masks[:, :, :8].any() and not problem.masks[:, :, 8:].any()
    write_exr(tmp_path / "none.exr", np.zeros((16, 16, 3), dtype=np.float32))
    empty = spec.replace(targets=tuple(dataclasses.replace(t, mask=tmp_path / "none.exr")
                                       for t in spec.targets))
    with pytest.raises(lumo.SpecError, match=r"none\.exr, field 'targets\[0\]\.mask': mask "
                                             r"keeps no pixel"):
        lumo.fit(empty)


def test_fit_overrides_are_checked_as_a_fit_files_values_are(root):
    path = root / "fits" / "phong_sphere.toml"
    with pytest.raises(lumo.SpecError, match=r"field 'solver\.max_steps': must be >= 1, got 0"):
        lumo.fit(path, max_steps=0)
    with pytest.raises(lumo.SpecError, match=r"unknown method 'lmm' \(did you mean 'lm'\?\)"):
        lumo.fit(path, method="lmm")


@pytest.mark.parametrize("field", ["spp", "target_spp"])
def test_more_samples_than_mitsuba_renders_at_once_are_refused(tmp_path, root, field):
    """Mitsuba draws at most 2^32 samples per render (spp x pixels): a fit file's
    `[render] spp` (or `target_spp`) past it, and a `FitSpec`'s through `lumo.fit`, are
    one typed error naming the field and the limit, before anything renders."""
    text = (root / "fits" / "phong_sphere.toml").read_text().replace(
        'file = "../scenes/phong_sphere.xml"', f'file = "{root / "scenes" / "phong_sphere.xml"}"')
    path = tmp_path / "many.toml"
    path.write_text(text.replace("spp = 4", f"{field} = 100000000"))
    message = (rf"many\.toml, field 'render\.{field}': 100000000 samples per pixel over "
               r"64x64 pixels exceed Mitsuba's 2\^32 samples per render; at most 1048576")
    with pytest.raises(lumo.SpecError, match=message):
        lumo.fit(path)
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(render=dataclasses.replace(spec.render, **{field: 100000000}))
    with pytest.raises(lumo.SpecError, match=rf"field 'render\.{field}'.*2\^32"):
        lumo.fit(spec)
