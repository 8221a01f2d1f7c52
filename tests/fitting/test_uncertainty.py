"""Uncertainty: standard errors and correlations from the Jacobian at the solution."""

import dataclasses

import numpy as np
import pytest

import lumo
from lumo.fitting import uncertainty
from lumo.fitting.problem import Problem
from lumo.fitting.uncertainty import covariance


def test_linear_model_matches_ordinary_least_squares():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(200, 3))
    y = A @ np.array([1.0, -2.0, 0.5]) + rng.normal(0, 0.1, 200)
    x = np.linalg.lstsq(A, y, rcond=None)[0]
    r = A @ x - y
    u = covariance(A, r, ["a", "b", "c"])
    s2 = r @ r / (200 - 3)
    expected = np.sqrt(np.diag(s2 * np.linalg.inv(A.T @ A)))
    np.testing.assert_allclose(u.standard_errors, expected, rtol=1e-10)
    assert u.unidentifiable == ()
    np.testing.assert_allclose(np.diag(np.array(u.correlations, dtype=float)), 1.0)


def test_zero_and_dependent_columns_are_named_not_numbered():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(100, 2))
    J = np.column_stack([A, np.zeros(100), 2 * A[:, 0]])  # c carries nothing, d = 2a
    u = covariance(J, rng.normal(size=100), ["a", "b", "c", "d"])
    assert set(u.unidentifiable) == {"a", "c", "d"}
    assert u.standard_errors[0] is None and u.standard_errors[2] is None
    assert u.standard_errors[1] is not None and u.standard_errors[1] > 0


def test_n_is_unidentifiable_when_ks_is_zero(root):
    # At ks = 0 the images do not depend on n at all: its Jacobian column is zero.
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    problem = Problem(spec.replace(scene_set={"resolution": 24}))
    u = problem.uncertainty(np.array([0.0, 40.0]))
    assert u.unidentifiable == ("n",)
    assert u.standard_errors[1] is None and u.standard_errors[0] is not None
    u = problem.uncertainty(np.array([0.4, 40.0]))
    assert u.unidentifiable == ()


@pytest.mark.slow
def test_predicted_errors_match_the_spread_over_noise_draws(root):
    """Over 40 draws of Gaussian noise of known sigma: the predicted standard errors
    match the spread of the estimates within 20%, and the estimates' RMSE is within
    1.2 times the Cramer-Rao bound."""
    sigma = 0.02
    base = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    base = base.replace(scene_set={"resolution": 24})
    truth = np.array([p.truth for p in base.parameters])

    # The Cramer-Rao bound: the covariance at the truth with the true sigma.
    problem = Problem(base)
    crb = np.array(covariance(problem.rows(problem.x_truth), None, problem.labels,
                              sigma=sigma).standard_errors)

    estimates, predicted = [], []
    for draw in range(40):
        targets = tuple(dataclasses.replace(t, noise=sigma, noise_seed=1000 * draw + i)
                        for i, t in enumerate(base.targets))
        result = lumo.fit(base.replace(targets=targets))
        assert result.status == "successful"
        estimates.append([result.parameters[n]["value"] for n in ("ks", "n")])
        predicted.append([result.parameters[n]["standard_error"] for n in ("ks", "n")])
    estimates, predicted = np.array(estimates), np.array(predicted)
    spread = estimates.std(axis=0, ddof=1)
    rmse = np.sqrt(np.mean((estimates - truth) ** 2, axis=0))
    ratio = predicted.mean(axis=0) / spread
    assert np.all(np.abs(ratio - 1) < 0.2), f"predicted/spread = {ratio}"
    assert np.all(rmse <= 1.2 * crb), f"rmse {rmse} against the bound {crb}"


def test_a_fit_of_n_with_ks_zero_says_why(root):
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    n_only = tuple(p for p in spec.parameters if p.name == "n")
    result = lumo.fit(spec.replace(parameters=n_only, scene_set={"resolution": 24, "ks": 0.0}))
    assert result.status == "unidentifiable"
    assert result.reason == "n unidentifiable: ks is 0"
    assert result.parameters["n"]["standard_error"] is None


def test_a_parameter_the_diagnosis_disclaims_gets_no_standard_error():
    from lumo.fitting.diagnosis import disclaim

    rng = np.random.default_rng(0)
    u = covariance(rng.normal(size=(50, 4)), rng.normal(size=50), ["ks", "kd[r]", "kd[g]", "n"])
    assert u.unidentifiable == () and None not in u.standard_errors
    d = disclaim(u, ["kd", "n"])
    assert d.unidentifiable == ("kd[r]", "kd[g]", "n")
    assert d.standard_errors[0] == u.standard_errors[0] and d.standard_errors[1:] == (None,) * 3
    assert d.correlations[0][0] == u.correlations[0][0]
    assert all(c is None for c in d.correlations[3]) and d.correlations[0][1] is None
    assert disclaim(u, []) is u


