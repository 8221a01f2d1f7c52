"""Real data: the photometric-stereo loader, the sphere scenes, reference targets and the
real-data fit files (`lumo.fitting.photometric`, `lumo.fitting.reference`, `lumo.studies.real`).

The data is the project's shared data, `../shared/data` from the repository; the tests
that need it skip, saying so, where it is absent.

1. The loader: 16-bit PNGs read as 16 bits, clipped pixels left out, normalisation by
   the light's intensity, and the set's lights and files.
2. The scene: the sphere fitted to the ground-truth normals matches them and the mask,
   and the rendered Lambertian sphere is the closed form `a max(N.L, 0)` (camera and
   light conventions).
3. Fits: the exposure of a Lambertian ball from four lights predicts four others; a
   Blinn-Phong fit finds a weak, sharp lobe (slow); the gray sphere's loss profile over
   the exponent is flat.
4. Reference targets: a measured material rendered, clamped at 0; a fit to it (slow);
   the fit-file checks.
5. The fit files: valid, and what `lumo.studies.real` generates from the data; a reference in
   a suite's base; the report's tables; `lumo real` without the data.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np
import pytest

import lumo
from lumo.errors import SpecError
from lumo.fitting import photometric as ph

DATA = pathlib.Path(__file__).resolve().parents[3] / "shared" / "data"


@pytest.fixture(scope="module")
def data():
    if not (DATA / "diligent_ball" / "light_directions.txt").is_file():
        pytest.skip(f"the real data is absent: no {DATA}/diligent_ball (the project's shared "
                    f"data, ../shared/data from the repository)")
    return DATA


@pytest.fixture(scope="module")
def ball(data):
    return ph.load_set(data / "diligent_ball")


# --------------------------------------------------------------------------------------
# 1. The loader
# --------------------------------------------------------------------------------------


def test_sixteen_bit_pngs_keep_their_sixteen_bits(ball):
    raw = ph.read_png_raw(ball.images[0])
    assert raw.dtype == np.uint16 and raw.shape == (161, 161, 3)
    assert raw.max() > 255  # read as 8 bits, nothing would exceed 255
    # And values that are not multiples of 257 (an 8-bit value scaled up).
    assert np.any(raw % 257 != 0)
    value, _ = ph.read_png(ball.images[0])
    np.testing.assert_allclose(value, raw / 65535.0)


def test_pil_reads_the_same_png_as_eight_bits(ball):
    # The trap the reader avoids, checked: PIL (here through matplotlib) gives uint8.
    image = pytest.importorskip("PIL.Image")
    with image.open(ball.images[0]) as im:
        pil = np.asarray(im)
    assert pil.dtype == np.uint8 and pil.shape == (161, 161, 3)
    assert not np.array_equal(pil.astype(np.uint16) * 257, ph.read_png_raw(ball.images[0]))


def test_clipped_pixels_are_left_out_and_images_normalised(ball):
    raw = ph.read_png_raw(ball.images[1])
    clipped = np.any(raw == 65535, axis=-1)
    assert 1 <= clipped.sum() <= 16  # the README: up to 16 per image, in the highlight
    image, valid = ph.read_target(ball.images[1])
    np.testing.assert_array_equal(valid, ~clipped)
    np.testing.assert_allclose(image, raw / 65535.0 / ball.intensities[1], rtol=1e-6)


def test_the_sets_lights_and_files(data, ball):
    assert len(ball) == 96 and ball.normals.shape == (161, 161, 3)
    np.testing.assert_allclose(np.linalg.norm(ball.directions, axis=1), 1.0, atol=1e-6)
    assert np.all(ball.directions[:, 2] > 0)  # every light on the camera's side
    gray = ph.load_set(data / "uw_spheres" / "gray")
    assert len(gray) == 12 and gray.normals is None
    np.testing.assert_array_equal(gray.intensities, 1.0)
    raw = ph.read_png_raw(gray.images[0])
    assert raw.dtype == np.uint8 and raw.shape == (340, 512, 3)
    assert gray.index(gray.images[11]) == 11


def test_a_folder_that_is_no_set_is_named(tmp_path):
    with pytest.raises(lumo.ImageError, match="not a photometric-stereo folder"):
        ph.load_set(tmp_path)


# --------------------------------------------------------------------------------------
# 2. The sphere and the scene
# --------------------------------------------------------------------------------------


def test_the_sphere_matches_the_ground_truth_normals_and_mask(ball):
    sphere = ph.sphere_from_normals(ball.normals)
    # The README: centre about (80.9, 80.9) in pixel indices (+0.5 here), radius 70.9.
    assert abs(sphere.x - 81.4) < 0.3 and abs(sphere.y - 81.4) < 0.3
    assert abs(sphere.radius - 70.9) < 0.3
    mask = ball.object_mask()
    angles = ph.angle_between(sphere.normals(161, 161)[mask], ball.normals[mask])
    assert np.median(angles) < 0.2 and np.percentile(angles, 99) < 1.0
    disc = ph.sphere_from_mask(mask)
    assert math.hypot(disc.x - sphere.x, disc.y - sphere.y) < 0.3
    assert abs(disc.radius - sphere.radius) < 0.5


def _render(root, values):
    import mitsuba as mi

    scene = lumo.load_scene(root / "scenes" / "photometric_phong.xml", values)
    return np.asarray(mi.render(scene), dtype=np.float64)


def test_the_rendered_sphere_is_the_lambertian_closed_form(root, ball):
    sphere = ph.sphere_from_normals(ball.normals)
    mask = ball.object_mask()
    light = ball.directions[40]
    albedo = np.array([0.2, 0.15, 0.1])
    image = _render(root, {**sphere.scene_values(161, 161), "ks": 0.0, "spp": 16,
                           "kd": list(albedo), "exposure": 2.0,
                           **dict(zip(("light_x", "light_y", "light_z"), light,
                                      strict=True))})
    # Lit from the camera, every pixel the sphere covers is above 0.
    frontal = _render(root, {**sphere.scene_values(161, 161), "ks": 0.0, "spp": 16})
    covered = frontal.max(axis=-1) > 0
    union = (covered | mask).sum()
    assert (covered & mask).sum() / union > 0.98  # the mask's pixels, and no others
    inner = mask & (ball.normals[..., 2] > 0.3)
    expected = 2.0 * albedo * np.clip(ball.normals @ light, 0, None)[..., None]
    error = np.abs(image[inner] - expected[inner]).mean() / expected[inner].mean()
    assert error < 0.01, error  # x right, y up, z to the camera: lights and normals agree


# --------------------------------------------------------------------------------------
# 3. Fits to the photographs
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ball_cases(root, data):
    from lumo.fitting.suite import load_cases

    return {c.name.split("/")[1]: c.spec for c in load_cases(root / "fits" / "real_ball.toml")}


def _on_lights(spec, ball, lights):
    from lumo.fitting.spec import TargetSpec

    targets = tuple(TargetSpec(image=ball.images[i], mask=ball.mask,
                               set=dict(zip(("light_x", "light_y", "light_z"),
                                            map(float, ball.directions[i]), strict=True)))
                    for i in lights)
    return spec.replace(targets=targets, render=dataclasses.replace(spec.render, spp=1))


def test_a_lambertian_exposure_from_four_lights_predicts_four_others(ball_cases, ball):
    from lumo.studies.real import image_error

    spec = _on_lights(ball_cases["lambert"], ball, [0, 30, 60, 90])
    result = lumo.fit(spec)
    assert result.status == "successful", result.reason
    exposure = result.parameters["exposure"]
    # Clustered over the four photographs (lumo.fitting.uncertainty): measured 0.6% of the value,
    # where the residual variance alone claimed 0.01%.
    assert result.uncertainty["covariance"] == "clustered"
    assert exposure["standard_error"] < 0.02 * exposure["value"]
    held = image_error(_on_lights(spec, ball, [15, 45, 75, 95]),
                       {"exposure": exposure["value"]})
    fitted = image_error(spec, {"exposure": exposure["value"]})
    # Measured (spp 1): relative RMSE 0.133 on the four fit lights, 0.161 on the four
    # held out; Lambert misses the highlights on both.
    assert held.relative < 0.2 and held.relative < 1.5 * fitted.relative, (held, fitted)


@pytest.mark.slow
def test_blinn_phong_finds_a_weak_sharp_lobe_and_predicts_better(ball_cases, ball):
    from lumo.studies.real import image_error

    spec = _on_lights(ball_cases["phong_half_energy"], ball, [0, 30, 60, 90])
    result = lumo.fit(spec)
    values = result.values
    assert result.status in ("successful", "max_steps_reached"), result.reason
    # Measured (4 lights, spp 1): n = 1337, ks = 0.0175; held-out relative RMSE 0.110
    # against Lambert's 0.161 (the README's quick fit: an exponent near 1800).
    assert values["n"] > 200 and values["ks"] < 0.2, values
    held = _on_lights(spec, ball, [15, 45, 75, 95])
    lambert = image_error(held, {"exposure": values["exposure"], "ks": 0.0, "n": 1.0})
    phong = image_error(held, values)
    assert phong.relative < 0.8 * lambert.relative, (phong, lambert)


# --------------------------------------------------------------------------------------
# 4. Reference targets
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def measured_cases(root, data):
    from lumo.fitting.suite import load_cases

    return {c.name.split("/")[1]: c.spec
            for c in load_cases(root / "fits" / "real_measured.toml")}


def test_a_measured_reference_is_rendered_and_clamped_at_zero(root, measured_cases):
    import mitsuba as mi

    from lumo.fitting.reference import render_reference

    spec = measured_cases["vch_golden_yellow_phong"]
    target = spec.targets[0]
    image = render_reference(spec, target, (64, 64, 3))
    assert image.min() == 0.0 and image.max() > 0.5
    scene = lumo.load_scene(target.reference, {**target.set, **target.reference_set})
    raw = np.asarray(mi.render(scene, spp=16, seed=1))
    assert raw.min() < 0  # the table's negative values, which the target leaves out
    with pytest.raises(SpecError, match="the fit's sensor 32x32"):
        render_reference(spec, target, (32, 32, 3))


@pytest.mark.slow
def test_paper_white_is_fitted_to_a_few_percent(measured_cases):
    from lumo.studies.real import image_error

    result = lumo.fit(measured_cases["paper_white_phong"])
    # Measured: n at its lower bound 1 and ks = 0.29 +- 0.5 (clustered over the six
    # renders): a broad second cosine the six views do not agree on, so n is named.
    assert result.status in ("successful", "max_steps_reached", "unidentifiable"), \
        result.reason
    error = image_error(measured_cases["paper_white_phong"], result.values)
    # Measured: relative RMSE 0.076 (n at its lower bound 1: the paper is flatter than
    # Lambert); a grey Lambertian sphere of about the same albedo gives 0.17.
    assert error.relative < 0.1, error


def test_reference_targets_in_a_fit_file_are_checked(root):
    base = {"scene": {"file": str(root / "scenes" / "photometric_phong.xml")},
            "parameters": {"ks": {"key": "mat.ks", "init": 0.1, "bounds": [0.0, 1.0]}}}
    with pytest.raises(SpecError, match="exactly one of"):
        lumo.parse_spec({**base, "targets": [{"image": "a.png", "reference": "b.xml"}]})
    with pytest.raises(SpecError, match="give `reference`"):
        lumo.parse_spec({**base, "targets": [{"synthetic": True,
                                               "reference_set": {"material": "x"}}]})
    spec = lumo.parse_spec({**base, "targets": [{"reference": "b.xml",
                                                  "reference_set": {"material": "x"}}]})
    assert spec.targets[0].reference.name == "b.xml"
    assert spec.targets[0].reference_set == {"material": "x"}


# --------------------------------------------------------------------------------------
# 5. The fit files
# --------------------------------------------------------------------------------------


def test_the_fit_files_are_what_the_data_gives(root, data):
    from lumo.fitting.suite import collect_cases
    from lumo.studies.real import FITS, ball_suite, gray_suite, measured_suite

    cases = collect_cases([root / "fits" / name for name in FITS])
    names = {c.name for c in cases}
    assert {"real_ball/lambert", "real_ball/phong_half_lecture", "real_ball/phong_half_energy",
            "real_ball/phong_mirror_lecture", "real_ball/phong_mirror_energy",
            "real_ball/cooktorrance", "real_gray/phong_half_lecture"} <= names
    assert sum(n.startswith("real_measured/") for n in names) == 14
    # Generated again from the data, they are the committed files: these are up to date.
    fits = root / "fits"
    assert (fits / "real_ball.toml").read_text() == ball_suite(data, fits)
    assert (fits / "real_gray.toml").read_text() == gray_suite(data, fits)
    assert (fits / "real_measured.toml").read_text() == measured_suite()


def test_lumo_real_names_absent_data(tmp_path, capsys):
    from lumo.cli import main

    assert main(["real", "--data", str(tmp_path / "nowhere"), "-o", str(tmp_path)]) == 2
    assert "the real data is absent" in capsys.readouterr().err


def test_the_report_tables(tmp_path):
    from types import SimpleNamespace

    from lumo.studies.real import report_text, write_table

    ball = {"model": "phong_half_lecture", "status": "successful", "fit_rmse": 0.0077,
            "fit_relative": 0.085, "heldout_rmse": 0.0082, "heldout_relative": 0.091,
            "exposure": 0.163, "exposure_se": 1.6e-5, "ks": 3.65, "ks_se": 0.0064,
            "n": 1769.0, "n_se": 3.2, "unidentifiable": ""}
    measured = [{"material": "paper_white", "model": model, "status": "successful",
                 "fit_rmse": 0.01, "fit_relative": rel, "kd": [0.5, 0.5, 0.6],
                 "kd_se": [0.01, 0.01, 0.01], "ks": 0.3, "ks_se": None, "n": 1.0,
                 "n_se": None, "unidentifiable": "ks n"}
                for model, rel in (("phong", 0.08), ("cooktorrance", 0.07))]
    text = report_text({"ball": [ball], "gray": [], "measured": measured},
                       SimpleNamespace(failed=("real_gray/x",)), "/data")
    assert "| phong_half_lecture | successful | 0.0077 | 0.085 | 0.0082 | 0.091 |" in text
    assert "1769.0 ± 3.2" in text and "0.3 (unidentifiable)" in text
    # A fit that stopped short: no bare ±, and the caveat under the tables (issue 39).
    eta = dict(ball, model="cooktorrance_eta", status="max_steps_reached", ks=3.0, ks_se=360.0,
               se_meaningful=False, se_caveat="the fit ended max_steps_reached")
    short = report_text({"ball": [eta], "gray": [], "measured": []},
                        SimpleNamespace(failed=()), "/data")
    assert "± 360" not in short and "3 (± not meaningful)" in short
    assert "- ball cooktorrance_eta: the fit ended max_steps_reached" in short
    assert "| paper_white | 0.08 | 0.07 | successful | successful |" in text
    assert "Fits that failed (see `batch/`): real_gray/x" in text
    from lumo.studies.real import gray_verdict

    gray = {"model": "phong_half_lecture", "status": "successful", "reason": "converged",
            "ks": 0.0473, "ks_se": 0.0038, "n": 87.1, "n_se": 40.0, "unidentifiable": ""}
    assert "12.4 standard errors" in gray_verdict([gray]) and "87 ± 40" in gray_verdict([gray])
    named = dict(gray, ks=0.005, unidentifiable="n", reason="n unidentifiable: ks = 0.005 ± 0.004")
    assert "not reported" in gray_verdict([named])
    path = write_table(measured, tmp_path / "measured.csv")
    header, first, _ = path.read_text().splitlines()
    assert header.startswith("material,model,status") and "[0.5, 0.5, 0.6]" in first


def test_a_reference_in_a_suites_base_stays_relative_to_the_base(root, tmp_path):
    from lumo.fitting.suite import load_cases

    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text(f'''
[scene]
file = "{root / 'scenes' / 'photometric_phong.xml'}"
[[targets]]
reference = "reference.xml"
reference_set = {{ material = "paper_white_rgb" }}
[parameters.ks]
key = "mat.ks"
init = 0.1
bounds = [0.0, 1.0]
''')
    (tmp_path / "suite.toml").write_text('[suite]\nbase = "sub/base.toml"\n'
                                         '[[suite.cases]]\nname = "a"\n')
    (case,) = load_cases(tmp_path / "suite.toml")
    assert case.spec.targets[0].reference == tmp_path / "sub" / "reference.xml"


def test_the_mirror_ball_calibrates_the_uw_lights(data):
    gray = ph.load_set(data / "uw_spheres" / "gray")
    lights = ph.mirror_ball_lights(ph.load_set(data / "uw_spheres" / "chrome"))
    np.testing.assert_allclose(np.linalg.norm(lights, axis=1), 1.0)
    angles = ph.angle_between(lights, gray.directions)
    # Measured: 1.2 to 8.5 degrees from lights.txt (lights 1 and 2 the farthest), all
    # tilted toward +x.
    assert 1.0 < angles.min() and angles.max() < 9.0, angles
    assert np.all(lights[:, 0] > gray.directions[:, 0] - 0.01)
    # The gray sphere's own shading sides with the ball: Lambert's sum of squares (one
    # exposure) falls by a quarter (measured: 661 to 503).
    mask = gray.object_mask()
    normals = ph.sphere_from_mask(mask).normals(*mask.shape)
    use = mask & (normals[..., 2] > 0)

    def squares(directions):
        pixels = [(gray.image(i)[0][use & gray.image(i)[1]].mean(axis=-1),
                   np.clip(normals[use & gray.image(i)[1]] @ d, 0, None))
                  for i, d in enumerate(directions)]
        v, s = (np.concatenate(p) for p in zip(*pixels, strict=True))
        r = v - (v @ s) / (s @ s) * s
        return float(r @ r)

    assert squares(lights) < 0.8 * squares(gray.directions)


def test_the_gray_sphere_has_a_weak_lobe_that_predicts_held_out_lights(data):
    from lumo.studies.real import gray_profile

    rows = {round(r["n"]): r for r in gray_profile(data, [1, 10, 50, 100, 200, 1000, 1e4])}
    # Measured (the mirror ball's lights): a lobe lowers Lambert's sum of squares by at
    # most 2.6% (n = 1, ks = 0.07: a second broad cosine, not a highlight); as a
    # highlight by 1.1% (n = 100, ks = 0.05); the best ks is at most 0.077 of kd.
    assert all(0.97 < r["loss_over_lambert"] <= 1.0 for r in rows.values()), rows
    assert all(r["ks"] < 0.1 for r in rows.values()), rows
    assert rows[10]["ks"] == 0.0  # as broad as the diffuse term but narrower: no gain
    # Fitted on 11 lights and predicting the 12th, the highlight at n = 100 lowers the
    # held-out sum of squares too (by 0.9%): weak, but on lights it was not fitted to,
    # which is why the fit does not call ks 0 (README, Real data).
    assert 0.98 < rows[100]["heldout_over_lambert"] < 1.0, rows[100]
    assert rows[100]["heldout_over_lambert"] < rows[10]["heldout_over_lambert"]
    assert rows[100]["heldout_over_lambert"] < rows[10000]["heldout_over_lambert"]


def test_the_gray_spheres_lights_are_fitted_from_its_own_photographs(root, data):
    """Each light's direction fitted with the exposure from the gray sphere's own
    photographs, started at lights.txt (no mirror ball), comes nearer the mirror ball's
    calibration than lights.txt is. Measured: 0.45 to 4.8 degrees from the ball (median
    1.4; lights.txt: 1.2 to 8.5, median 2.1)."""
    from lumo.fitting.suite import collect_cases
    from lumo.studies.real import gray_lights
    from lumo.studies.real.text import _gray_lights_text

    cases = {c.name: c for c in collect_cases([root / "fits" / "real_gray.toml"])}
    case = cases["real_gray/lambert_own_lights"]
    assert sum(p.target is not None for p in case.spec.parameters) == 24
    result = lumo.fit(case.spec)
    assert result.status == "successful", result.reason
    row = {"model": "lambert_own_lights", **result.values}
    lights = gray_lights(row, data)
    fitted = np.array([r["fitted_vs_ball"] for r in lights])
    given = np.array([r["lights_txt_vs_ball"] for r in lights])
    assert np.median(fitted) < 0.75 * np.median(given) and fitted.max() < 5.0, fitted
    assert "| 12 | 1.19 |" in _gray_lights_text([row], data)


def test_the_balls_light_intensities_refined_with_the_material(ball_cases):
    """Each fit light's intensity fitted as a gain on its image (the first light's fixed)
    with Cook-Torrance: DiLiGenT's calibrated intensities hold to a few percent, and the
    material is the one fitted under them. Measured: gains 0.987 to 1.016; ks 0.3992
    against 0.3990, roughness 0.03239 against 0.03241."""
    plain = lumo.fit(ball_cases["cooktorrance"])
    refined = lumo.fit(ball_cases["cooktorrance_own_intensities"])
    assert refined.status == plain.status == "successful"
    gains = [v for k, v in refined.values.items() if k.startswith("gain_")]
    assert len(gains) == 15 and all(abs(g - 1) < 0.03 for g in gains), gains
    for name in ("ks", "roughness", "exposure"):
        assert refined.values[name] == pytest.approx(plain.values[name], rel=0.01)
