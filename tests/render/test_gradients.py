"""(c) The forward-mode Jacobian against central differences, and the kernel cache."""

import drjit as dr
import numpy as np
import pytest

import lumo


@pytest.fixture(scope="module")
def renderer(phong_scene_path):
    scene = lumo.load_scene(phong_scene_path, {"resolution": 24})
    return lumo.Renderer([scene], ["mat.ks", "mat.n", "mat.kd"], spp=2, seed=3)


def test_jacobian_matches_central_differences(renderer):
    x = np.array([0.4, 40.0, 0.2, 0.3, 0.6])
    _, jac = renderer.render_with_jacobian(x)
    for i in range(renderer.size):
        h = 1e-3 * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fd = (renderer.render(xp).astype(np.float64) - renderer.render(xm)) / (2 * h)
        scale = np.abs(fd).max()
        assert scale > 0, f"parameter {i} does not move the image"
        err = np.abs(jac[..., i] - fd).max() / scale
        assert err < 1e-2, f"{renderer.components[i].label}: relative error {err:.2e}"


def test_later_iterations_compile_nothing(renderer):
    x = np.array([0.4, 40.0, 0.2, 0.3, 0.6])
    renderer.render_with_jacobian(x)  # the first step compiles
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        for step in range(3):
            renderer.render_with_jacobian(x * (1.0 + 0.01 * (step + 1)))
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