def _clustered_draws(rng, shared: float, draws: int = 400):
    """A linear model fitted to 12 clusters of 300 rows whose errors share a smooth
    pattern within each cluster (amplitude `shared`) on top of pixel noise."""
    A = np.column_stack([np.ones(3600), np.tile(np.linspace(-1, 1, 300), 12)])
    clusters = np.repeat(np.arange(12), 300)
    estimates, iid, clustered = [], [], []
    for _ in range(draws):
        pattern = rng.normal(size=(12, 2)) @ np.stack([np.ones(300), np.linspace(-1, 1, 300)])
        e = shared * pattern.reshape(-1) + rng.normal(0, 0.1, 3600)
        x = np.linalg.lstsq(A, e, rcond=None)[0]
        r = A @ x - e
        estimates.append(x)
        iid.append(covariance(A, r, ["a", "b"]).standard_errors)
        clustered.append(covariance(A, r, ["a", "b"],
                                    clusters={"targets": clusters}).standard_errors)
    return np.std(estimates, axis=0), np.mean(iid, axis=0), np.mean(clustered, axis=0)


def test_clustered_errors_follow_misfit_shared_within_a_target():
    rng = np.random.default_rng(3)
    spread, iid, clustered = _clustered_draws(rng, shared=0.05)
    # The iid formula counts 3600 independent rows and is far too small; the sandwich
    # over the 12 clusters is within 20% of the estimates' spread.
    assert np.all(iid < 0.3 * spread), (iid, spread)
    assert np.all(np.abs(clustered / spread - 1) < 0.2), (clustered, spread)
    # Without the shared pattern the two agree (the sandwich a little noisier).
    spread, iid, clustered = _clustered_draws(rng, shared=0.0)
    assert np.all(np.abs(clustered / iid - 1) < 0.2) and np.all(np.abs(iid / spread - 1) < 0.2)


def test_clustered_errors_need_more_clusters_than_parameters():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(60, 3))
    r = rng.normal(size=60)
    u = covariance(A, r, ["a", "b", "c"], clusters={"targets": np.repeat([0, 1, 2], 20)})
    assert u.method == "iid" and u.clusters == 0 and u.clustered_by == ""
    assert u.standard_errors == covariance(A, r, ["a", "b", "c"]).standard_errors
    u = covariance(A, r, ["a", "b", "c"], clusters={"targets": np.repeat(np.arange(6), 10)})
    assert u.method == "clustered" and u.to_json()["covariance"] == "clustered"
    assert (u.clusters, u.clustered_by) == (6, "targets")
    # Too few targets: the next clustering given, by pixel.
    u = covariance(A, r, ["a", "b", "c"], clusters={"targets": np.repeat([0, 1, 2], 20),
                                                    "pixels": np.arange(60)})
    assert (u.method, u.clusters, u.clustered_by) == ("clustered", 60, "pixels")
    # A known sigma (the Cramer-Rao bound) is the iid formula whatever the clusters.
    assert covariance(A, r, ["a", "b", "c"], sigma=0.1,
                      clusters={"targets": np.repeat(np.arange(6), 10)}).method == "iid"


def test_n_is_unidentifiable_when_ks_is_consistent_with_zero(root):
    from lumo.fitting.diagnosis import _consistent_with_zero
    from lumo.fitting.uncertainty import Uncertainty

    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    problem = Problem(spec.replace(scene_set={"resolution": 24}))
    x = np.array([0.04, 40.0])
    corr = ((1.0, 0.5), (0.5, 1.0))
    near = Uncertainty(("ks", "n"), (0.03, 5.0), corr, (), 0.1, 10.0, "clustered", 12,
                       "targets")
    assert _consistent_with_zero(problem, x, near) == {
        "n": "n unidentifiable: ks = 0.04 ± 0.03 is within 2 standard errors of 0 "
             "(clustered over 12 targets)"}
    far = dataclasses.replace(near, standard_errors=(0.01, 5.0))
    assert _consistent_with_zero(problem, x, far) == {}


