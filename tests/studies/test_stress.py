"""`lumo stress` and what it rests on.

- the `fold` transform: `x = u` inside the bounds, reflected at them, reaching them at
  finite `u`; JAX's `lumo.fitting.solvers.physical` and `Packing.to_physical` (NumPy, Dr.Jit)
  agree; it is the default for a range from 0;
- the stress matrix: every case ends as the outcome and status `EXPECTED` gives it (a
  pass that becomes a `local_minimum`, or an `unidentifiable` that becomes a pass,
  fails), the renders and Jacobians are finite, `stress.md` and `stress.csv` are
  written; the reduced matrix always, the full one (`lumo stress --full`) as slow;
- `lumo stress` from the command line.
"""

from __future__ import annotations

import csv

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from lumo.fitting.params import Packing
from lumo.fitting.spec import ParameterSpec, default_transform
from lumo.studies import stress


def _packing():
    return Packing((ParameterSpec("ks", "mat.ks", 0.2, (0.0, 1.0), transform="fold"),
                    ParameterSpec("m", "mat.m", 0.5, (0.25, 2.0), transform="fold"),
                    ParameterSpec("n", "mat.n", 10.0, (1.0, 1e4), transform="log"),
                    ParameterSpec("e", "mat.e", 1.5, (1.0, 3.0), transform="bounded"),
                    ParameterSpec("t", "mat.t", 0.0, (0.0, 1.0), transform="identity")))


def test_fold_is_the_identity_inside_and_reflects_at_the_bounds():
    packing = _packing()
    u = np.array([0.3, 0.5, 0.0, 0.0, 0.7])
    x = np.array(packing.to_physical(list(u), np))
    assert x[0] == pytest.approx(0.3) and x[1] == pytest.approx(0.5)
    # Past a bound, reflected back inside: -0.1 -> 0.1, 1.2 -> 0.8; 2.5 -> 1.5 in [0.25, 2].
    for ui, xi in [(-0.1, 0.1), (1.2, 0.8), (0.0, 0.0), (1.0, 1.0), (2.1, 0.1)]:
        assert packing.to_physical([ui, 0.5, 0, 0, 0], np)[0] == pytest.approx(xi)
    assert packing.to_physical([0.2, 2.5, 0, 0, 0], np)[1] == pytest.approx(1.5)
    # Round trip, and bounds reached exactly.
    x = np.array([0.0, 2.0, 10.0, 1.5, 0.4])
    u = packing.to_unconstrained(x)
    assert u[0] == 0.0 and u[1] == 2.0
    np.testing.assert_allclose(packing.to_physical(list(u), np), x, rtol=1e-8)


def test_jax_numpy_and_drjit_transforms_agree():
    import jax
    import jax.numpy as jnp

    from lumo.fitting.solvers import physical

    with jax.enable_x64(True):  # for this test only: the ones after it see the default
        packing = _packing()
        kinds, lo, hi = packing.arrays()
        rng = np.random.default_rng(0)
        for _ in range(20):
            u = rng.normal(scale=3.0, size=5)
            expected = np.array(packing.to_physical(list(u), np), dtype=np.float64)
            got = np.asarray(physical(jnp.asarray(u), jnp.asarray(kinds), jnp.asarray(lo),
                                      jnp.asarray(hi)))
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
            drjit = packing.to_physical([mi.Float(float(v)) for v in u], dr)
            np.testing.assert_allclose([float(v[0]) for v in drjit], expected, rtol=1e-5,
                                       atol=1e-6)
        # The derivative of fold is +-1 (never 0: a step past a bound does not stick there).
        grad = jax.grad(lambda v: physical(v, jnp.asarray(kinds), jnp.asarray(lo),
                                           jnp.asarray(hi))[0])
        for ui, slope in [(0.3, 1.0), (-0.3, -1.0), (1.4, -1.0)]:
            assert float(grad(jnp.array([ui, 0.5, 0.0, 0.0, 0.0]))[0]) == pytest.approx(slope)


