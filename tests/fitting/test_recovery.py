"""(d) Exactness on same-sample targets (rendered with the fit's own samples, so the
truth's residual is 0): from starts 50% off in ks and a factor of 2 off in n, LM
recovers both to a relative 1e-3, Adam to 1e-2. Accuracy against targets the fit did
not render: `test_accuracy.py`, `test_noise.py`, `test_monte_carlo.py`."""

import dataclasses

import pytest

import lumo
from lumo.fitting.problem import Problem


@pytest.fixture(scope="module")
def spec(root):
    return lumo.load_spec(root / "fits" / "phong_sphere.toml")


@pytest.mark.parametrize(
    "ks0,n0",
    [(0.2, 80.0), (0.6, 20.0)],  # ks -50% / n x2, and ks +50% / n /2
)
def test_lm_is_exact_on_same_sample_targets_ks_and_n(spec, ks0, n0):
    params = tuple(
        dataclasses.replace(p, init=ks0 if p.name == "ks" else n0) for p in spec.parameters
    )
    result = lumo.fit(spec.replace(parameters=params), method="lm")
    assert result.status == "successful"
    for name, err in result.relative_errors().items():
        assert err < 1e-3, f"{name}: relative error {err:.2e}"
    # The history starts at the initial values and records every step's point.
    assert result.history[0]["values"] == {"ks": pytest.approx(ks0), "n": pytest.approx(n0)}
    assert len(result.history) == result.steps
    assert result.history[-1]["loss"] < 1e-6 * result.history[0]["loss"]


def test_the_history_is_the_same_watched_or_not(spec):
    """Unwatched, a fit makes its history's entries after the solve; watched
    (`on_step`), at each step: the same points, losses, errors and renders, with
    seconds that rise."""
    watched = []
    runs = [lumo.fit(spec), lumo.fit(spec, on_step=watched.append)]
    assert [e["step"] for e in watched] == list(range(runs[1].steps))
    for run in runs:
        seconds = [e["seconds"] for e in run.history]
        assert seconds == sorted(seconds) and seconds[0] > 0
    for a, b, c in zip(runs[0].history, runs[1].history, watched, strict=True):
        assert b is c
        for key in ("step", "values", "errors", "renders", "loss"):
            assert a[key] == b[key], key


@pytest.mark.slow
def test_adam_recovers_to_1e_2(spec):
    result = lumo.fit(spec, method="adam", max_steps=400)
    for name, err in result.relative_errors().items():
        assert err < 1e-2, f"{name}: relative error {err:.2e}"
    # 2 targets x (primal + reverse) per step, and the final render of both targets.
    assert result.renders == 4 * result.steps + 2


@pytest.mark.parametrize("lobe", ["mirror"])
def test_lm_is_exact_on_same_sample_targets_kd_with_mirror_lobe(spec, lobe):
    kd = lumo.ParameterSpec("kd", "mat.kd", (0.4, 0.4, 0.4), (0.0, 1.0), (0.2, 0.3, 0.6))
    spec = spec.replace(
        scene_set={**spec.scene_set, "lobe": lobe, "normalization": "energy", "resolution": 32},
        parameters=spec.parameters + (kd,),
    )
    result = lumo.fit(spec)
    assert result.status == "successful"
    for name, err in result.relative_errors().items():
        assert err < 1e-3, f"{name}: relative error {err:.2e}"


def test_adam_through_prb_takes_the_same_steps(spec):
    """Mitsuba's usual workflow (`prb`) renders these point-lit opaque scenes as
    lumo_whitted does, so Adam's trajectory is the same; only a step's cost differs."""
    runs = [lumo.fit(spec.replace(solver=dataclasses.replace(
        spec.solver, method="adam", max_steps=5, adam_integrator=name)))
        for name in (None, "prb")]
    for a, b in zip(runs[0].history, runs[1].history, strict=True):
        assert a["values"] == pytest.approx(b["values"], rel=1e-5)


def test_adam_integrator_must_exist(spec):
    bad = spec.replace(solver=dataclasses.replace(spec.solver, method="adam", max_steps=2,
                                                  adam_integrator="nosuch"))
    with pytest.raises(lumo.SpecError, match="solver.adam_integrator"):
        lumo.fit(bad)


def test_a_fit_whose_analysis_fails_keeps_its_result(spec, tmp_path, monkeypatch):
    """A fit whose standard errors fail after its steps ran: the steps' result is kept
    and saved, and the reason names the failure."""
    def fails(self, x):
        raise TypeError("no Jacobian here")

    monkeypatch.setattr(Problem, "uncertainty", fails)
    result = lumo.fit(spec.replace(scene_set={"resolution": 16}), method="adam", max_steps=3)
    assert result.status == "max_steps_reached" and result.steps == 3
    assert result.reason == ("the fit ran (max_steps_reached), but its standard errors and "
                             "diagnosis failed: TypeError: no Jacobian here")
    assert result.uncertainty is None
    assert all(p["standard_error"] is None for p in result.parameters.values())
    assert result.save(tmp_path / "out") == tmp_path / "out" / "result.json"
    assert (tmp_path / "out" / "result.json").is_file()
