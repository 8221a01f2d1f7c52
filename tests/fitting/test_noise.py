"""Fits against targets they did not render: accuracy through Monte Carlo noise, standard
errors that hold, and a reason that says when noise limits the answer.

1. The fit's samples: drawn by the sampler `[render] sampler` names (multijitter by
   default), whose own-sample targets the fit recovers exactly; the scene's own
   sampler renders targets with other samples; bad names are refused.
2. Calibration: a Cook-Torrance sphere under three lights (kd, ks, roughness and eta
   from 30% off), fitted at 8 spp with seed `k` to targets rendered with other samples
   (the scene's sampler, 64 spp), by Mitsuba's `path` and `prb` integrators (64 spp),
   or with the fit's own samples plus Gaussian noise: every value within 4 standard
   errors of its truth, and the RMS of the z-scores `(value - truth) / se` over 16
   fits (96 z-scores) within [0.75, 1.3] (1 when the standard errors are right).
3. The reason: a converged fit whose residuals are pixel noise says noise limits it,
   and whose part is the fit's own samples; a fit to its own noise-free samples, or
   with a misfit (a pattern over the image), does not.
"""

from __future__ import annotations

import dataclasses

import mitsuba as mi
import numpy as np
import pytest

import lumo
from lumo.fitting.diagnosis import WHITE_BELOW, neighbour_correlation
from lumo.fitting.problem import Problem
from lumo.fitting.spec import RenderSpec

LIGHTS = (20, 60, 100)
# The targets' seeds: each kind its own draws (with the same seed, Mitsuba's `path` and
# `prb` draw the numbers lumo_whitted draws for this direct light, and give its image).
SEEDS = {"samples": 1000, "path": 2000, "prb": 3000}


def _job(root, k: int, kind: str, *, spp: int = 8, resolution: int = 48,
         sampler: str = "auto") -> lumo.FitSpec:
    """Fit `k` of the calibration: its seed `k`, its targets of `kind`."""
    base = lumo.load_spec(root / "fits" / "cooktorrance_sphere.toml")
    if kind in ("path", "prb"):
        targets = tuple(lumo.TargetSpec(reference=base.scene, set={"light_angle": a},
                                        reference_set={"integrator": kind})
                        for a in LIGHTS)
    else:
        targets = tuple(lumo.TargetSpec(synthetic=True, set={"light_angle": a},
                                        noise=0.02 if kind == "noise" else 0.0,
                                        noise_seed=1000 + 10 * k + i)
                        for i, a in enumerate(LIGHTS))
    render = dataclasses.replace(
        base.render, spp=spp, seed=k, resolution=(resolution, resolution), sampler=sampler,
        target_spp=None if kind in ("noise", "own") else 64,
        target_seed=None if kind in ("noise", "own") else SEEDS[kind] + k)
    return base.replace(targets=targets, render=render)


# --------------------------------------------------------------------------------------
# 1. The fit's samples
# --------------------------------------------------------------------------------------


def test_the_fit_draws_its_samples_with_the_sampler_named(root):
    spec = _job(root, 0, "own", resolution=24)
    images = {}
    for sampler in ("scene", "auto", "multijitter", "independent", "ldsampler"):
        problem = Problem(spec.replace(render=dataclasses.replace(spec.render,
                                                                   sampler=sampler)))
        renderer = problem.renderer
        images[sampler] = renderer.render(problem.x_truth)
        # The targets are the fit's own samples: shading the trace gives them exactly.
        np.testing.assert_array_equal(images[sampler], problem.targets.astype(np.float32))
        # A full render with the renderer's own samples is the trace's image too.
        renderer.values.assign_vector(problem.x_truth)
        np.testing.assert_allclose(renderer.render_all(), images[sampler], rtol=1e-5,
                                   atol=1e-6)
        assert renderer.spp == (16 if sampler == "ldsampler" else 8)  # a square for ld
    # The scene declares the independent sampler; auto is multijitter.
    np.testing.assert_array_equal(images["scene"], images["independent"])
    np.testing.assert_array_equal(images["auto"], images["multijitter"])
    assert not np.array_equal(images["auto"], images["scene"])


def test_targets_with_other_samples_are_the_scenes_render(root):
    spec = _job(root, 0, "samples", resolution=24)
    problem = Problem(spec)
    scene = lumo.load_scene(root / "scenes" / "cooktorrance_sphere.xml",
                            {**spec.scene_set, "resolution": 24, **spec.targets[0].set})
    params = mi.traverse(scene)
    for key, value in (("mat.ks", 0.6), ("mat.roughness", 0.2), ("mat.eta", 1.5)):
        params[key] = value
    params.update()
    expected = np.asarray(mi.render(scene, spp=64, seed=1000))
    np.testing.assert_allclose(problem.targets[0], expected, rtol=1e-5, atol=1e-6)


def test_an_unknown_sampler_is_refused(root, tmp_path):
    text = (root / "fits" / "phong_sphere.toml").read_text()
    path = tmp_path / "fit.toml"
    path.write_text(text.replace("[render]", '[render]\nsampler = "multijiter"')
                    .replace('file = "../scenes/', f'file = "{root}/scenes/'))
    with pytest.raises(lumo.SpecError, match=r"render\.sampler.*multijiter.*multijitter"):
        lumo.load_spec(path)


