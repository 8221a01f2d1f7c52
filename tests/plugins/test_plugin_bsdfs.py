"""The common checks of lumo's BSDF plugins (harness.py), run over every plugin's case:
each test is one check, each item one of a case's inputs, named `<case>-<input>`.

test01-02  chi-square test of the importance sampling (and that it rejects a wrong pdf)
test03-04  eval / pdf / eval_pdf / sample agree with each other, and with the horizon
test05     `mi.traverse` exposes the parameters as differentiable, and gradients reach them
test06     bad properties raise, naming the plugin and the property
test07-08  reciprocity; directional albedo
test09-10  Mitsuba's integrators (direct, path, prb) render it like `lumo_whitted`, under a
           point light and an area light
"""

from __future__ import annotations

import harness
import pytest
import test_plugin_blend
import test_plugin_cooktorrance
import test_plugin_hall
import test_plugin_phong

CASES = [test_plugin_phong.CASE, test_plugin_cooktorrance.CASE, test_plugin_hall.CASE,
         test_plugin_blend.CASE]


def each(check):
    """pytest's parameters (case, inputs) for one check: every case's inputs for it."""
    return [pytest.param(case, inputs, id="-".join(filter(None, (case.name, inputs.id))))
            for case in CASES for inputs in getattr(case, check)]


def each_render(check):
    """As `each`, and each of Mitsuba's integrators."""
    return [pytest.param(case, render, integrator,
                         id="-".join(filter(None, (case.name, render.id, integrator))))
            for case in CASES for render in getattr(case, check)
            for integrator in harness.INTEGRATORS]


@pytest.mark.slow
@pytest.mark.parametrize("case,chi2", each("chi2"))
def test01_chi2(case, chi2):
    harness.check_chi2(case, chi2)


@pytest.mark.slow
@pytest.mark.parametrize("case,chi2", each("chi2_wrong_pdf"))
def test02_chi2_rejects_wrong_pdf(case, chi2):
    harness.check_chi2_rejects_wrong_pdf(chi2)


@pytest.mark.parametrize("case,inputs", each("eval_pdf"))
def test03_eval_pdf(case, inputs):
    harness.check_eval_pdf(case, inputs)


@pytest.mark.parametrize("case,inputs", each("sample"))
def test04_sample(case, inputs):
    harness.check_sample(case, inputs)


@pytest.mark.parametrize("case,inputs", each("traverse"))
def test05_traverse(case, inputs):
    harness.check_traverse(case, inputs)


@pytest.mark.parametrize("case,inputs", each("bad_props"))
def test06_bad_properties_raise(case, inputs):
    harness.check_bad_props(case, inputs)


@pytest.mark.parametrize("case,inputs", each("reciprocity"))
def test07_reciprocity(case, inputs):
    harness.check_reciprocity(case, inputs)


@pytest.mark.parametrize("case,inputs", each("albedo"))
def test08_albedo(case, inputs):
    harness.check_albedo(case, inputs)


@pytest.mark.parametrize("case,render,integrator", each_render("point_light"))
def test09_render_point_light(case, render, integrator):
    harness.check_render_point_light(render, integrator)


@pytest.mark.parametrize("case,render,integrator", each_render("area_light"))
def test10_render_area_light(case, render, integrator):
    harness.check_render_area_light(render, integrator)