def test_clusters_in_order_or_not_give_the_same_sandwich(monkeypatch):
    """Labels in order (a pixel's channels, a target's pixels) are numbered by their
    runs, others by sorting: the same clusters either way; and the singular values
    come from the columns' QR factor, whole or block by block: the same as the SVD of
    the columns."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(90, 3))
    r = rng.normal(size=90)
    runs = np.repeat(np.arange(30), 3)
    shuffled = rng.permutation(30)[runs]  # the same clusters, labelled out of order
    u = covariance(A, r, ["a", "b", "c"], clusters={"pixels": runs})
    v = covariance(A, r, ["a", "b", "c"], clusters={"pixels": shuffled})
    assert (u.method, u.clusters) == (v.method, v.clusters) == ("clustered", 30)
    np.testing.assert_allclose(u.standard_errors, v.standard_errors, rtol=1e-12)
    scaled = A / np.linalg.norm(A, axis=0)
    s = np.linalg.svd(scaled, compute_uv=False)
    assert u.condition == pytest.approx(s[0] / s[-1], rel=1e-12)
    monkeypatch.setattr(uncertainty, "QR_ROWS", 16)  # six blocks, the last of 10 rows
    blocked = covariance(A, r, ["a", "b", "c"], clusters={"pixels": runs})
    assert blocked.condition == pytest.approx(s[0] / s[-1], rel=1e-12)
    np.testing.assert_allclose(blocked.standard_errors, u.standard_errors, rtol=1e-12)


@pytest.mark.parametrize("depends_on, determined", [
    (lambda a, b: a * b, "product"), (lambda a, b: a / b, "ratio"),
    (lambda a, b: a + b, "combination")])
def test_a_direction_the_targets_do_not_see_names_what_they_determine(depends_on,
                                                                      determined):
    """Residuals that depend on two parameters only through `f(a, b)`: both are
    unidentifiable, and the direction along which they trade says whether their
    product, their ratio or another combination is what the targets determine."""
    rng = np.random.default_rng(2)
    a, b, h = 0.7, 2.5, 1e-6
    f = rng.normal(size=(50, 1))  # the residuals' sensitivity to f(a, b)
    da = (depends_on(a + h, b) - depends_on(a - h, b)) / (2 * h)
    db = (depends_on(a, b + h) - depends_on(a, b - h)) / (2 * h)
    J = np.column_stack([f[:, 0] * da, f[:, 0] * db, rng.normal(size=50)])
    u = covariance(J, rng.normal(size=50), ["a", "b", "c"], values=[a, b, 1.0])
    assert set(u.unidentifiable) == {"a", "b"}
    assert [trade[:2] for trade in u.trades] == [(("a", "b"), determined)]


@pytest.mark.parametrize("trade,said", [
    ((("kd[r]", "intensity[r]"), "product", (1, -1)), "their product (kd x intensity)"),
    ((("intensity[r]", "intensity[g]", "e_a", "e_b"), "product", (1, 1, -1, -1)),
     "the products intensity x e_a, intensity x e_b"),
    ((("a", "b", "c"), "ratio", (1, 1, 1)), "the ratios a / b, a / c"),
    ((("a", "b"), "combination", ()), "a combination of them"),
])
def test_a_trade_names_what_the_targets_determine(trade, said):
    """Parameters that trade along one direction: two of opposite signs determine their
    product; more, each product of one of either sign (a light's intensity against the
    exposures of two targets under it)."""
    from types import SimpleNamespace

    from lumo.fitting.diagnosis import _traded

    sentences = set(_traded(SimpleNamespace(trades=(trade,))).values())
    assert len(sentences) == 1
    assert f"the targets determine {said}, not each" in sentences.pop()


@pytest.mark.parametrize("clustering", ["targets", "pixels", None])
def test_rows_in_blocks_give_the_covariance_of_the_whole(clustering):
    """The covariance from `Rows` made block by block (a target's at a time) is the one
    from the whole Jacobian and residuals: standard errors, correlations and the
    unidentifiable, clustered by target, by pixel (runs of three channels), or not."""
    from lumo.fitting.uncertainty import Rows

    rng = np.random.default_rng(4)
    sizes = [30, 0, 45, 27, 60]  # rows per target, one target with none
    J = rng.normal(size=(sum(sizes), 4)) * [1.0, 2.0, 0.5, 0.0]  # the last unidentifiable
    r = rng.normal(size=sum(sizes))
    starts = np.cumsum([0] + sizes)
    targets = np.repeat(np.arange(len(sizes)), sizes)
    pixels = np.concatenate([np.arange(n) // 3 + 1000 * t for t, n in enumerate(sizes)])
    labels = {"targets": targets, "pixels": pixels}
    clusters = {} if clustering is None else {clustering: labels[clustering]}
    whole = covariance(J, r, ["a", "b", "c", "d"], clusters=clusters)
    rows = Rows(len(sizes), lambda t: (J[starts[t]:starts[t + 1]], r[starts[t]:starts[t + 1]]),
                {name: (lambda t, v=v: v[starts[t]:starts[t + 1]]) for name, v in clusters.items()})
    blocked = covariance(rows, None, ["a", "b", "c", "d"])
    assert blocked.method == whole.method and blocked.clusters == whole.clusters
    assert blocked.unidentifiable == whole.unidentifiable == ("d",)
    np.testing.assert_allclose(blocked.standard_errors[:3], whole.standard_errors[:3],
                               rtol=1e-12)
    np.testing.assert_allclose(np.array(blocked.correlations)[:3, :3].astype(float),
                               np.array(whole.correlations)[:3, :3].astype(float), rtol=1e-12)
