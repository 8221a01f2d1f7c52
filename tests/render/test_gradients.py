"""(c) The forward-mode Jacobian against central differences, and the kernel cache."""

import re

import drjit as dr
import numpy as np
import pytest
from references import central_difference

import lumo

X = np.array([0.4, 40.0, 0.2, 0.3, 0.6])  # ks, n, kd (r, g, b)

# The central differences' step, relative to max(1, |x|). Every render shades the same
# trace (one seed), so the differences carry no sampling noise, only the float32
# rounding of the images (a unit in the last place of values up to 1.5 is 1.2e-7),
# divided by the step: the step is as large as the truncation error allows. The images
# are linear in ks and kd, where no step truncates; in n the fourth-order stencil's
# h^4 term stays below the rounding at h = 1.6. (A second-order difference errs by 1e-3
# there from its h^2 term, and by 3.3e-4 from rounding at a step of 1e-3 |x|.)
STEP = 0.04

# Per key, the largest error allowed in a column of the Jacobian, relative to the
# column's largest entry: about three times the error measured (llvm_ad_rgb, 24x24,
# spp 2, seed 3). What is left is the images' rounding over each column's scale (6e-3
# for n, 1.5 for ks and kd). A column 0.5% off errs by 5e-3 and fails
# (test_a_jacobian_half_a_percent_off_fails).
TOLERANCE = {
    "mat.ks": 6e-6,  # measured 2.0e-6
    "mat.n": 4e-5,  # measured 1.4e-5
    "mat.kd": 6e-6,  # measured 7.0e-7, 1.6e-6, 2.1e-6 (r, g, b)
}


@pytest.fixture(scope="module")
def renderer(phong_scene_path):
    scene = lumo.load_scene(phong_scene_path, {"resolution": 24})
    return lumo.Renderer([scene], ["mat.ks", "mat.n", "mat.kd"], spp=2, seed=3)


@pytest.fixture(scope="module")
def differences(renderer):
    """The central differences of the images at `X` in every parameter, float64, shaped
    as the Jacobian."""
    return np.stack([central_difference(renderer, X, i, STEP * max(1.0, abs(X[i])))
                     for i in range(renderer.size)], axis=-1)


def check_jacobian(components, jacobian, differences):
    """Assert that every column of `jacobian` is within its key's `TOLERANCE` of the
    central differences, relative to the column's largest difference; print each
    column's error."""
    for i, component in enumerate(components):
        scale = np.abs(differences[..., i]).max()
        assert scale > 0, f"{component.label} does not move the image"
        err = np.abs(jacobian[..., i] - differences[..., i]).max() / scale
        print(f"{component.label}: relative error {err:.2e}")
        assert err < TOLERANCE[component.key], f"{component.label}: relative error {err:.2e}"


def test_jacobian_matches_central_differences(renderer, differences):
    _, jacobian = renderer.render_with_jacobian(X)
    check_jacobian(renderer.values.components, jacobian, differences)


def test_a_jacobian_half_a_percent_off_fails(renderer, differences):
    """`check_jacobian` rejects the Jacobian with any one column scaled by 1 + 5e-3."""
    _, jacobian = renderer.render_with_jacobian(X)
    for i, component in enumerate(renderer.values.components):
        off = jacobian.copy()  # the renderer keeps the array it returned
        off[..., i] *= 1 + 5e-3
        with pytest.raises(AssertionError, match=re.escape(f"{component.label}: relative error")):
            check_jacobian(renderer.values.components, off, differences)


def test_later_iterations_compile_nothing(renderer):
    renderer.render_with_jacobian(X)  # the first step compiles
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        for step in range(3):
            renderer.render_with_jacobian(X * (1.0 + 0.01 * (step + 1)))
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    launched = [k for k in history if k.get("type") == dr.KernelType.JIT]
    assert launched, "no kernel was launched"
    compiled = [k for k in launched if not k.get("cache_hit", False)]
    assert not compiled, f"{len(compiled)} kernels were compiled after the first step"


def test_reseed_draws_new_samples_without_recompiling(phong_scene_path):
    scene = lumo.load_scene(phong_scene_path, {"resolution": 24})
    renderer = lumo.Renderer([scene], ["mat.ks", "mat.n"], spp=1, seed=3, reseed=True)
    a = renderer.render(np.array([0.4, 40.0])).copy()
    renderer.render_with_jacobian(np.array([0.5, 40.0]))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        b = renderer.render(np.array([0.4, 40.0001])).copy()
        renderer.render_with_jacobian(np.array([0.41, 40.0]))
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert np.abs(a - b).max() > 1e-3  # other pixel samples, not the tiny change in n
    compiled = [k for k in history if k.get("type") == dr.KernelType.JIT
                and not k.get("cache_hit", False)]
    assert not compiled


def test_synthetic_targets_can_use_their_own_spp_and_seed(root):
    import dataclasses

    from lumo.fitting.problem import Problem

    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(scene_set={"resolution": 24})
    same = Problem(spec)
    assert same.loss(same.x_truth) == 0.0
    other = Problem(spec.replace(render=dataclasses.replace(spec.render, target_spp=64,
                                                            target_seed=9)))
    assert other.loss(other.x_truth) > 0.0
