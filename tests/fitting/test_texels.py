"""Texture maps as fitted parameters (`mat.kd.data`): `lumo.fitting.texels`,
`lumo.fitting.sparse` and `lumo.fitting.texture_fit`.

1. The lookup's footprint (the texels each camera sample reads, and their weights)
   reproduces Mitsuba's own bitmap lookup for every wrap mode, both filters, odd and
   even sizes and a `to_uv` transform.
2. The sparse Jacobian in the texels (and its dense columns in a scalar) against
   central differences of the renders.
3. The structured normal equations (the arrow's Schur complement; the texel block
   factorised or by conjugate gradients) against a dense solve of the same system, and
   the scalars' covariance against the dense inverse.
4. Recovery: noise-free kd and ks maps with one n, from flat starts, to 1e-3 RMS
   relative on the observed texels (lm); unobserved texels are kept at their init,
   named, and have no standard error; Adam fits the same parameters.
5. Output: the maps' texels and standard errors as EXR files, named in result.json.
6. Bad input: each a one-line error naming the field.
"""

from __future__ import annotations

import dataclasses
import json

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lumo
from lumo.fitting.run import load_problem
from lumo.fitting.sparse import Linearised, Normal, covariance, solve_normal
from lumo.fitting.spec import RenderSpec, SolverSpec
from lumo.fitting.texels import footprint, groups
from lumo.io import write_exr
from tests.references import central_difference


