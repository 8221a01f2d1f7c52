"""Fits of a path-traced scene against targets they did not render: Mitsuba's own
Cornell box (`scenes/cornell_box.xml`, `mi.cornell_box()` as XML) under `prb` and
`path`, fitted at 16 spp against targets of 128 spp and other samples.

1. Unbiased: with its samples fixed, a least-squares fit's loss holds the render's
   variance, which the parameters move, and its minimum sits off the truth (the
   conductor's `alpha` 6 to 13 standard errors high, whatever the seed); the fit's
   answer is the root of its residuals times another draw's Jacobian instead
   (`lumo.fitting.run._decorrelate`), within 3 standard errors of the truth, and
   `settings.jacobian` says so.
2. A misfit is named: `lumo_whitted` (direct light only) against a `prb` render of the
   same box cannot explain the interreflections; the fit does not end `successful`,
   and its reason says why.
"""

from __future__ import annotations

import numpy as np
import pytest

import lumo
from lumo.io import write_exr

SCENE = "scenes/cornell_box.xml"


def _fit_file(root, tmp_path, body: str) -> str:
    path = tmp_path / "fit.toml"
    path.write_text(f'[scene]\nfile = "{root / SCENE}"\n' + body)
    return str(path)


@pytest.mark.parametrize("integrator", ["prb", "path"])
def test_a_path_traced_fit_lands_on_the_truth(root, tmp_path, integrator):
    spec = _fit_file(root, tmp_path, f"""
[scene.set]
resolution = 64
large_box = "conductor"
integrator = "{integrator}"
[[targets]]
synthetic = true
[parameters.alpha]
key = "conductor.alpha.value"
init = 0.5
bounds = [0.01, 1.0]
truth = 0.2
[render]
spp = 16
seed = 3
target_spp = 128
target_seed = 7
""")
    result = lumo.fit(spec)
    alpha = result.parameters["alpha"]
    z = (alpha["value"] - 0.2) / alpha["standard_error"]
    assert result.status == "successful", result.reason
    assert abs(z) < 3, (alpha, z)
    assert result.settings["jacobian"]["settled"], result.settings


def test_a_model_that_cannot_explain_the_targets_is_a_misfit(root, tmp_path):
    import mitsuba as mi

    scene = mi.load_file(str(root / SCENE), resolution=48, integrator="prb")
    write_exr(tmp_path / "prb.exr", np.asarray(mi.render(scene, spp=256, seed=7)))
    spec = _fit_file(root, tmp_path, """
[scene.set]
resolution = 48
integrator = "lumo_whitted"
[[targets]]
image = "prb.exr"
[parameters.red]
key = "red.reflectance.value"
init = [0.3, 0.3, 0.3]
bounds = [0.0, 1.0]
[render]
spp = 16
""")
    result = lumo.fit(spec)
    assert result.status == "misfit", result.reason
    assert "cannot explain the targets" in result.reason
    assert "direct light" in result.reason
