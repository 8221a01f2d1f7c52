"""A light's intensity fitted with the material, through the trace-once path.

Under a point light `I = E (kd (N.L) + ks (N.H)^n) / r^2`: with `ks` at 0 only the
product `E kd` shows, and the fit must say so instead of splitting it; with a known
highlight (`ks` given) the highlight's height fixes `E`, and both are recovered.
"""

from __future__ import annotations

import numpy as np
import pytest

import lumo


def _spec(root, ks: float):
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    parameters = (
        lumo.ParameterSpec(name="kd", key="mat.kd", init=(0.3, 0.4, 0.4),
                           bounds=(0.0, 1.0), truth=(0.2, 0.3, 0.6)),
        lumo.ParameterSpec(name="intensity", key="light.intensity.value",
                           init=(20.0, 20.0, 20.0), bounds=(1.0, 100.0),
                           truth=(25.0, 25.0, 25.0)),
    )
    return spec.replace(scene_set={"resolution": 32, "ks": ks}, parameters=parameters)


@pytest.mark.parametrize("ks", [0.0, 0.4])
def test_the_intensity_and_kd_are_told_apart_only_where_the_targets_can(root, ks):
    result = lumo.fit(_spec(root, ks))
    assert "trace once, shade each step: yes" in result.analysis
    if ks == 0:
        assert result.status == "unidentifiable"
        assert "kd and intensity unidentifiable apart" in result.reason
        assert "their product (kd x intensity)" in result.reason
        trades = result.to_json()["uncertainty"]["trades"]
        assert len(trades) == 3  # one per channel: kd[c] against intensity[c]
        assert all(t["determined"] == "product" for t in trades)
        for p in result.parameters.values():
            assert p["standard_error"] is None
        # The product itself is recovered.
        kd = np.array(result.parameters["kd"]["value"])
        light = np.array(result.parameters["intensity"]["value"])
        np.testing.assert_allclose(kd * light, np.array([0.2, 0.3, 0.6]) * 25.0, rtol=1e-4)
    else:
        assert result.status == "successful"
        assert max(result.relative_errors().values()) < 1e-4
        assert not result.to_json()["uncertainty"]["trades"]