def test_fold_is_the_default_for_a_range_from_zero():
    assert default_transform((0.0, 1.0)) == "fold"
    assert default_transform((0.0, 2.0)) == "fold"
    assert default_transform((1.0, 3.0)) == "bounded"
    assert default_transform((1.0, 1000.0)) == "log"


def test_case_names_are_unique_and_the_reduced_matrix_is_a_subset():
    """Case names are unique, the reduced matrix's are among the full one's, every
    group has cases, and `EXPECTED` gives an outcome for every case and no other."""
    full = [c.name for c in stress.cases(full=True)]
    reduced = [c.name for c in stress.cases(full=False)]
    assert len(set(full)) == len(full)
    assert set(reduced) <= set(full)
    assert {c.group for c in stress.cases(full=True)} == {"parameters", "geometry", "targets"}
    assert set(full) == set(EXPECTED)


# What each case of the full matrix ends as, `(outcome, status)`, recorded from its
# runs: a fit's renders have a fixed seed and spp, so two runs give the same steps and
# errors, and a case that changes class is a change in behaviour, made here on purpose.
EXPECTED = {
    # Parameters.
    "phong/n=1": ("pass", "successful"),
    "phong/n=10": ("pass", "successful"),
    "phong/n=100": ("pass", "successful"),
    "phong/n=1000": ("pass", "successful"),
    # At 24x24 the highlight covers about one pixel; at 64x64 it is resolved.
    "phong/n=10000": ("explained", "unidentifiable"),
    "phong/n=100000": ("explained", "unidentifiable"),
    "phong/n=10000, 64x64": ("pass", "successful"),
    "phong/ks=0": ("explained", "unidentifiable"),
    "phong/kd=0": ("pass", "successful"),
    "phong/ks+kd=1": ("pass", "successful"),
    "cooktorrance/roughness=0.001": ("explained", "unidentifiable"),
    "cooktorrance/roughness=0.003": ("explained", "unidentifiable"),
    "cooktorrance/roughness=0.01": ("explained", "unidentifiable"),
    "cooktorrance/roughness=0.1": ("pass", "successful"),
    "cooktorrance/roughness=0.5": ("pass", "successful"),
    "cooktorrance/roughness=1": ("pass", "successful"),
    # eta = 1 reflects nothing, so ks and eta trade off.
    "cooktorrance/eta=1": ("explained", "unidentifiable"),
    "cooktorrance/eta=1.0001": ("explained", "unidentifiable"),
    "cooktorrance/eta=1.33": ("pass", "successful"),
    "cooktorrance/eta=1.5": ("pass", "successful"),
    "cooktorrance/eta=2.42": ("pass", "successful"),
    "cooktorrance/eta=4": ("pass", "successful"),
    # From inside (started at 0.9): LM first ends in a local minimum, a restart leaves it.
    "cooktorrance/eta=0.75": ("pass", "successful"),
    "cooktorrance/ks=0": ("explained", "unidentifiable"),
    # Geometry.
    "phong/flipped normals": ("explained", "unidentifiable"),
    "phong/grazing light": ("pass", "successful"),
    "phong/back light": ("explained", "unidentifiable"),
    "phong/light at the camera": ("pass", "successful"),
    "hall/eta=1.0001": ("pass", "successful"),
    "hall/eta=1.33": ("pass", "successful"),
    "hall/eta=1.5": ("pass", "successful"),
    "hall/eta=2.42": ("pass", "successful"),
    # Targets.
    "targets/all black": ("explained", "constant_target"),
    "targets/clipped": ("explained", "clipped_target"),
    "targets/clipped, masked": ("pass", "successful"),
    "targets/half-float EXR": ("pass", "successful"),
    "targets/bright HDR": ("pass", "successful"),
    "targets/constant": ("explained", "constant_target"),
}


