"""Recovery through refraction, on noise-free synthetic targets (fits/hall_*.toml).

test01  eta from the backdrop seen through a glass sphere, to a relative 1e-4, for eta
        from 1.05 to 2.4, from starts inside its basin of attraction
test02  K_t and n_t from the transmitted highlight of lights behind the sphere
test03  eta through a glass mesh (interpolated normals)
test04  eta's basin of attraction is bounded: from far enough, LM settles in another
        minimum (why a start must be found first; benchmarks/hall_eta_basin.py)
"""

from __future__ import annotations

import dataclasses

import pytest

import lumo


def _spec(root, name, **changes):
    spec = lumo.load_spec(root / "fits" / f"{name}.toml")
    params = tuple(dataclasses.replace(p, **changes.get(p.name, {})) for p in spec.parameters)
    return spec.replace(parameters=params)


@pytest.mark.parametrize("truth,init", [(1.05, 1.15), (1.5, 1.35), (2.4, 2.15)])
def test01_eta_through_a_sphere_exact_on_same_sample_targets(root, truth, init):
    spec = _spec(root, "hall_sphere_eta", eta={"truth": truth, "init": init})
    result = lumo.fit(spec)
    error = result.relative_errors()["eta"]
    assert error < 1e-4, f"eta: relative error {error:.2e} ({result.status})"
    assert result.history[0]["values"]["eta"] == pytest.approx(init)
    assert result.history[-1]["loss"] < 1e-8 * result.history[0]["loss"]


def test02_highlight_through_a_sphere(root):
    result = lumo.fit(root / "fits" / "hall_sphere_highlight.toml")
    assert result.status == "successful"
    for name, error in result.relative_errors().items():
        assert error < 1e-4, f"{name}: relative error {error:.2e}"


@pytest.mark.slow
def test03_eta_through_a_mesh(root):
    result = lumo.fit(root / "fits" / "hall_mesh_eta.toml")
    error = result.relative_errors()["eta"]
    assert result.status == "successful"
    assert error < 1e-4, f"eta: relative error {error:.2e}"


@pytest.mark.slow
def test04_the_basin_is_bounded_and_a_restart_leaves_it(root):
    # Truth 1.05 (a weak lens): from 2.6 the image through the sphere looks more like
    # a strong lens's at about 2.57 than like anything in between, and LM stays there;
    # the fit then starts again (`[solver] restarts`), from halfway to the middle of
    # eta's bounds, and reaches the truth.
    spec = _spec(root, "hall_sphere_eta", eta={"truth": 1.05, "init": 2.6})
    once = lumo.fit(spec.replace(solver=dataclasses.replace(spec.solver, restarts=0)))
    assert once.relative_errors()["eta"] > 0.5
    assert once.status == "local_minimum", once.reason
    result = lumo.fit(spec)
    assert result.relative_errors()["eta"] < 1e-4, result.settings.get("restarts")
    assert result.settings["restarts"]["kept"] >= 1
