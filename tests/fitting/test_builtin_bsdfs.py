"""Fits of Mitsuba's built-in BSDFs under `lumo_whitted`.

A sphere under a point light, seen by an orthographic camera, with one of Mitsuba's
BSDFs: its parameters, including texture-valued ones (`mat.reflectance.value`), are
BSDF parameters, so the fit traces once and shades the trace at every step. A BSDF that
derives members from a fitted value when the scene is updated (`roughplastic` and
`plastic`'s sampling weights from their diffuse reflectance) has its tangents taken one
pass per parameter: its calls are isolated from the edges to those members.

1. Each built-in parameter is recovered from targets rendered with the fit's own
   samples, from 30% off, and the fit traces once.
2. The Jacobian against central differences for each, where Mitsuba's derivative is
   exact (`roughplastic`'s `alpha` is not: its transmittance table is not
   differentiated, 58% off central differences in Mitsuba's own `prb` too).
3. A property Mitsuba keeps outside Dr.Jit (`dielectric`'s `eta`) is refused, by name.
4. A BSDF that reads a fitted value on the host when it changes (`roughplastic`'s
   `alpha`) is fitted by an unfrozen pass.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from references import central_difference

import lumo
from lumo.fitting.problem import Problem

SCENE = """<scene version="3.0.0">
    <default name="light_angle" value="30"/>
    <integrator type="lumo_whitted"/>
    <sensor type="orthographic">
        <transform name="to_world">
            <scale x="1.1" y="1.1"/>
            <lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="24"/>
            <integer name="height" value="24"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    {material}
    <emitter type="point">
        <transform name="to_world">
            <translate z="5"/>
            <rotate y="1" angle="$light_angle"/>
            <translate y="0.5"/>
        </transform>
        <rgb name="intensity" value="25"/>
    </emitter>