def test_adam_renders_with_the_scenes_sampler_by_default():
    spec = RenderSpec()
    assert spec.fit_sampler("lm") == "multijitter" and spec.fit_sampler("adam") is None
    assert dataclasses.replace(spec, sampler="scene").fit_sampler("lm") is None
    assert dataclasses.replace(spec, sampler="ldsampler").fit_sampler("adam") == "ldsampler"


# --------------------------------------------------------------------------------------
# 2. Calibration of the standard errors
# --------------------------------------------------------------------------------------


def _z_scores(root, kind: str, fits: int = 16) -> tuple[np.ndarray, list]:
    z, results = [], []
    for k in range(fits):
        result = lumo.fit(_job(root, k, kind))
        results.append(result)
        assert result.status == "successful", (k, result.status, result.reason)
        errors = dict(zip(result.uncertainty["labels"], result.uncertainty["standard_errors"],
                          strict=True))
        for name, p in result.parameters.items():
            values, truths = np.atleast_1d(p["value"]), np.atleast_1d(p["truth"])
            labels = [name] if len(values) == 1 else [f"{name}[{c}]" for c in "rgb"]
            for label, value, truth in zip(labels, values, truths, strict=True):
                z.append((value - truth) / errors[label])
    return np.array(z), results


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["samples", "path", "prb", "noise"])
def test_standard_errors_hold_against_targets_the_fit_did_not_render(root, kind):
    z, results = _z_scores(root, kind)
    rms = float(np.sqrt(np.mean(z * z)))
    print(f"{kind}: RMS z {rms:.2f}, largest |z| {np.max(np.abs(z)):.2f}")
    # Measured (48x48, 8 fits): RMS z 0.80 (samples), 0.83 (path), 0.90 (prb), 1.10
    # (noise); with the residuals' variance alone it was 4 to 40.
    assert np.all(np.abs(z) < 4), z
    assert 0.75 <= rms <= 1.3, (rms, z)
    assert all(r.uncertainty["clustered_by"] == "pixels" for r in results)


# --------------------------------------------------------------------------------------
# 3. Saying when noise limits the answer
# --------------------------------------------------------------------------------------


def test_a_fit_limited_by_its_own_samples_says_so(root):
    # 1 spp against targets of 256: the fit's own samples give nearly all the noise.
    spec = _job(root, 0, "samples", spp=1)
    spec = spec.replace(render=dataclasses.replace(spec.render, target_spp=256))
    result = lumo.fit(spec)
    assert result.status == "successful", result.reason
    assert "Monte Carlo noise limits the answer" in result.reason, result.reason
    assert "four times the [render] spp would halve their part" in result.reason
    own = result.uncertainty["own_noise_standard_errors"]
    se = result.uncertainty["standard_errors"]
    assert max(o / s for o, s in zip(own, se, strict=True)) > 0.7


def test_a_fit_limited_by_its_targets_noise_says_so(root):
    result = lumo.fit(_job(root, 0, "noise"))
    assert "Monte Carlo noise limits the answer" in result.reason, result.reason
    assert "targets with less noise would shrink them" in result.reason
    assert result.uncertainty["own_noise_standard_errors"] is None  # their samples cancel


def test_a_noise_free_fit_or_a_misfit_does_not_blame_noise(root):
    own = lumo.fit(_job(root, 0, "own"))
    assert own.status == "successful" and "noise" not in own.reason, own.reason
    # The targets' light 5 degrees off the fit's: a pattern over each image, not noise.
    spec = _job(root, 0, "own")
    moved = tuple(lumo.TargetSpec(reference=spec.scene, set=t.set,
                                  reference_set={"light_angle": t.set["light_angle"] + 5})
                  for t in spec.targets)
    spec = spec.replace(targets=moved, render=dataclasses.replace(spec.render, target_spp=64))
    problem = Problem(spec)
    # Measured 0.83; pixel noise gives 0.02.
    assert neighbour_correlation(problem, problem.x_truth) > WHITE_BELOW
    misfit = lumo.fit(spec)
    assert "noise" not in misfit.reason, misfit.reason


def test_pixels_that_share_samples_are_one_cluster(root, tmp_path):
    # Mitsuba's default Gaussian filter (radius 2) splats a sample into the pixels
    # within 2 of it: pixels 4 apart share none, and the clusters are 4 x 4 tiles.
    text = (root / "scenes" / "cooktorrance_sphere.xml").read_text()
    scene = tmp_path / "gaussian.xml"
    scene.write_text(text.replace('<rfilter type="box"/>', '<rfilter type="gaussian"/>'))
    spec = _job(root, 0, "samples", resolution=24).replace(scene=scene)
    problem = Problem(spec)
    from lumo.render.analysis import sample_reach

    assert sample_reach(problem.renderer.scenes[0]) == 4
    uncertainty = problem.uncertainty(problem.x_truth)
    tiles = {(t, y // 4, x // 4) for t, y, x in zip(*np.nonzero(problem.masks.any(-1)),
                                                    strict=True)}
    assert (uncertainty.clustered_by, uncertainty.clusters) == ("pixels", len(tiles))
    assert len(tiles) < problem.masks.any(-1).sum() / 8