def _misjudged(outcomes: list[stress.Verdict]) -> list[str]:
    """A line per case whose `(outcome, status)` is not `EXPECTED`'s: the case, what it
    should and does end as, and its figures."""
    lines = []
    for o in outcomes:
        if (o.outcome, o.status) != EXPECTED[o.name]:
            error = "-" if o.error is None else f"{o.error:.3g}"
            lines.append(f"{o.name}: expected {EXPECTED[o.name]}, got {(o.outcome, o.status)} "
                         f"(error {error}, per parameter {o.errors}, {o.steps} steps, "
                         f"finite {o.finite}; {o.reason})")
    return lines


def test_reduced_matrix(tmp_path):
    """Every case of the reduced matrix ends as `EXPECTED` says, with finite renders
    and Jacobians, the reasons name the cause, and `stress.md` and `stress.csv` hold a
    row per case."""
    selected = stress.cases(full=False)
    outcomes = stress.run(selected, tmp_path)
    misjudged = _misjudged(outcomes)
    assert not misjudged, "\n".join(misjudged)
    assert all(o.finite for o in outcomes), [o.name for o in outcomes if not o.finite]
    by_name = {o.name: o for o in outcomes}
    assert "n unidentifiable: ks is 0" in by_name["phong/ks=0"].reason
    assert by_name["phong/ks=0"].errors["ks"] < 1e-6  # fold lets ks reach 0
    assert "clipped" in by_name["targets/clipped"].reason
    text = (tmp_path / "stress.md").read_text()
    assert "| phong/ks=0 | parameters | explained | unidentifiable |" in text
    assert stress.summary(outcomes) in text
    rows = list(csv.DictReader((tmp_path / "stress.csv").read_text().splitlines()))
    assert [r["case"] for r in rows] == [c.name for c in selected]
    assert all(r["outcome"] in ("pass", "explained") for r in rows)


def test_a_wrong_answer_is_unexplained_and_a_stop_short_says_so():
    case = stress.cases(full=False)[0]
    # Converged, but not to within a tolerance it cannot reach: "successful" and wrong.
    strict = stress.StressCase("strict", "parameters", case.fit, tolerance=1e-15)
    outcome = stress.run_case(strict)
    assert (outcome.outcome, outcome.status) == ("UNEXPLAINED", "successful")
    # Stopped at max_steps: not converged, and nothing says why.
    short = stress.StressCase("short", "parameters", {**case.fit, "solver": {"max_steps": 1}})
    outcome = stress.run_case(short)
    assert (outcome.outcome, outcome.status) == ("UNEXPLAINED", "max_steps_reached")


def test_a_converged_fit_with_residuals_left_is_a_local_minimum_and_restarts_leave_it():
    # Fresnel from inside (eta = 0.75, started at 0.9): LM converges elsewhere, and the
    # noise-free targets' residuals say so; a restart from halfway to the bounds'
    # middle (`[solver] restarts`, 2 by default) reaches the truth.
    case = next(c for c in stress.cases(full=True) if c.name == "cooktorrance/eta=0.75")
    once = stress.StressCase(case.name, case.group, {
        **case.fit, "solver": {**case.fit.get("solver", {}), "restarts": 0}})
    outcome = stress.run_case(once)
    assert (outcome.outcome, outcome.status) == ("explained", "local_minimum")
    assert "a local minimum" in outcome.reason
    outcome = stress.run_case(case)
    assert (outcome.outcome, outcome.status) == ("pass", "successful"), outcome.reason


@pytest.mark.slow
def test_full_matrix(tmp_path):
    """Every case of the full matrix ends as `EXPECTED` says, with finite renders and
    Jacobians."""
    outcomes = stress.run(stress.cases(full=True), tmp_path)
    misjudged = _misjudged(outcomes)
    assert not misjudged, "\n".join(misjudged)
    assert all(o.finite for o in outcomes), [o.name for o in outcomes if not o.finite]


def test_command_line(tmp_path, capsys):
    from lumo.cli import main

    code = main(["stress", "-o", str(tmp_path), "--only", "flipped"])
    assert code == 0
    out = capsys.readouterr().out
    assert "1 cases: 0 pass, 1 explained, 0 unexplained" in out
    assert (tmp_path / "stress.md").is_file() and (tmp_path / "stress.csv").is_file()