</scene>
"""

SPHERE = '<shape type="sphere"><ref id="mat"/></shape>'
# name: (the BSDF element, which `SPHERE` refers to, or a shape with its BSDF inline,
# {key: (truth, bounds)}); a Color3f truth is three values.
CASES = {
    "diffuse": ('<bsdf type="diffuse" id="mat"><rgb name="reflectance" value="0.2, 0.3, 0.6"/>'
                '</bsdf>', {"mat.reflectance.value": ((0.2, 0.3, 0.6), (0.0, 1.0))}),
    "roughconductor": ('<bsdf type="roughconductor" id="mat"><float name="alpha" value="0.2"/>'
                       '</bsdf>', {"mat.alpha.value": (0.2, (0.01, 1.0))}),
    "roughplastic": ('<bsdf type="roughplastic" id="mat">'
                     '<rgb name="diffuse_reflectance" value="0.2, 0.3, 0.6"/></bsdf>',
                     {"mat.diffuse_reflectance.value": ((0.2, 0.3, 0.6), (0.0, 1.0))}),
    "plastic": ('<bsdf type="plastic" id="mat">'
                '<rgb name="diffuse_reflectance" value="0.2, 0.3, 0.6"/></bsdf>',
                {"mat.diffuse_reflectance.value": ((0.2, 0.3, 0.6), (0.0, 1.0))}),
    "principled": ('<bsdf type="principled" id="mat"><float name="roughness" value="0.3"/>'
                   '<float name="metallic" value="0.6"/></bsdf>',
                   {"mat.roughness.value": (0.3, (0.01, 1.0)),
                    "mat.metallic.value": (0.6, (0.0, 1.0))}),
    "roughdielectric": ('<bsdf type="roughdielectric" id="mat"><float name="alpha" value="0.2"/>'
                        '</bsdf>', {"mat.alpha.value": (0.2, (0.01, 1.0))}),
    "twosided": ('<bsdf type="twosided" id="mat"><bsdf type="roughconductor">'
                 '<float name="alpha" value="0.2"/></bsdf></bsdf>',
                 {"mat.brdf_0.alpha.value": (0.2, (0.01, 1.0))}),
    # Inline in its shape: the key names the shape (`ball.bsdf.reflectance.value`).
    "diffuse inline": ('<shape type="sphere" id="ball"><bsdf type="diffuse">'
                       '<rgb name="reflectance" value="0.2, 0.3, 0.6"/></bsdf></shape>',
                       {"ball.bsdf.reflectance.value": ((0.2, 0.3, 0.6), (0.0, 1.0))}),
    "blendbsdf": ('<bsdf type="blendbsdf" id="mat"><float name="weight" value="0.3"/>'
                  '<bsdf type="diffuse"/><bsdf type="roughconductor">'
                  '<float name="alpha" value="0.2"/></bsdf></bsdf>',
                  {"mat.weight.value": (0.3, (0.0, 1.0)),
                   "mat.bsdf_1.alpha.value": (0.2, (0.01, 1.0))}),
}


def _spec(tmp_path, name: str) -> lumo.FitSpec:
    bsdf, keys = CASES[name]
    path = tmp_path / f"{name}.xml"
    material = bsdf if bsdf.startswith("<shape") else bsdf + SPHERE
    path.write_text(SCENE.replace("{material}", material))
    parameters = []
    for key, (truth, bounds) in keys.items():
        init = tuple(0.7 * t for t in truth) if isinstance(truth, tuple) else 1.3 * truth
        parameters.append(lumo.ParameterSpec(key.split(".")[-2], key, init, bounds, truth))
    targets = tuple(lumo.TargetSpec(synthetic=True, set={"light_angle": a}) for a in (20, 100))
    return lumo.FitSpec(scene=path, targets=targets, parameters=tuple(parameters))


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_builtin_bsdfs_parameters_are_recovered_tracing_once(tmp_path, name):
    spec = _spec(tmp_path, name)
    problem = Problem(spec)
    assert all(problem.renderer.traceable)
    result = lumo.fit(spec)
    assert result.status == "successful", result.reason
    assert max(result.relative_errors().values()) < 1e-4, result.relative_errors()


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_builtin_bsdfs_jacobian_matches_central_differences(tmp_path, name):
    problem = Problem(_spec(tmp_path, name))
    renderer, x = problem.renderer, problem.x_truth
    _, jacobian = renderer.render_with_jacobian(x)
    for i, component in enumerate(renderer.values.components):
        fd = central_difference(renderer, x, i, 1e-2 * max(abs(x[i]), 0.1))
        err = np.linalg.norm(jacobian[..., i] - fd) / np.linalg.norm(fd)
        # Measured 4e-6 to 1e-5 for each; a column 0.5% off fails.
        assert err < 1e-4, (component.label, err)


def test_a_property_mitsuba_does_not_differentiate_is_refused(tmp_path):
    path = tmp_path / "dielectric.xml"
    path.write_text(SCENE.replace("{material}", '<bsdf type="dielectric" id="mat"/>' + SPHERE))
    spec = lumo.FitSpec(scene=path, targets=(lumo.TargetSpec(synthetic=True),),
                        parameters=(lumo.ParameterSpec("eta", "mat.eta", 1.3, (1.01, 3.0)),))
    with pytest.raises(lumo.SceneError, match=r"'mat.eta' is a plain float in Mitsuba .* "
                                              r"SmoothDielectric"):
        Problem(spec)


def test_principled_from_far_is_recovered_by_lm_and_a_fit_stuck_on_a_bound_says_so(tmp_path):
    # From roughness 0.6 and metallic 0.2 (truth 0.3 and 0.6): the Jacobian is right
    # (above), LM recovers the truth; dogleg's first steps take roughness to its lower
    # bound, where the log transform's slope vanishes and no step can leave it.
    # (The bunny over a floor is not in this repository; on this sphere the
    # Jacobian agrees with central differences, and the stall is the problem's.)
    spec = _spec(tmp_path, "principled")
    far = tuple(dataclasses.replace(p, init=0.6 if p.name == "roughness" else 0.2)
                for p in spec.parameters)
    spec = spec.replace(parameters=far)
    lm = lumo.fit(spec)
    assert lm.status == "successful" and max(lm.relative_errors().values()) < 1e-5
    assert lm.uncertainty["meaningful"] and lm.uncertainty["caveat"] == ""
    # At roughness 0.01 the highlight covers about a pixel: metallic, which shapes it, is
    # named unidentifiable, and the bound that holds roughness there is named too.
    stuck = lumo.fit(spec, method="dogleg", max_steps=20)
    assert stuck.status == "unidentifiable", stuck.reason
    assert "metallic unidentifiable: the targets see it in about" in stuck.reason
    assert "roughness is at its lower bound 0.01, where the fit cannot move it" in stuck.reason
    assert not stuck.uncertainty["meaningful"]
    assert "not at a minimum" in stuck.uncertainty["caveat"]


def test_a_bsdf_that_reads_a_fitted_value_on_the_host_is_fitted_unfrozen(tmp_path):
    """`roughplastic` rebuilds a table from `alpha` on the host when it changes, which
    a frozen pass cannot record: the fit's sums run in Dr.Jit unfrozen instead (before,
    the recording's error ended the fit)."""
    path = tmp_path / "roughplastic_alpha.xml"
    path.write_text(SCENE.replace("{material}", '<bsdf type="roughplastic" id="mat">'
                                                '<float name="alpha" value="0.2"/></bsdf>'
                                                + SPHERE))
    spec = lumo.FitSpec(
        scene=path, parameters=(lumo.ParameterSpec("alpha", "mat.alpha", 0.26, (0.01, 1.0),
                                                   0.2),),
        targets=tuple(lumo.TargetSpec(synthetic=True, set={"light_angle": a})
                      for a in (20, 100)))
    problem = Problem(spec)
    sums = problem.renderer.residual_sums(problem.targets, np.ones(problem.targets.shape))
    assert sums is not None
    sums.sums(problem.x_init)
    assert not hasattr(sums.passes[0], "n_recordings")  # the pass itself, not frozen
    result = lumo.fit(spec)
    assert result.status == "successful", result.reason
    assert result.relative_errors()["alpha"] < 1e-4


def test_a_bsdf_isolated_from_its_fitted_value_is_fitted_through_the_host(tmp_path):
    """`roughplastic` derives its sampling weight from `diffuse_reflectance` when it is
    updated, out of reach of the fit's pass through its calls (`dr.isolate_grad`): the
    fit's sums come from the renderer's Jacobian, a pass per component, instead of the
    error ending the fit (a user's roughplastic ball under a lamp ended so)."""
    path = tmp_path / "roughplastic_diffuse.xml"
    # A backdrop too: two materials, so that shading calls the BSDFs through pointers.
    backdrop = ('<shape type="rectangle"><transform name="to_world"><scale value="3"/>'
                '<translate z="-2"/></transform><bsdf type="diffuse"/></shape></scene>')
    path.write_text(SCENE.replace("{material}", '<bsdf type="roughplastic" id="mat">'
                                                '<float name="alpha" value="0.2"/></bsdf>'
                                                + SPHERE)
                    .replace("</scene>", backdrop))
    spec = lumo.FitSpec(
        scene=path,
        parameters=(lumo.ParameterSpec("kd", "mat.diffuse_reflectance.value",
                                       0.3, (0.0, 1.0), 0.5),),
        targets=(lumo.TargetSpec(synthetic=True, set={"light_angle": 20}),))
    result = lumo.fit(spec)
    assert result.status == "successful", result.reason
    assert result.relative_errors()["kd"] < 1e-4
