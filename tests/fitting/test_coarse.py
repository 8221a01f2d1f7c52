"""Coarse to fine: a fit of many pixels takes its first steps on every `stride`-th row and
column, then finishes on all of them, and ends where the fit on all pixels ends.

The threshold (`COARSE_PIXELS`) is lowered here so that the suite's small films take
the coarse path; `benchmarks/scaling.py` measures it at the sizes where it is on.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import lumo
from lumo.errors import SpecError
from lumo.fitting import residuals
from lumo.fitting.residuals import coarse_stride, strided


def test_the_subset_is_every_strideth_row_and_column_of_the_kept_pixels(monkeypatch):
    mask = np.zeros((2, 64, 64, 3), dtype=bool)
    mask[:, 8:56, 8:56] = True  # 2 x 48 x 48 = 4608 kept pixels
    monkeypatch.setattr(residuals, "COARSE_PIXELS", 250)
    stride = coarse_stride(mask)
    coarse = strided(mask, stride)
    assert stride == 4  # 2 x 12 x 12 = 288 >= 250; every 8th would keep 2 x 6 x 6 = 72
    rows, cols = np.nonzero(coarse[0, ..., 0])
    assert set(rows % 4) == {0} and set(cols % 4) == {0}
    assert not np.any(coarse & ~mask) and int(coarse[..., 0].sum()) == 288
    monkeypatch.setattr(residuals, "COARSE_PIXELS", 1153)  # even every 2nd keeps 1152
    assert coarse_stride(mask) is None


def _cooktorrance(root, coarse: bool, **target):
    spec = lumo.load_spec(root / "fits" / "cooktorrance_sphere.toml")
    targets = tuple(dataclasses.replace(t, **target) for t in spec.targets)
    return spec.replace(targets=targets,
                        solver=dataclasses.replace(spec.solver, coarse=coarse))


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_a_coarse_start_ends_where_the_full_fit_ends(root, monkeypatch, noise):
    """Noise-free, the coarse optimum is the full one and one evaluation on every pixel
    confirms it; with noise the coarse optimum is another, and the solver goes on from
    it. Either way the values and the status are the full problem's, and with noise its
    standard errors."""
    full = lumo.fit(_cooktorrance(root, False, noise=noise))
    monkeypatch.setattr(residuals, "COARSE_PIXELS", 2048)
    fitted = lumo.fit(_cooktorrance(root, True, noise=noise))
    strides = [entry.get("coarse") for entry in fitted.history]
    assert strides[0] == 2 and strides[-1] is None  # 3410 of the 13625 pixels kept
    assert "coarse" not in full.history[-1]
    assert fitted.status == full.status == "successful"
    tolerance = 1e-6 if noise == 0 else 1e-4
    for name, p in fitted.parameters.items():
        value, other = np.asarray(p["value"]), np.asarray(full.parameters[name]["value"])
        np.testing.assert_allclose(value, other, rtol=tolerance, err_msg=name)
        if noise > 0:  # noise-free, both are float32's rounding, not an uncertainty
            np.testing.assert_allclose(p["standard_error"],
                                       full.parameters[name]["standard_error"], rtol=0.05,
                                       err_msg=name)
    if noise == 0:
        assert max(fitted.relative_errors().values()) < 1e-6
        assert strides.count(None) == 1  # the full problem evaluated once
    else:
        assert strides.count(None) > 1


def test_the_switch_is_read_and_checked(tmp_path, root):
    text = (root / "fits" / "phong_sphere.toml").read_text().replace(
        "../scenes", str(root / "scenes"))
    path = tmp_path / "fit.toml"
    path.write_text(text.replace("[solver]", "[solver]\ncoarse = false", 1))
    assert lumo.load_spec(path).solver.coarse is False
    assert lumo.load_spec(root / "fits" / "phong_sphere.toml").solver.coarse is True
    path.write_text(text.replace("[solver]", "[solver]\ncoarse = 1", 1))
    with pytest.raises(SpecError, match="solver.coarse.*expected true or false, got 1"):
        lumo.load_spec(path)


def test_the_command_line_says_how_many_steps_were_coarse(root, monkeypatch, capsys):
    from lumo.cli import main

    monkeypatch.setattr(residuals, "COARSE_PIXELS", 2048)
    path = root / "fits" / "cooktorrance_sphere.toml"
    assert main(["fit", str(path), "--quiet"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert re.search(r"coarse: \d+ of the \d+ steps on a pixel in 2 x 2, the rest on "
                     r"every pixel", out), out


def test_the_gauss_newton_step_stops_at_a_bound_and_solves_the_rest(root):
    """The step from `x` that the coarse check and the diagnosis judge: the minimum of
    `|A (x + d) - b|` (`g = A^T (A x - b)`, `gram = A^T A`), where a component that
    would cross its bound stops there and the others are the minimum given it, as a
    dense least-squares solve with that component fixed gives it."""
    from lumo.fitting.problem import Problem

    problem = Problem(lumo.load_spec(root / "fits" / "phong_sphere.toml").replace(
        scene_set={"resolution": 8}))
    (lo0, hi0), (lo1, hi1) = problem.packing.bounds()
    x = np.array([0.5 * (lo0 + hi0), 0.5 * (lo1 + hi1)])
    A = np.array([[1.0, 0.3], [0.2, 1.0], [0.5, 0.5]])
    inside = x + np.array([0.1 * (hi0 - lo0), -0.1 * (hi1 - lo1)])
    for goal, pinned in ((inside, [False, False]),
                         (np.array([hi0 + 1.0, x[1]]), [True, False])):
        b = A @ goal
        step, stopped = problem.gauss_newton_step(x, A.T @ (A @ x - b), A.T @ A)
        assert list(stopped) == pinned
        if not any(pinned):
            np.testing.assert_allclose(x + step, goal, rtol=1e-12)
            continue
        # Component 0 on its upper bound; component 1 the least-squares rest.
        fixed = hi0 - x[0]
        rest = np.linalg.lstsq(A[:, 1:], b - A @ x - A[:, 0] * fixed, rcond=None)[0]
        np.testing.assert_allclose(step, [fixed, rest[0]], rtol=1e-12)


def test_the_bound_the_step_meets_first_is_the_one_it_stops_at(root):
    """Two coupled components whose unconstrained step takes both past a bound: the
    one that meets its bound first stops there, and the other is the minimum given it
    (in units of each range, from the middle: (1, 0.005) of the range, not (1, 0))."""
    from lumo.fitting.problem import Problem

    problem = Problem(lumo.load_spec(root / "fits" / "phong_sphere.toml").replace(
        scene_set={"resolution": 8}))
    lo, hi = problem.packing.bounds().T
    span = hi - lo
    x = lo + 0.5 * span
    gram = np.array([[1.0, 0.99], [0.99, 1.0]]) / np.outer(span, span)
    g = np.array([-2.0, 0.0]) / span
    step, pinned = problem.gauss_newton_step(x, g, gram)
    np.testing.assert_allclose((x + step - lo) / span, [1.0, 0.005], atol=1e-12)
    assert list(pinned) == [True, False]
