"""Fits through Mitsuba's own integrators: `prb`, `prb_projective`, `direct`,
`direct_projective` and `path` as the scene's integrator.

lumo's fast paths (the trace once, its forward pass) need lumo's integrator; with
Mitsuba's, each column of the Jacobian is the integrator's own `render_forward` (path
replay for `prb`, naive forward AD for `path` and `direct`).

1. The Jacobian through `render_forward` against central differences, and the same
   image as `mi.render`.
2. LM and Adam recover ks and roughness of a Cook-Torrance sphere from targets rendered
   with the fit's own samples, and Adam's result has its standard errors.
3. An integrator that cannot differentiate a render (`ptracer`) is refused before the
   fit, naming those that can.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from references import central_difference

import lumo
from lumo.fitting.problem import Problem

INTEGRATORS = ["prb", "prb_projective", "direct", "direct_projective", "path"]


def _spec(root, integrator: str, resolution: int = 16) -> lumo.FitSpec:
    base = lumo.load_spec(root / "fits" / "cooktorrance_sphere.toml")
    return base.replace(
        scene_set={**base.scene_set, "integrator": integrator, "resolution": resolution},
        targets=base.targets[:2],
        parameters=tuple(p for p in base.parameters if p.name in ("ks", "roughness")))


@pytest.mark.parametrize("integrator", ["prb", "path"])
def test_the_jacobian_through_render_forward_matches_central_differences(root, integrator):
    problem = Problem(_spec(root, integrator))
    renderer, x = problem.renderer, problem.x_truth
    assert not any(renderer.traceable)
    image, jacobian = renderer.render_with_jacobian(x)
    np.testing.assert_array_equal(image, renderer.render(x))
    for i in range(renderer.size):
        fd = central_difference(renderer, x, i, 1e-2 * abs(x[i]))
        err = np.linalg.norm(jacobian[..., i] - fd) / np.linalg.norm(fd)
        print(f"{integrator} {renderer.values.components[i].label}: {err:.1e}")
        # Measured 1.2e-5 (ks) and 1.1e-5 (roughness) for both; a column 0.5% off fails.
        assert err < 1e-4, (renderer.values.components[i].label, err)


@pytest.mark.slow
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_lm_is_exact_on_same_sample_targets_through_mitsubas_integrators(root, integrator):
    result = lumo.fit(_spec(root, integrator))
    assert result.status == "successful", result.reason
    assert result.settings["sampler"] == "scene"  # Mitsuba's draw from the sensor's
    assert max(result.relative_errors().values()) < 1e-5, result.relative_errors()


def test_adam_through_prb_keeps_its_standard_errors(root):
    spec = _spec(root, "prb")
    spec = spec.replace(solver=dataclasses.replace(spec.solver, method="adam", max_steps=5))
    result = lumo.fit(spec)
    assert result.steps == 5 and result.uncertainty is not None, result.reason
    assert all(se is not None for se in result.uncertainty["standard_errors"])


def test_an_integrator_that_cannot_differentiate_is_refused(root):
    with pytest.raises(lumo.SceneError,
                       match=r"prb.*path\); the scene has ParticleTracerIntegrator"):
        Problem(_spec(root, "ptracer"))
