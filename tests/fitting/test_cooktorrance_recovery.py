"""Recovery of Cook-Torrance parameters from noise-free multi-light targets.

1. The Jacobian of the shipped sphere fit against central differences, for every target
   (the fits below need all of them), within 1e-4 (a column 0.5% off fails).
2. Why the fits use five lights: with the light near the camera alone, eta and ks trade
   off (only ks F(0) is seen); the lights towards grazing pin eta down.
3. LM recovers kd, ks, roughness and eta to a relative 1e-3 across roughness 0.05 to
   0.5 and eta 1.3 to 2.5, every start 30% or more off, and the shipped fit files
   (`fits/cooktorrance_*.toml`, a sphere and the teapot mesh) recover what they claim.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from references import central_difference

import lumo
from lumo.fitting.problem import Problem


@pytest.fixture(scope="module")
def sphere_spec(root):
    return lumo.load_spec(root / "fits" / "cooktorrance_sphere.toml")


# --------------------------------------------------------------------------------------
# 1. The Jacobian of every target
# --------------------------------------------------------------------------------------


def test_every_target_has_its_jacobian(sphere_spec):
    spec = sphere_spec.replace(scene_set={**sphere_spec.scene_set, "resolution": 24})
    problem = Problem(spec)
    renderer, x = problem.renderer, problem.x_truth
    _, jac = renderer.render_with_jacobian(x)
    for i, component in enumerate(renderer.values.components):
        # The image is linear in kd: a large step and a central difference are exact,
        # and lift the difference above the float32 rounding of the backlit targets'
        # highlights (100 times the diffuse level there). In ks, roughness and eta a
        # fourth-order stencil at 0.3% of the value: at 1% its truncation error on the
        # backlit target's rim pixels reaches 1.5e-4 in eta (on an AVX-512 CPU), and a
        # second-order one errs by up to 5.7e-4 there from its h^2 term.
        linear = component.key == "mat.kd"
        fd = central_difference(renderer, x, i, (0.5 if linear else 3e-3) * abs(x[i]),
                                order=2 if linear else 4)
        for target in range(len(spec.targets)):
            # In the 2-norm over the image, for the same reason.
            scale = np.linalg.norm(fd[target])
            assert scale > 0, f"{component.label} does not move target {target}"
            err = np.linalg.norm(jac[target, ..., i] - fd[target]) / scale
            # Measured up to 3.3e-5 (kd, the backlit target; 5.4e-4 at a step of 10%),
            # 4.7e-5 (ks), 3.7e-5 (roughness), 4.2e-5 (eta), mostly the renders' float32
            # rounding over the small step: a column 0.5% off fails.
            assert err < 1e-4, (
                f"{component.label}, target {target}: relative error {err:.2e}")


# --------------------------------------------------------------------------------------
# 2. Which lights make eta identifiable
# --------------------------------------------------------------------------------------


def _relative_standard_errors(spec, targets):
    """sqrt(diag((J^T J)^-1)) / |x| at the truth, for unit pixel noise, by component."""
    problem = Problem(spec.replace(targets=tuple(spec.targets[t] for t in targets)))
    x = problem.x_truth
    _, jac = problem.renderer.render_with_jacobian(x)
    jac = jac.reshape(-1, jac.shape[-1]).astype(np.float64)
    errors = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac))) / np.abs(x)
    return {c.label: e for c, e in zip(problem.renderer.values.components, errors, strict=True)}


def test_grazing_lights_make_eta_identifiable(sphere_spec):
    spec = sphere_spec.replace(scene_set={**sphere_spec.scene_set, "resolution": 32})
    angles = [t.set["light_angle"] for t in spec.targets]
    assert angles[0] <= 30 and angles[-1] >= 150  # from near the camera to near grazing
    front = _relative_standard_errors(spec, [0])
    every = _relative_standard_errors(spec, range(len(spec.targets)))
    # Measured (32 x 32, per unit pixel noise): eta 1.6e3 from the front light alone,
    # 0.09 from all five; ks 7.7e3 and 0.15. kd and roughness are determined by the front
    # light already (below 0.8), and the five lights improve them less.
    for key in ("mat.eta", "mat.ks"):
        assert front[key] > 1e3 * every[key], (key, front, every)
        assert every[key] < 0.5, (key, every)


def test_under_the_front_light_alone_the_fit_stalls_and_names_ks_f_eta(sphere_spec):
    """One light near the camera sees Fresnel at nearly one V.H: LM stops in the
    valley where ks and eta trade, far from the truth, with a loss far below the
    residuals' scale. The fit says so (`stalled`, the product the targets determine)
    instead of `successful`, and its standard errors carry the caveat."""
    spec = sphere_spec.replace(
        scene_set={**sphere_spec.scene_set, "resolution": 32},
        targets=sphere_spec.targets[:1],
        parameters=tuple(p for p in sphere_spec.parameters if p.name != "kd"))
    assert spec.targets[0].set["light_angle"] <= 30
    result = lumo.fit(spec)
    errors = result.relative_errors()
    assert errors["eta"] > 0.1 and errors["ks"] > 0.1  # measured 0.45 and 0.71
    assert result.status == "stalled"
    assert "ks F(eta)" in result.reason and "Gauss-Newton step" in result.reason
    assert result.to_json()["uncertainty"]["meaningful"] is False
    # With all five lights the same starts converge, and say so; a step for each
    # evaluation, the last one's residuals those of the one before (the renders
    # resolve no change there).
    every = lumo.fit(spec.replace(targets=sphere_spec.targets))
    assert every.status == "successful" and max(every.relative_errors().values()) < 1e-4
    # ... and the history ends at the result (its `final` entry where the last step's
    # point is not the solution).
    steps = [h for h in every.history if not h.get("final")]
    assert len(steps) == every.steps
    assert every.history[-1]["loss"] == pytest.approx(every.loss, rel=1e-12)


def test_a_converged_fit_is_not_stalled_by_tolerances_below_float32(sphere_spec):
    """Tolerances finer than the renders resolve: the last Gauss-Newton step is below a
    few float32 steps of each value, and the fit is converged, not stalled."""
    import dataclasses

    spec = sphere_spec.replace(
        scene_set={**sphere_spec.scene_set, "resolution": 32},
        solver=dataclasses.replace(sphere_spec.solver, rtol=1e-12, atol=1e-12))
    result = lumo.fit(spec)
    assert result.status == "successful", result.reason
    assert max(result.relative_errors().values()) < 1e-5


# --------------------------------------------------------------------------------------
# 3. Recovery
# --------------------------------------------------------------------------------------

# (roughness, eta, ks): truth and start. kd starts at (0.4, 0.4, 0.4), its truth
# (0.2, 0.3, 0.6) as in the fit file.
CASES = [
    pytest.param((0.05, 0.08), (1.3, 1.8), (0.6, 0.3), id="m0.05-eta1.3"),
    pytest.param((0.05, 0.03), (2.5, 1.6), (0.6, 0.9), id="m0.05-eta2.5"),
    pytest.param((0.2, 0.3), (1.8, 2.4), (0.6, 0.3), id="m0.2-eta1.8"),
    pytest.param((0.5, 0.3), (1.3, 1.8), (0.6, 0.9), id="m0.5-eta1.3"),
    pytest.param((0.5, 0.7), (2.5, 1.6), (0.6, 0.3), id="m0.5-eta2.5"),
]


def _check_starts_are_far(spec):
    for p in spec.parameters:
        truth, init = np.atleast_1d(p.truth), np.atleast_1d(p.init)
        off = np.abs(init - truth) / np.abs(truth)
        assert np.all(off >= 0.3 - 1e-12), f"{p.name} starts only {off.min():.0%} off"


def _check_recovered(result):
    assert result.status == "successful", result.status
    errors = result.relative_errors()
    assert set(errors) == {"kd", "ks", "roughness", "eta"}
    for name, err in errors.items():
        assert err < 1e-3, f"{name}: relative error {err:.2e} ({errors})"


@pytest.mark.slow
@pytest.mark.parametrize("roughness,eta,ks", CASES)
def test_lm_is_exact_on_same_sample_targets_roughness_and_eta(sphere_spec, roughness, eta, ks):
    values = {"roughness": roughness, "eta": eta, "ks": ks}
    parameters = tuple(
        dataclasses.replace(p, truth=values[p.name][0], init=values[p.name][1])
        if p.name in values else p
        for p in sphere_spec.parameters
    )
    spec = sphere_spec.replace(parameters=parameters)
    _check_starts_are_far(spec)
    _check_recovered(lumo.fit(spec, method="lm"))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sphere", "teapot"])
def test_shipped_fit_recovers_what_it_claims(root, name):
    spec = lumo.load_spec(root / "fits" / f"cooktorrance_{name}.toml")
    _check_starts_are_far(spec)
    assert len(spec.targets) >= 5
    _check_recovered(lumo.fit(spec))
