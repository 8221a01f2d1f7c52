"""`[render] memory_limit`: the traces a fit keeps take at most half of it; the others
are traced again each time they are needed, and the analysis at the solution renders a
target's Jacobian whenever it uses it where every target's would take more than a
quarter. The result does not depend on the limit beyond float rounding (the sums are
added in other groups), coarse steps and standard errors included.

`benchmarks/scaling.py --memory-limit none 1.5GiB --phases` measures what it saves at
the sizes where it matters.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lumo
from lumo.errors import SpecError
from lumo.fitting import residuals
from lumo.fitting.problem import Problem
from lumo.fitting.spec import memory_size
from lumo.render.traces import trace_bytes


def _spec(root, limit, coarse=False):
    spec = lumo.load_spec(root / "fits" / "cooktorrance_sphere.toml")
    return spec.replace(render=dataclasses.replace(spec.render, memory_limit=limit),
                        solver=dataclasses.replace(spec.solver, coarse=coarse))


def test_a_fit_under_a_limit_keeps_what_fits_and_lands_where_an_unlimited_one_does(
        root, monkeypatch):
    monkeypatch.setattr(residuals, "COARSE_PIXELS", 2048)  # coarse steps at 64x64
    unlimited = Problem(_spec(root, None))
    size = trace_bytes(unlimited.renderer.traces.of(0))
    # Room for two of the five targets' traces (the limit's half).
    limited = Problem(_spec(root, 5 * size))
    kept = [limited.renderer.traces.kept(i) for i in range(len(limited.spec.targets))]
    assert kept == [True, True, False, False, False]
    assert limited.renderer.traces._held <= 2.5 * size
    np.testing.assert_array_equal(limited.targets, unlimited.targets)
    # Nor do the images and Jacobian of every target fit in a quarter of it: the analysis
    # renders each target's when it uses it (`Problem.rows`).
    assert 4 * limited.masks.size * (limited.renderer.size + 1) > limited.memory_limit // 4
    for coarse in (False, True):
        free = lumo.fit(_spec(root, None, coarse))
        bound = lumo.fit(_spec(root, 5 * size, coarse))
        assert bound.status == free.status == "successful"
        assert bound.steps == free.steps
        assert [e.get("coarse") for e in bound.history] == \
            [e.get("coarse") for e in free.history]
        for name, p in bound.parameters.items():
            np.testing.assert_allclose(p["value"], free.parameters[name]["value"],
                                       rtol=1e-9, err_msg=name)
            np.testing.assert_allclose(p["standard_error"],
                                       free.parameters[name]["standard_error"],
                                       rtol=1e-6, err_msg=name)


@pytest.mark.parametrize("text, expected", [("1.5GiB", 1.5 * 2**30), ("800MB", 8e8),
                                            ("512 KiB", 2**19), (4096, 4096)])
def test_a_memory_limit_is_a_size(text, expected):
    assert memory_size(text) == int(expected)


@pytest.mark.parametrize("value", ["lots", "0GB", "-1GiB", "2 parsecs", True])
def test_a_memory_limit_that_is_no_size_is_refused_naming_it(tmp_path, root, value):
    text = (root / "fits" / "phong_sphere.toml").read_text().replace(
        "../scenes", str(root / "scenes"))
    literal = "true" if value is True else f'"{value}"'
    path = tmp_path / "fit.toml"
    path.write_text(text.replace("[render]", f"[render]\nmemory_limit = {literal}", 1))
    with pytest.raises(SpecError, match=r"render\.memory_limit.*expected a size"):
        lumo.load_spec(path)
