"""Lights and exposure calibrated with the material: each target's own light position,
one intensity for all and the second target's exposure, recovered from noise-free
synthetic targets of a pebble that shadows a floor (`fits/phong_lights.toml`), through
the trace-once path; and the ambiguity named where every target's exposure is fitted
with the intensity."""

from __future__ import annotations

import json

import pytest

import lumo


@pytest.fixture(scope="module")
def spec(root):
    spec = lumo.load_spec(root / "fits" / "phong_lights.toml")
    intensity = lumo.ParameterSpec("intensity", "light.intensity.value", (15.0, 15.0, 15.0),
                                   (1.0, 100.0), (20.0, 20.0, 20.0))
    # The second photograph's exposure: the first one's fixes the intensity.
    exposure = lumo.ParameterSpec("exposure_b", "integrator.exposure", 1.0, (0.1, 10.0), 1.4,
                                  target=1)
    return spec.replace(scene_set={"resolution": 48},
                        parameters=spec.parameters + (intensity, exposure))


def test_light_positions_and_intensity_are_recovered_with_the_material(spec, tmp_path):
    result = lumo.fit(spec)
    assert "shadow rays: needed" in result.analysis
    assert "trace once, shade each step: yes" in result.analysis
    assert result.status == "successful", result.reason
    errors = result.relative_errors()
    assert set(errors) == {"ks", "n", "light_a", "light_b", "intensity", "exposure_b"}
    assert max(errors.values()) < 1e-4, errors
    saved = json.loads(result.save(tmp_path / "out").read_text())
    light = saved["parameters"]["light_b"]
    assert light["target"] == 1 and light["axes"] == "xyz" and light["key"] == "light.position"
    assert len(light["value"]) == 3 and light["truth"] == [-2.0, 0.5, 2.5]
    assert all(s is not None and s > 0 for s in light["standard_error"])
    assert "target" not in saved["parameters"]["ks"]
    assert saved["relative_errors"]["light_b"] == pytest.approx(errors["light_b"])
    assert saved["uncertainty"]["labels"][2:5] == ["light_a[x]", "light_a[y]", "light_a[z]"]


def test_every_exposure_with_the_intensity_is_named_ambiguous(spec):
    """With both targets' exposures fitted, the intensity trades against them: the fit
    says so, and what the targets determine (each exposure times the intensity)."""
    exposure = lumo.ParameterSpec("exposure_a", "integrator.exposure", 1.0, (0.1, 10.0), 1.0,
                                  target=0)
    result = lumo.fit(spec.replace(parameters=spec.parameters + (exposure,)))
    assert result.status == "unidentifiable"
    assert ("intensity, exposure_b and exposure_a unidentifiable apart: they trade, and the "
            "targets determine the products intensity x exposure_b, intensity x exposure_a"
            ) in result.reason
    values = result.values
    for name, truth in (("exposure_a", 1.0), ("exposure_b", 1.4)):
        product = values[name] * values["intensity"][0]
        assert product == pytest.approx(truth * 20.0, rel=1e-4)
    assert max(result.relative_errors()[n] for n in ("ks", "n", "light_a", "light_b")) < 1e-4


def test_a_targets_own_parameter_is_refused_where_it_cannot_apply(spec, root):
    with pytest.raises(lumo.SpecError, match=r"targets\[0\]\.parameters\.light_a.*"
                       r"no target's own parameters"):
        lumo.fit(spec, scheduler=object())  # refused before the cluster is asked anything
    texels = lumo.load_spec(root / "fits" / "phong_texture.toml")
    light = lumo.ParameterSpec("light", "light.position", (2.0, 2.0, 4.0), (-6.0, 6.0),
                               target=0)
    with pytest.raises(lumo.SpecError, match="a fit of texels takes no target's own"):
        lumo.fit(texels.replace(parameters=texels.parameters + (light,)))


def test_vector_relative_error_is_the_distance_over_the_length():
    from lumo.fitting.result import relative_error

    assert relative_error([1.0, 2.0, 2.0], [1.0, 2.0, 3.0], "xyz") == pytest.approx(1 / 14**0.5)
    assert relative_error([1.0, 2.0, 2.0], [1.0, 2.0, 3.0], "rgb") == pytest.approx(1 / 3)
