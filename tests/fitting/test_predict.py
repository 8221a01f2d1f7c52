"""`lumo.predict` and `lumo predict`: a fit's result rendered for another fit file's
targets and scored with the fit's own masks and measure.

1. On its own targets a prediction is the fit's image error (`result.json`'s
   `image_error`), to the renders' rounding.
2. Held-out lights: a recovered fit predicts them to its own error; a wrong value
   predicts them worse, and per-target errors say which.
3. A texture map's result is predicted from its EXR beside `result.json`.
4. Bad input: a parameter the result lacks, a fit file without targets, a missing file.
5. The command: a table, `prediction.json`, a render and residual per target.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import lumo

HELD_OUT = ({"light_x": 0, "light_y": 3, "light_z": 3},
            {"light_x": 3, "light_y": -2, "light_z": 2},
            {"light_x": -1, "light_y": -1, "light_z": 4})


@pytest.fixture(scope="module")
def fitted(root, tmp_path_factory):
    """phong_sphere at 24x24, fitted and saved; and its held-out fit (other lights)."""
    directory = tmp_path_factory.mktemp("predict")
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(scene_set={"resolution": 24})
    result = lumo.fit(spec)
    result.save(directory / "fit")
    held = spec.replace(targets=tuple(lumo.TargetSpec(synthetic=True, set=light)
                                      for light in HELD_OUT))
    return spec, held, result, directory


def test_1_on_its_own_targets_a_prediction_is_the_fits_image_error(fitted):
    spec, _, result, directory = fitted
    saved = json.loads((directory / "fit" / "result.json").read_text())
    assert saved["image_error"]["rmse"] == result.image_error["rmse"]
    assert "sum" in saved["loss_definition"] and "w_t" in saved["loss_definition"]
    assert "relative" in saved["image_error"]["definition"]
    prediction = lumo.predict(directory / "fit" / "result.json", spec)
    assert prediction.error.rmse == pytest.approx(result.image_error["rmse"], rel=1e-5,
                                                  abs=1e-9)
    assert prediction.error.relative == pytest.approx(result.image_error["relative"],
                                                      rel=1e-5, abs=1e-9)
    # The fit's RMSE, from its loss and residuals as the report's curves take it.
    assert result.residual_count == result.image_error["residuals"]
    assert math.sqrt(2 * result.loss / result.residual_count) == pytest.approx(
        result.image_error["rmse"], rel=1e-5, abs=1e-6)
    assert prediction.fit_error == saved["image_error"]


def test_2_held_out_lights_recovered_and_wrong(fitted, tmp_path):
    _, held, result, directory = fitted
    assert result.status == "successful"
    right = lumo.predict(directory / "fit", held)
    assert len(right.error.per_target) == len(HELD_OUT)
    assert right.error.relative < 1e-3, right.error
    wrong = json.loads((directory / "fit" / "result.json").read_text())
    wrong["parameters"]["n"]["value"] *= 1.5
    (tmp_path / "wrong").mkdir()
    (tmp_path / "wrong" / "result.json").write_text(json.dumps(wrong))
    bad = lumo.predict(tmp_path / "wrong", held, output=tmp_path / "out")
    assert bad.error.relative > 30 * right.error.relative
    assert all(b > r for b, r in zip(bad.error.per_target, right.error.per_target, strict=True))
    saved = json.loads((tmp_path / "out" / "prediction.json").read_text())
    assert saved["heldout_error"]["rmse"] == bad.error.rmse
    assert saved["values"]["n"] == wrong["parameters"]["n"]["value"]
    for i in range(len(HELD_OUT)):
        assert lumo.read_exr(tmp_path / "out" / f"render_{i}.exr").shape == (24, 24, 3)
        assert (tmp_path / "out" / f"residual_{i}.exr").is_file()


def test_3_a_texture_maps_result_is_predicted_from_its_exr(root, tmp_path):
    from tests.fitting.test_texels import _maps, _spec

    truth = {name: lumo.write_exr(tmp_path / f"{name}_truth.exr", texels)
             for name, texels in _maps(12).items()}
    spec = _spec(root, truth)
    lumo.fit(spec).save(tmp_path / "fit")
    held = spec.replace(targets=(lumo.TargetSpec(synthetic=True,
                                                 set={"light_x": 0.5, "light_y": -0.5}),))
    prediction = lumo.predict(tmp_path / "fit", held)
    assert prediction.values["kd"] == tmp_path / "fit" / "kd.exr"
    assert prediction.error.relative < 1e-3, prediction.error
    flat = lumo.predict(tmp_path / "fit", held.replace(parameters=tuple(
        p for p in held.parameters if p.name != "kd") + (lumo.ParameterSpec(
            "kd", "mat.kd.data", 0.5, (0.0, 1.0)),)), scene_set={})
    assert flat.error.relative < 1e-3  # the result's kd, not the fit file's init


def test_4_bad_input_is_named(fitted, tmp_path):
    _, held, _, directory = fitted
    extra = held.replace(parameters=held.parameters + (
        lumo.ParameterSpec("kd", "mat.kd", 0.5, (0.0, 1.0)),))
    with pytest.raises(lumo.SpecError, match="parameters.kd.*no parameter 'kd'"):
        lumo.predict(directory / "fit", extra)
    with pytest.raises(lumo.SpecError, match="no targets"):
        lumo.predict(directory / "fit", held.replace(targets=()))
    with pytest.raises(lumo.SpecError, match="no such result file"):
        lumo.predict(tmp_path / "none", held)


def test_5_the_command(fitted, root, tmp_path):
    _, _, _, directory = fitted
    fit_file = tmp_path / "held.toml"
    text = (root / "fits" / "phong_sphere.toml").read_text()
    text = text.replace('file = "../scenes/phong_sphere.xml"',
                        f'file = "{root / "scenes" / "phong_sphere.xml"}"')
    text = text.replace("resolution = 64", "resolution = 24").replace(
        "light_x = 2, light_y = 2, light_z = 4", "light_x = 0, light_y = 3, light_z = 3")
    fit_file.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "lumo.cli", "predict",
                           str(directory / "fit" / "result.json"), str(fit_file),
                           "-o", str(tmp_path / "out"), "--set", "resolution=24"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "held out" in proc.stdout and "fit" in proc.stdout
    saved = json.loads((tmp_path / "out" / "prediction.json").read_text())
    assert saved["heldout_error"]["relative"] < 1e-3
    assert saved["settings"]["targets"] == 2
    proc = subprocess.run([sys.executable, "-m", "lumo.cli", "predict",
                           str(tmp_path / "nothing.json"), str(fit_file)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "no such result file" in proc.stderr
    assert np.isfinite(saved["heldout_error"]["rmse"])