def _maps(size: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Smooth random kd (RGB) and ks maps, within (0.1, 0.7)."""
    rng = np.random.default_rng(seed)
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, u, indexing="xy")
    phase = rng.uniform(0, 2 * np.pi, (4,))
    kd = np.stack([0.3 + 0.15 * np.sin(2 * np.pi * uu + phase[c]) * np.cos(np.pi * vv + c)
                   for c in range(3)], axis=-1)
    ks = 0.4 + 0.2 * np.sin(2 * np.pi * (uu + vv) + phase[3])
    return {"kd": kd.astype(np.float32), "ks": ks[..., None].astype(np.float32)}


@pytest.fixture(scope="module")
def truth_files(tmp_path_factory):
    directory = tmp_path_factory.mktemp("maps")
    paths = {}
    for name, texels in _maps(12).items():
        paths[name] = write_exr(directory / f"{name}_truth.exr", texels)
    return paths


LIGHTS = ({"light_x": 1, "light_y": 1}, {"light_x": -1, "light_y": 0.5},
          {"light_x": 0, "light_y": -1})


def _spec(root, truth_files, *, method="lm", max_steps=30, resolution=24, lights=LIGHTS,
          parameters=None, scene="phong_textured_plane.xml", **scene_set) -> lumo.FitSpec:
    """A plane (or another Phong scene) whose kd and ks are the truth maps, fitted from
    flat starts, with n from 8 (truth 12)."""
    parameters = parameters or (
        lumo.ParameterSpec("kd", "mat.kd.data", 0.5, (0.0, 1.0), truth_files["kd"]),
        lumo.ParameterSpec("ks", "mat.ks.data", 0.3, (0.0, 1.0), truth_files["ks"]),
        lumo.ParameterSpec("n", "mat.n", 8.0, (1.0, 1000.0), 12.0))
    return lumo.FitSpec(
        scene=root / "scenes" / scene,
        targets=tuple(lumo.TargetSpec(synthetic=True, set=dict(light)) for light in lights),
        parameters=parameters,
        scene_set={"kd_map": str(truth_files["kd"]), "ks_map": str(truth_files["ks"]),
                   "resolution": resolution, "n": 12, **scene_set},
        solver=SolverSpec(method=method, max_steps=max_steps), render=RenderSpec(spp=4))


# ---------------------------------------------------------------------------- footprint
@pytest.mark.parametrize("wrap", ["repeat", "clamp", "mirror"])
@pytest.mark.parametrize("filter_type", ["bilinear", "nearest"])
@pytest.mark.parametrize("shape", [(6, 8, 3), (5, 7, 1), (2, 3, 1)])
def test_footprint_is_the_lookup(wrap, filter_type, shape):
    rng = np.random.default_rng(1)
    texture = mi.load_dict({
        "type": "bitmap", "data": mi.TensorXf(rng.uniform(0, 1, shape).astype(np.float32)),
        "raw": True, "wrap_mode": wrap, "filter_type": filter_type,
        "to_uv": mi.ScalarTransform4f().translate([0.3, -0.2, 0]).scale([1.7, 1.3, 1])})
    n = 4000
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(*rng.uniform(-0.5, 1.5, (2, n)).astype(np.float32))
    fp = footprint(texture, si, shape)
    data = rng.uniform(0, 1, shape).astype(np.float32)
    params = mi.traverse(texture)
    params["data"] = mi.TensorXf(data)
    params.update()
    looked_up = np.asarray(texture.eval_1(si) if shape[2] == 1 else texture.eval(si)[0])
    flat = data[..., 0].reshape(-1)
    mine = np.sum(fp.weights * flat[fp.texels], axis=1)
    np.testing.assert_allclose(mine, looked_up, atol=2e-6)
    np.testing.assert_allclose(fp.weights.sum(axis=1), 1.0, atol=1e-5)


# ---------------------------------------------------------------------------- Jacobian
def _jacobian(problem, x):
    problem.ready("lm")
    return problem.linearise(x)


def _check_against_differences(problem, x, J, texels: int, seed: int) -> list[np.ndarray]:
    """`texels` random texel columns of `J` and its column in n against central
    differences, within 2e-4 of each column's scale; the texel columns checked."""
    t = problem.texel_count
    checked = []
    for i in list(np.random.default_rng(seed).choice(t, texels, replace=False)) + [t]:
        # Linear in every texel (a step of 1e-2 is exact up to rounding); n by 4th order.
        fd = central_difference(problem, x, i, 1e-2 if i < t else 0.05,
                                order=2 if i < t else 4)[problem.masks]
        mine = J.texels[:, i].toarray().ravel() if i < t else J.globals[:, 0]
        scale = max(np.abs(fd).max(), 1e-3)
        assert np.abs(mine - fd).max() <= 2e-4 * scale, (i, np.abs(mine - fd).max(), scale)
        if i < t:
            checked.append(mine)
    return checked


def test_jacobian_matches_central_differences(root, truth_files):
    problem = load_problem(_spec(root, truth_files, lights=LIGHTS[:1], resolution=16))
    x = problem.x_init.copy()
    for column in _check_against_differences(problem, x, _jacobian(problem, x), 8, seed=2):
        assert np.abs(column).max() > 0  # every texel of the plane is seen


def test_jacobian_where_shading_calls_bsdfs_through_pointers(root, truth_files, tmp_path):
    """A second material in view (a diffuse ball) and a second light: shading calls the
    BSDFs through pointers, and Dr.Jit isolates those calls from a traversal after the
    pass, so the tangents take a pass each, seeded before it (before, the fit ended in
    Dr.Jit's error). The same Jacobian as central differences."""
    text = (root / "scenes" / "phong_textured_plane.xml").read_text()
    extra = ('<shape type="sphere"><transform name="to_world"><scale value="0.25"/>'
             '<translate z="0.5"/></transform><bsdf type="diffuse"/></shape>'
             '<emitter type="point" id="second"><point name="position" x="-1" y="-1" z="2"/>'
             '<rgb name="intensity" value="$intensity"/></emitter></scene>')
    path = tmp_path / "two_materials.xml"
    path.write_text(text.replace("</scene>", extra))
    spec = _spec(root, truth_files, lights=LIGHTS[:1], resolution=16)
    problem = load_problem(dataclasses.replace(spec, scene=path))
    x = problem.x_init.copy()
    J = _jacobian(problem, x)
    assert problem.jacobian._one_by_one == {0}
    _check_against_differences(problem, x, J, 6, seed=3)


# ----------------------------------------------------------------- normal equations
@pytest.mark.parametrize("direct", [True, False])
def test_normal_solve_matches_dense(root, truth_files, direct):
    problem = load_problem(_spec(root, truth_files, lights=LIGHTS[:2], resolution=16))
    J = _jacobian(problem, problem.x_init)
    dense = np.hstack([J.texels.toarray(), J.globals])
    normal = Normal.of(J)
    np.testing.assert_allclose(normal.diagonal(), np.sum(dense ** 2, axis=0), rtol=1e-10)
    rng = np.random.default_rng(3)
    damping = 1e-3 * normal.diagonal()
    b = rng.normal(size=dense.shape[1])
    free = normal.diagonal() > 0
    x, solve = solve_normal(normal, b, damping, free, groups(problem.maps), rtol=1e-12,
                            maxiter=5000, direct_limit=10**9 if direct else 0)
    assert solve.direct == direct and solve.converged
    expected = np.linalg.solve(dense.T @ dense + np.diag(damping), b)
    np.testing.assert_allclose(x, expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
    # The scalars' covariance with every texel marginalised: the dense inverse's corner.
    cov = covariance(Linearised(J.r, J.texels, J.globals), groups(problem.maps), 1.0,
                     ridge=0.0)
    inverse = np.linalg.inv(dense.T @ dense)
    # (n's variance is large here, 1e8: two lights and a 16 x 16 film; the inverses
    # of a matrix so conditioned agree to about 1e-5 in float64.)
    np.testing.assert_allclose(cov.globals, inverse[-1:, -1:], rtol=1e-4)
    assert cov.marginal
    np.testing.assert_allclose(cov.texels, np.diag(inverse)[:-1], rtol=1e-4)
    # Per texel, the variance with its neighbours held is at most the marginal one.
    assert np.all(cov.conditional <= cov.texels * (1 + 1e-9))
    assert np.all(cov.inflation() >= 1 - 1e-9)


# ---------------------------------------------------------------------------- recovery
def test_lm_is_exact_on_same_sample_targets_maps_and_exponent(root, truth_files, tmp_path):
    result = lumo.fit(_spec(root, truth_files))
    assert result.status == "successful", result.reason
    errors = result.relative_errors()
    assert errors["kd"] <= 1e-3 and errors["ks"] <= 1e-3 and errors["n"] <= 1e-3, errors
    assert result.parameters["kd"]["observed"] == 12 * 12 * 3
    # The history records the maps' errors for the curve of error against time.
    assert {"kd", "ks", "n"} <= set(result.history[-1]["errors"])
    assert result.history[0]["errors"]["kd"] > 0.1
    # ... up to the final state: the curve ends where the table does.
    assert result.history[-1]["errors"]["kd"] == pytest.approx(errors["kd"], rel=1e-9)
    assert result.history[-1]["loss"] == pytest.approx(result.loss, rel=1e-9)
    result.save(tmp_path)
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["parameters"]["kd"]["value"] == "kd.exr"
    assert saved["parameters"]["kd"]["standard_error"] == "kd_std.exr"
    assert lumo.read_exr(tmp_path / "kd.exr").shape == (12, 12, 3)
    assert lumo.read_exr(tmp_path / "ks.exr").shape == (12, 12, 1)
    np.testing.assert_allclose(lumo.read_exr(tmp_path / "kd.exr"),
                               lumo.read_exr(truth_files["kd"]), atol=1e-3)
    std = lumo.read_exr(tmp_path / "ks_std.exr")
    assert std.shape == (12, 12, 1) and np.all(std > 0)


def test_unobserved_texels_are_named_not_invented(root, truth_files):
    # A sphere seen from one side: the texels of its back are read by no camera sample.
    parameters = (lumo.ParameterSpec("kd", "mat.kd.data", 0.5, (0.0, 1.0),
                                     truth_files["kd"]),)
    spec = _spec(root, truth_files, scene="phong_textured_sphere.xml", parameters=parameters,
                 max_steps=3, resolution=24, lights=({"light_x": 2, "light_y": 2},))
    result = lumo.fit(spec)
    kd = result.maps["kd"]
    observed = kd["observed"]
    assert 0 < observed.sum() < observed.size
    assert np.all(kd["texels"][~observed] == 0.5)
    assert np.all(np.isnan(kd["std"][~observed]))
    assert np.all(np.isfinite(kd["std"][observed]))
    assert result.parameters["kd"]["observed"] == int(observed.sum())
    assert f"kd: {observed.size - observed.sum()} of {observed.size}" in result.reason


def test_adam_fits_the_same_maps(root, truth_files):
    spec = _spec(root, truth_files, method="adam", max_steps=40)
    result = lumo.fit(spec)
    losses = [h["loss"] for h in result.history]
    assert losses[-1] < 0.05 * losses[0]
    assert result.history[-1]["errors"]["kd"] < result.history[0]["errors"]["kd"]


def test_adam_on_a_scene_not_traced_once_has_the_maps_errors(root, truth_files, tmp_path):
    """Mitsuba's `prb` (no texel Jacobian) under Adam: the maps' errors over the texels
    the targets observe (those Adam's gradients reach), in the result and the history."""
    xml = (root / "scenes" / "phong_textured_plane.xml").read_text().replace(
        '<integrator type="lumo_whitted"/>', '<integrator type="prb"/>')
    (tmp_path / "prb.xml").write_text(xml)
    spec = _spec(root, truth_files, method="adam", max_steps=5).replace(
        scene=tmp_path / "prb.xml")
    result = lumo.fit(spec)
    errors = result.relative_errors()
    assert errors["kd"] is not None and errors["ks"] is not None, errors
    assert result.parameters["kd"]["observed"] == 12 * 12 * 3
    assert result.history[0]["errors"]["kd"] > result.history[-1]["errors"]["kd"] > 0
    assert result.history[-1]["errors"]["kd"] == pytest.approx(errors["kd"], rel=1e-9)


# --------------------------------------------------------------------------- bad input
def _one_line(exc) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def test_bad_map_inputs(root, truth_files, tmp_path):
    kd, ks = truth_files["kd"], truth_files["ks"]
    wrong_size = write_exr(tmp_path / "small.exr", np.full((6, 6, 3), 0.5))
    wrong_channels = write_exr(tmp_path / "grey.exr", np.full((12, 12, 1), 0.5))
    too_bright = write_exr(tmp_path / "bright.exr", np.full((12, 12, 3), 1.5))
    n = lumo.ParameterSpec("n", "mat.n", 8.0, (1.0, 1000.0), 12.0)
    cases = [
        # an init image of another size, of other channels, or outside the bounds
        ((lumo.ParameterSpec("kd", "mat.kd.data", wrong_size, (0.0, 1.0), kd), n),
         "parameters.kd.init", "6x6"),
        ((lumo.ParameterSpec("kd", "mat.kd.data", wrong_channels, (0.0, 1.0), kd), n),
         "parameters.kd.init", "channel"),
        ((lumo.ParameterSpec("kd", "mat.kd.data", 0.5, (0.0, 1.0), too_bright),
          lumo.ParameterSpec("ks", "mat.ks.data", 0.3, (0.0, 1.0), ks)),
         "parameters.kd.truth", "leave the bounds"),
        ((lumo.ParameterSpec("kd", "mat.kd.data", too_bright, (0.0, 1.0), kd), n),
         "parameters.kd.init", "leave the bounds"),
        # a texture's key that is not its texels, and a number's key given an image
        ((lumo.ParameterSpec("kd", "mat.kd.to_uv", 0.5, (0.0, 1.0)), n), None, "to_uv"),
        ((lumo.ParameterSpec("kd", "mat.kd.data", 0.5, (0.0, 1.0), kd),
          lumo.ParameterSpec("n", "mat.n", kd, (1.0, 1000.0), 12.0)),
         "parameters.n.init", "not an image"),
    ]
    for parameters, field, words in cases:
        with pytest.raises(lumo.LumoError) as exc:
            lumo.fit(_spec(root, truth_files, parameters=parameters, max_steps=1))
        text = _one_line(exc)
        if field is not None:
            assert field in text, text
        if words is not None:
            assert words in text, text


def test_maps_need_lm_or_adam_and_a_scene_traced_once(root, truth_files, tmp_path):
    with pytest.raises(lumo.SpecError) as exc:
        lumo.fit(_spec(root, truth_files, method="bfgs", max_steps=1))
    assert "solver.method" in _one_line(exc)
    xml = (root / "scenes" / "phong_textured_plane.xml").read_text().replace(
        '<rfilter type="box"/>', '<rfilter type="gaussian"/>')
    (tmp_path / "gaussian.xml").write_text(xml)
    spec = _spec(root, truth_files, max_steps=1).replace(scene=tmp_path / "gaussian.xml")
    with pytest.raises(lumo.SceneError) as exc:
        lumo.fit(spec)
    text = _one_line(exc)
    assert "gaussian" in text.lower() and "adam" in text


# -------------------------------------------------------------------------- smoothness
def test_smoothness_adds_neighbour_differences(root, truth_files):
    """`smoothness = w` adds `sqrt(w) (x_a - x_b)` over side-by-side texels to the
    residuals: the loss gains `0.5 w` times their sum of squares, the Jacobian their
    rows, and a heavier weight gives a smoother map."""
    def spec(w):
        kd = lumo.ParameterSpec("kd", "mat.kd.data", 0.5, (0.0, 1.0), truth_files["kd"],
                                smoothness=w)
        return _spec(root, truth_files, parameters=(kd,), lights=LIGHTS[:1], resolution=16,
                     max_steps=20)

    plain, smooth = load_problem(spec(0.0)), load_problem(spec(0.5))
    x = smooth.x_truth
    texels = x[:smooth.texel_count].reshape(12, 12, 3)
    differences = (np.sum(np.diff(texels, axis=0) ** 2)
                   + np.sum(np.diff(texels, axis=1) ** 2))
    assert smooth.loss(x) == pytest.approx(plain.loss(x) + 0.25 * differences, rel=1e-9)
    J = _jacobian(smooth, x)
    assert J.texels.shape[0] == int(smooth.masks.sum()) + 2 * 11 * 12 * 3
    variation = []
    for w in (0.0, 1e-3, 1e-1):
        kd = lumo.fit(spec(w)).maps["kd"]["texels"]
        variation.append(np.abs(np.diff(kd, axis=0)).sum() + np.abs(np.diff(kd, axis=1)).sum())
    assert variation[0] > variation[1] > variation[2]


def test_smoothness_is_for_maps_only(root, truth_files):
    n = lumo.ParameterSpec("n", "mat.n", 8.0, (1.0, 1000.0), 12.0, smoothness=1.0)
    kd = lumo.ParameterSpec("kd", "mat.kd.data", 0.5, (0.0, 1.0), truth_files["kd"])
    with pytest.raises(lumo.SpecError) as exc:
        lumo.fit(_spec(root, truth_files, parameters=(kd, n), max_steps=1))
    assert "parameters.n.smoothness" in _one_line(exc)


def test_output_never_writes_over_what_the_fit_read(root, truth_files):
    """A map's output is `<name>.exr`: over a file the fit reads (a map named as its own
    truth's file), or in the scene's folder (where its textures live), `save` refuses,
    and the user's files are unchanged."""
    result = lumo.fit(_spec(root, truth_files, max_steps=2))
    kd_truth = truth_files["kd"]
    before = kd_truth.read_bytes()
    clash = dataclasses.replace(result, maps={kd_truth.stem: result.maps["kd"]})
    with pytest.raises(lumo.LumoError, match="the fit reads this file"):
        clash.save(kd_truth.parent)
    with pytest.raises(lumo.LumoError, match="the scene's own folder"):
        result.save(root / "scenes")
    assert kd_truth.read_bytes() == before


def test_texels_on_their_bounds_are_not_counted_determined(root, truth_files):
    # kd's truth reaches 0.45; bounds of [0, 0.3] pin the brighter texels at 0.3, where
    # the fit cannot move them: their standard errors describe no estimate.
    kd = lumo.ParameterSpec("kd", "mat.kd.data", 0.2, (0.0, 0.3))  # the scene holds the truth
    ks = lumo.ParameterSpec("ks", "mat.ks.data", 0.3, (0.0, 1.0), truth_files["ks"])
    n = lumo.ParameterSpec("n", "mat.n", 8.0, (1.0, 1000.0), 12.0)
    result = lumo.fit(_spec(root, truth_files, parameters=(kd, ks, n)))
    counts = result.uncertainty["texels"]["kd"]
    assert counts["at_bounds"] > 0, counts
    assert counts["determined"] <= counts["observed"] - counts["at_bounds"], counts
    kd_map = result.maps["kd"]
    on_bound = (kd_map["texels"] <= 1e-6) | (kd_map["texels"] >= 0.3 - 1e-6)
    assert not np.any(kd_map["determined"] & on_bound)
