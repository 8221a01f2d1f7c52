"""Real data: the photographed ball, the gray sphere and the measured materials.

    python -m lumo.real [-o results/real] [--data ../shared/data] [--workers N]
    python -m lumo.real --write-fits        # regenerate fits/real_*.toml from the data

runs the fits of `fits/real_ball.toml`, `fits/real_gray.toml` and
`fits/real_measured.toml` through `lumo batch` (into `OUT/batch`, resumable), predicts
the ball's held-out lights with each fitted model, and writes the report: `OUT/report.md`
(the tables), `OUT/ball.csv`, `OUT/gray.csv`, `OUT/measured.csv`, and the figures
`OUT/ball_errors.png`, `OUT/ball_heldout.png`, `OUT/measured_errors.png`,
`OUT/measured_images.png`.

The three suites:

- **ball** (`../shared/data/diligent_ball`, 96 lights): fitted on every sixth light
  (16), the other 80 held out. The sphere's image (centre and radius, in pixels) is
  the least-squares fit to the ground-truth normals; the diffuse colour is fixed to the
  Lambertian albedo's chromaticity (`lambert_albedo` over the fit lights, divided by
  its largest channel), and the fitted `exposure` (the light's irradiance) carries the
  images' unknown overall scale. A global scale is exactly degenerate with `kd` and
  `ks` together, so one of the three must be fixed: lumo fixes the colour's scale and
  fits the exposure. Cases: Lambert (`ks = 0`), Phong with both lobes and both
  normalisations, and Cook-Torrance (`modern`, Beckmann, `eta = 1.5` fixed: the lights
  lie within about 45 degrees of the camera, where Fresnel changes too little with the
  angle to tell `eta` from `ks`; tests/test_cooktorrance_recovery.py shows the same
  trade-off with a front light), and Cook-Torrance with `eta` fitted too, which shows
  that trade-off on the photographs.
- **gray** (`../shared/data/uw_spheres/gray`, 12 lights, 8-bit, no intensities):
  Lambert and Blinn-Phong on all 12 lights, whose directions come from the mirror ball
  photographed under the same lights (`lumo.photometric.mirror_ball_lights`; the set's
  `lights.txt` is 1.2 to 8.5 degrees off). The sphere is nearly matte; the report adds
  the loss profile over `n` (`gray_profile`), fitted and predicting each light from
  the other 11, which shows how much the photographs say about the lobe.
- **measured** (`../shared/data/rgl_measured`, 7 materials): a sphere of each material
  rendered by Mitsuba's `measured` plugin (values below 0 clamped to 0) under six
  light and view directions, fitted by Blinn-Phong (energy normalisation) and
  Cook-Torrance (`modern`, Beckmann) with `kd` (RGB), `ks` and the lobe's width (and
  `eta`).

Errors are RMSEs over the fitted pixels (valid, in the mask), in the normalised image
units, and relative RMSEs (over the targets' RMS value): `fit` over the fit lights,
`held out` over the others.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
from typing import Any

import numpy as np

from lumo.io import write_text
from lumo.report import csv_text, fmt, markdown_table

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEFAULT_DATA = ROOT.parent / "shared" / "data"
FITS = ("real_ball.toml", "real_gray.toml", "real_measured.toml")

BALL_STRIDE = 6  # fit on lights 0, 6, 12, ...: 16 of 96
MATERIALS = ("paper_white_rgb", "colodur_napoli_4f_rgb", "cc_ibiza_sunset_rgb",
             "cc_iris_purple_gem_rgb", "vch_golden_yellow_rgb", "cg_sunflower_rgb",
             "satin_rosaline_rgb")
# (view angle about y in degrees, light direction toward the light, world frame): the
# light from near the camera to behind the sphere, and two other views.
MEASURED_SETUPS = ((0, (0.17, 0.10, 0.98)), (0, (0.70, 0.10, 0.70)),
                   (0, (0.98, 0.10, -0.17)), (0, (0.64, 0.10, -0.77)),
                   (40, (-0.30, 0.40, 0.87)), (-70, (0.50, -0.20, 0.84)))
MEASURED_RESOLUTION = 64


# --------------------------------------------------------------------------------------
# The fit files
# --------------------------------------------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(float(f"{v:.6g}"))
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def _table(name: str, values: dict) -> str:
    return f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in values.items())


def _parameters(prefix: str, parameters: dict[str, dict]) -> str:
    return "".join(f"{prefix}parameters.{name} = {_toml_value(p)}\n"
                   for name, p in parameters.items())


def _light(direction) -> dict[str, float]:
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    return {"light_x": float(d[0]), "light_y": float(d[1]), "light_z": float(d[2])}


def _relative(path: pathlib.Path, start: pathlib.Path) -> str:
    import os

    return os.path.relpath(path, start)


def ball_lights(count: int = 96) -> tuple[list[int], list[int]]:
    """The ball's fit lights and held-out lights (0-based indices)."""
    fit = list(range(0, count, BALL_STRIDE))
    return fit, [i for i in range(count) if i not in fit]


EXPOSURE = {"key": "light.irradiance.value", "init": 0.5, "bounds": [0.001, 100.0],
            "transform": "log"}
KS = {"key": "mat.ks", "init": 0.05, "bounds": [0.0, 100.0]}
N = {"key": "mat.n", "init": 200.0, "bounds": [1.0, 100000.0], "transform": "log"}
ROUGHNESS = {"key": "mat.roughness", "init": 0.1, "bounds": [0.001, 1.0], "transform": "log"}
ETA = {"key": "mat.eta", "init": 1.5, "bounds": [1.01, 4.0], "transform": "bounded"}


def _photometric_suite(data, folder, name: str, comment: str, lights, cases, fits_dir,
                       extra_set: dict, solver: dict, render: dict, directions=None) -> str:
    """A suite of fits to the photographs of `data`, read from `folder` as given (not
    resolved: the fit files name `../shared/...` even where that is a symlink), under
    the set's light directions or `directions` (lights, 3)."""
    directions = data.directions if directions is None else directions
    from lumo.photometric import sphere_from_mask, sphere_from_normals

    mask = data.object_mask()
    height, width = mask.shape
    sphere = sphere_from_normals(data.normals) if data.normals is not None \
        else sphere_from_mask(mask)
    scene_set = {k: (round(v, 4) if isinstance(v, float) else v)
                 for k, v in sphere.scene_values(width, height).items()}
    scene_set.update(extra_set)
    out = [comment, _table("suite", {"name": name}), "[scene]\n",
           f"file = {_toml_value('../scenes/photometric_phong.xml')}\n\n",
           _table("scene.set", scene_set), "\n", _table("solver", solver), "\n",
           _table("render", render), "\n"]
    for i in lights:
        target = {"image": _relative(folder / data.images[i].name, fits_dir),
                  "mask": _relative(folder / data.mask.name, fits_dir),
                  "set": _light(directions[i])}
        out.append(f"[[targets]]  # light {i + 1}\n")
        out += [f"{k} = {_toml_value(v)}\n" for k, v in target.items()]
        out.append("\n")
    for case in cases:
        out.append("[[suite.cases]]\n")
        out += [f"{k} = {_toml_value(v)}\n" for k, v in case.items() if k != "parameters"]
        out.append(_parameters("", case["parameters"]) + "\n")
    return "".join(out)


def ball_suite(data_root, fits_dir) -> str:
    from lumo.photometric import load_set

    folder = pathlib.Path(data_root) / "diligent_ball"
    data = load_set(folder)
    fit, _ = ball_lights(len(data))
    albedo = lambert_colour(data, fit)
    phong = {"exposure": dict(EXPOSURE, init=0.2), "ks": KS, "n": N}
    cases = [{"name": "lambert", "scene.set.ks": 0.0,
              "parameters": {"exposure": dict(EXPOSURE, init=0.2)}}]
    for lobe in ("half", "mirror"):
        for normalization in ("lecture", "energy"):
            init = dict(phong, exposure=dict(EXPOSURE, init=0.2 if normalization == "lecture"
                                             else 0.6))
            cases.append({"name": f"phong_{lobe}_{normalization}",
                          "scene.set.lobe": lobe, "scene.set.normalization": normalization,
                          "parameters": init})
    cases.append({"name": "cooktorrance", "scene.file": "../scenes/photometric_cooktorrance.xml",
                  "scene.set.convention": "modern", "scene.set.eta": 1.5,
                  "parameters": {"exposure": dict(EXPOSURE, init=0.6), "ks": KS,
                                 "roughness": ROUGHNESS}})
    # The same with eta fitted too: it shows why the case above fixes it (ks and eta
    # trade off, their correlation within 1e-6 of -1).
    cases.append({"name": "cooktorrance_eta",
                  "scene.file": "../scenes/photometric_cooktorrance.xml",
                  "scene.set.convention": "modern",
                  "parameters": {"exposure": dict(EXPOSURE, init=0.6), "ks": KS,
                                 "roughness": ROUGHNESS, "eta": dict(ETA, init=2.0)}})
    # The Phong scene's $names that Cook-Torrance lacks (and back) are set per case.
    for case in cases:
        if case["name"].startswith("cooktorrance"):
            continue
        case.setdefault("scene.set.lobe", "half")
        case.setdefault("scene.set.normalization", "lecture")
    comment = (
        "# The DiLiGenT ball (../shared/data/diligent_ball), real 16-bit photographs under\n"
        "# 96 calibrated lights: each model fitted on every sixth light (16), the other 80\n"
        "# held out (python -m lumo.real predicts them). Generated by\n"
        "# `python -m lumo.real --write-fits` from the data: the sphere's centre and radius\n"
        "# (pixels) from the ground-truth normals, kd the chromaticity of the Lambertian\n"
        "# albedo over the fit lights (largest channel 1), the light directions from\n"
        "# light_directions.txt; the PNG targets are divided by their light_intensities.txt\n"
        "# row and their clipped pixels left out (lumo.photometric). `exposure`, the light's\n"
        "# irradiance, is the images' unknown scale. Run: lumo batch fits/real_ball.toml\n\n")
    return _photometric_suite(
        data, folder, "real_ball", comment, fit, cases, pathlib.Path(fits_dir),
        {"kd": [round(float(a), 4) for a in albedo / albedo.max()]},
        {"method": "lm", "max_steps": 60, "rtol": 1e-6, "atol": 1e-8},
        {"spp": 4, "seed": 0})


def gray_suite(data_root, fits_dir) -> str:
    from lumo.photometric import load_set, mirror_ball_lights

    folder = pathlib.Path(data_root) / "uw_spheres" / "gray"
    data = load_set(folder)
    lights = mirror_ball_lights(load_set(folder.parent / "chrome"))
    cases = [{"name": "lambert", "scene.set.ks": 0.0,
              "parameters": {"exposure": dict(EXPOSURE, init=0.7)}},
             {"name": "phong_half_lecture", "scene.set.lobe": "half",
              "scene.set.normalization": "lecture",
              "parameters": {"exposure": dict(EXPOSURE, init=0.7),
                             "ks": dict(KS, init=0.1), "n": dict(N, init=50.0)}}]
    comment = (
        "# The UW gray sphere (../shared/data/uw_spheres/gray), real 8-bit photographs under\n"
        "# 12 lights of unknown (equal) intensity: Lambert and Blinn-Phong fitted on all 12.\n"
        "# The light directions are calibrated from the mirror ball photographed under the\n"
        "# same lights (uw_spheres/chrome, lumo.photometric.mirror_ball_lights): lights.txt\n"
        "# disagrees with it by 1.2 to 8.5 degrees, and the gray sphere's own shading sides\n"
        "# with the ball. Generated by `python -m lumo.real --write-fits`: the sphere's\n"
        "# centre and radius from the mask. Run: lumo batch fits/real_gray.toml\n\n")
    return _photometric_suite(
        data, folder, "real_gray", comment, range(len(data)), cases, pathlib.Path(fits_dir),
        {"kd": [1.0, 1.0, 1.0]}, {"method": "lm", "max_steps": 60, "rtol": 1e-6,
                                  "atol": 1e-8},
        {"spp": 2, "seed": 0}, directions=lights)


def measured_suite() -> str:
    res = MEASURED_RESOLUTION
    from lumo.photometric import Sphere

    scene_set = Sphere(res / 2, res / 2, 0.45 * res).scene_values(res, res)
    out = [
        "# The seven RGL-EPFL measured materials (../shared/data/rgl_measured): a sphere of\n"
        "# each, rendered by Mitsuba's `measured` plugin (scenes/photometric_measured.xml;\n"
        "# values below 0 clamped to 0) under six light and view directions, fitted by\n"
        "# Blinn-Phong (energy normalisation) and Cook-Torrance (modern, Beckmann), as Ngan,\n"
        "# Durand and Matusik (2005) compared analytic models with measured data. Generated\n"
        "# by `python -m lumo.real --write-fits`. Run: lumo batch fits/real_measured.toml\n\n",
        _table("suite", {"name": "real_measured"}), "[scene]\n",
        f"file = {_toml_value('../scenes/photometric_phong.xml')}\n\n",
        _table("scene.set", scene_set), "\n",
        _table("solver", {"method": "lm", "max_steps": 60, "rtol": 1e-6, "atol": 1e-8}),
        # The targets with the fit's own samples: the silhouette's partly covered
        # pixels and a highlight smaller than a pixel are sampled at the same points in
        # both, so the residual is the models' difference alone.
        "\n", _table("render", {"spp": 4, "seed": 0}),
        "\n"]
    kd = {"key": "mat.kd", "init": [0.3, 0.3, 0.3], "bounds": [0.0, 1.0]}
    models = {
        "phong": ("../scenes/photometric_phong.xml",
                  {"scene.set.lobe": "half", "scene.set.normalization": "energy"},
                  {"kd": kd, "ks": dict(KS, init=0.2), "n": dict(N, init=50.0)}),
        "cooktorrance": ("../scenes/photometric_cooktorrance.xml",
                         {"scene.set.convention": "modern"},
                         {"kd": kd, "ks": dict(KS, init=0.2), "roughness": ROUGHNESS,
                          "eta": ETA}),
    }
    for material in MATERIALS:
        for model, (scene, sets, parameters) in models.items():
            out.append("[[suite.cases]]\n")
            out.append(f"name = {_toml_value(material.removesuffix('_rgb') + '_' + model)}\n")
            out.append(f"scene.file = {_toml_value(scene)}\n")
            out += [f"{k} = {_toml_value(v)}\n" for k, v in sets.items()]
            out.append(_parameters("", parameters))
            for view, light in MEASURED_SETUPS:
                target = {"reference": "../scenes/photometric_measured.xml",
                          "reference_set": {"material": material},
                          "set": {"view_angle": view, **_light(light)}}
                out.append("[[suite.cases.targets]]\n")
                out += [f"{k} = {_toml_value(v)}\n" for k, v in target.items()]
            out.append("\n")
    return "".join(out)


def lambert_colour(data, lights) -> np.ndarray:
    """The Lambertian albedo (RGB) of a photometric set over `lights`, on its
    ground-truth normals (else the ideal sphere's from the mask)."""
    from lumo.photometric import lambert_albedo, sphere_from_mask

    mask = data.object_mask()
    normals = data.normals if data.normals is not None \
        else sphere_from_mask(mask).normals(*mask.shape)
    return lambert_albedo(data, lights, normals, mask & (normals[..., 2] > 0))


def write_fits(data_root=DEFAULT_DATA, fits_dir=ROOT / "fits") -> list[pathlib.Path]:
    """Write `fits/real_ball.toml`, `real_gray.toml` and `real_measured.toml`."""
    fits_dir = pathlib.Path(fits_dir)
    texts = {"real_ball.toml": ball_suite(data_root, fits_dir),
             "real_gray.toml": gray_suite(data_root, fits_dir),
             "real_measured.toml": measured_suite()}
    return [write_text(fits_dir / name, text) for name, text in texts.items()]


# --------------------------------------------------------------------------------------
# Running the fits and predicting held-out lights
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ImageFit:
    """An RMSE over the fitted pixels, and the same over the targets' RMS value."""

    rmse: float
    relative: float
    per_target: tuple[float, ...] = ()


def fit_files() -> list[pathlib.Path]:
    """`fits/real_*.toml`, as installed (`lumo.fits`)."""
    from importlib import resources

    return [pathlib.Path(str(resources.files("lumo.fits") / name)) for name in FITS]


def check_data(data_root=DEFAULT_DATA) -> None:
    """Raise a `SpecError` naming what is missing unless the real data is there."""
    from lumo.errors import SpecError

    data_root = pathlib.Path(data_root)
    for folder in ("diligent_ball", "uw_spheres/gray", "rgl_measured"):
        if not (data_root / folder).is_dir():
            raise SpecError(f"the real data is absent: no {data_root / folder} (the "
                            f"project's shared data, ../shared/data from the repository)")


def image_error(spec, values: dict[str, Any], *, chunk: int = 20) -> ImageFit:
    """The RMSE of the render at `values` against the targets of `spec` over their
    fitted pixels (the masks, less clipped pixels), by chunks of `chunk` targets."""
    from lumo.fitting import Problem

    squares = total = count = 0.0
    per_target = []
    for start in range(0, len(spec.targets), chunk):
        part = spec.targets[start:start + chunk]
        parameters = tuple(dataclasses.replace(p, init=_clip(values[p.name], p.bounds))
                           for p in spec.parameters)
        problem = Problem(spec.replace(targets=part, parameters=parameters))
        images = problem.renderer.render(problem.x_init).astype(np.float64)
        for i in range(len(part)):
            mask = problem.masks[i]
            r = (images[i] - problem.targets[i])[mask]
            per_target.append(float(np.sqrt(np.mean(r * r))) if r.size else math.nan)
            squares += float(r @ r)
            total += float(np.sum(problem.targets[i][mask] ** 2))
            count += r.size
    return ImageFit(math.sqrt(squares / count), math.sqrt(squares / total),
                       tuple(per_target))


def _clip(value, bounds):
    lo, hi = bounds
    if isinstance(value, list):
        return tuple(min(max(v, lo), hi) for v in value)
    return min(max(value, lo), hi)


def heldout_spec(case_spec, data_root=DEFAULT_DATA):
    """The ball case's fit with its targets replaced by the held-out lights."""
    from lumo.photometric import load_set
    from lumo.spec import TargetSpec

    data = load_set(pathlib.Path(data_root) / "diligent_ball")
    _, held = ball_lights(len(data))
    targets = tuple(TargetSpec(image=data.images[i], mask=data.mask,
                               set=_light(data.directions[i])) for i in held)
    return case_spec.replace(targets=targets), held


def run(output, *, data_root=DEFAULT_DATA, workers: int = 1, force: bool = False,
        quiet: bool = False, fits=None) -> list[pathlib.Path]:
    """Run the real-data fits (`lumo batch`, into `output/batch`) and write the report.

    Returns:
        The files written.
    """
    from lumo.batch import FAILED, run_batch
    from lumo.suite import collect_cases

    check_data(data_root)
    output = pathlib.Path(output)
    files = fit_files() if fits is None else list(fits)
    batch = run_batch(files, output / "batch", workers=workers, force=force, quiet=quiet)
    cases = {c.name: c for c in collect_cases(files)}
    results = {}
    for name in cases:
        path = output / "batch" / name / "result.json"
        if path.is_file():
            results[name] = json.loads(path.read_text())
    rows = {"ball": [], "gray": [], "measured": []}
    per_light: dict[str, tuple[list[int], tuple[float, ...]]] = {}
    for name, case in cases.items():
        result = results.get(name)
        if result is None or result["status"] in FAILED:
            continue
        suite, label = name.split("/", 1)
        values = {k: p["value"] for k, p in result["parameters"].items()}
        fitted = image_error(case.spec, values)
        row = {"model": label, "status": result["status"], "reason": result.get("reason", ""),
               "steps": result["steps"], "seconds": result["seconds"],
               "fit_rmse": fitted.rmse, "fit_relative": fitted.relative}
        if suite == "real_ball":
            spec, held = heldout_spec(case.spec, data_root)
            heldout = image_error(spec, values)
            row.update(heldout_rmse=heldout.rmse, heldout_relative=heldout.relative)
            per_light[label] = (held, heldout.per_target)
        if suite == "real_measured":
            material, _, model = label.rpartition("_")
            row = {"material": material, **row, "model": model}
        for k, p in result["parameters"].items():
            row[k] = p["value"]
            row[f"{k}_se"] = p.get("standard_error")
        uncertainty = result.get("uncertainty") or {}
        row["unidentifiable"] = " ".join(uncertainty.get("unidentifiable") or [])
        row["correlation"] = strongest_correlation(uncertainty)
        rows[{"real_ball": "ball", "real_gray": "gray",
              "real_measured": "measured"}[suite]].append(row)
    written = [write_table(rows[k], output / f"{k}.csv") for k in rows if rows[k]]
    written += figures(rows, per_light, cases, results, output, data_root)
    written.append(write_text(output / "report.md",
                              report_text(rows, batch, data_root)))
    return written


def _gray_pixels(data_root):
    """Per light of the gray sphere: the valid pixels' values (mean of the channels),
    `max(N.L, 0)` and the Blinn-Phong lobe's base `max(N.H, 0)` (0 where `N.L <= 0`),
    on the ideal sphere's normals from the mask (`N.z > 0`), under the lights the mirror
    ball gives (as in `fits/real_gray.toml`)."""
    from lumo.photometric import load_set, mirror_ball_lights, sphere_from_mask

    folder = pathlib.Path(data_root) / "uw_spheres" / "gray"
    data = load_set(folder)
    lights = mirror_ball_lights(load_set(folder.parent / "chrome"))
    mask = data.object_mask()
    normals = sphere_from_mask(mask).normals(*mask.shape)
    out = []
    for i, light in enumerate(lights):
        image, valid = data.image(i)
        use = mask & valid & (normals[..., 2] > 0)
        half = (light + [0.0, 0.0, 1.0]) / np.linalg.norm(light + [0.0, 0.0, 1.0])
        shade = np.clip(normals[use] @ light, 0.0, None)
        out.append((image[use].mean(axis=-1), shade,
                    np.where(shade > 0, np.clip(normals[use] @ half, 0.0, None), 0.0)))
    return out


def _lobe_fit(pixels, n):
    """The best `E` and `E ks >= 0` for `I = E (max(N.L, 0) + ks max(N.H, 0)^n)` over
    `pixels` (`_gray_pixels`' tuples), by linear least squares; `n` None: Lambert."""
    value, shade, lobe = (np.concatenate(parts) for parts in zip(*pixels, strict=True))
    lambert = ((value @ shade) / (shade @ shade), 0.0)
    if n is None:
        return lambert
    e, eks = np.linalg.lstsq(np.stack([shade, lobe ** n], axis=1), value, rcond=None)[0]
    return lambert if eks < 0 else (e, eks)  # ks >= 0: at the bound, Lambert's


def _squares(pixels, n, coefficients) -> float:
    e, eks = coefficients
    total = 0.0
    for value, shade, lobe in pixels:
        r = value - e * shade - (eks * lobe ** n if n is not None else 0.0)
        total += float(r @ r)
    return total


def gray_profile(data_root=DEFAULT_DATA, exponents=None) -> list[dict[str, float]]:
    """The gray sphere's Blinn-Phong loss profile over `n`, fitted and on held-out
    lights: for each exponent, the best `exposure` and `ks >= 0`
    (`I = E (max(N.L, 0) + ks max(N.H, 0)^n)`, on the pixels of `_gray_pixels`), by
    linear least squares, and the sum of squares relative to Lambert's (`ks = 0`):
    `loss_over_lambert` over all 12 lights, and `heldout_over_lambert` over each light
    predicted by the fit to the other 11 (leave one light out, Lambert refitted the
    same way). A flat profile is an exponent the photographs do not pin down; a
    held-out ratio below 1 is a lobe that predicts lights it was not fitted to."""
    pixels = _gray_pixels(data_root)
    base = _squares(pixels, None, _lobe_fit(pixels, None))
    rest = [[p for j, p in enumerate(pixels) if j != i] for i in range(len(pixels))]
    lambert_held = sum(_squares([p], None, _lobe_fit(others, None))
                       for p, others in zip(pixels, rest, strict=True))
    rows = []
    for n in exponents if exponents is not None else np.geomspace(1, 1e4, 13):
        e, eks = _lobe_fit(pixels, n)
        held = sum(_squares([p], n, _lobe_fit(others, n))
                   for p, others in zip(pixels, rest, strict=True))
        rows.append({"n": float(n), "exposure": float(e), "ks": float(eks / e),
                     "loss_over_lambert": _squares(pixels, n, (e, eks)) / base,
                     "heldout_over_lambert": held / lambert_held})
    return rows


# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------


def strongest_correlation(uncertainty: dict) -> str:
    """The pair of fitted components most correlated at the solution, as
    `a~b -0.9999`, or '' with fewer than two."""
    labels = uncertainty.get("labels") or []
    matrix = uncertainty.get("correlations") or []
    best = None
    for i in range(len(labels)):
        for j in range(i + 1, len(labels)):
            c = matrix[i][j]
            if c is not None and (best is None or abs(c) > abs(best[0])):
                best = (c, labels[i], labels[j])
    return "" if best is None else f"{best[1]}~{best[2]} {best[0]:+.7f}"


def _with_se(row, name) -> str:
    value, se = row.get(name), row.get(f"{name}_se")
    if value is None:
        return "-"
    labels = row.get("unidentifiable", "").split()
    if any(label == name or label.startswith(f"{name}[") for label in labels):
        return f"{fmt(value)} (unidentifiable)"
    if se is None or (isinstance(se, list) and None in se):
        return fmt(value)
    if isinstance(value, list):
        return "(" + ", ".join(f"{v:.4g} ± {s:.2g}" for v, s in zip(value, se, strict=True)) + ")"
    return f"{value:.4g} ± {se:.2g}"


def write_table(rows, path) -> pathlib.Path:
    return write_text(path, csv_text(rows))


def report_text(rows, batch, data_root) -> str:
    parts = ["# lumo on real data\n\n",
             "Written by `python -m lumo.real` (or `lumo real`) from the fits of "
             "`fits/real_ball.toml`, `fits/real_gray.toml` and `fits/real_measured.toml`, "
             f"run by `lumo batch` (results in `batch/`). Data: `{data_root}`.\n\n",
             "Errors: RMSE over the fitted pixels (inside the mask, clipped pixels left "
             "out) in the images' units (normalised by light intensity, 1 = the depth's "
             "maximum), and the relative RMSE (RMSE over the targets' RMS value). "
             "Values are ± one standard error, clustered by target (the sandwich "
             "covariance over the fit's photographs or renders, `lumo.uncertainty`): the "
             "residuals are what the model misses, correlated across each image, not "
             "independent pixel noise, and the residual variance times (J^T J)^-1 would "
             "count every pixel as an independent draw.\n"]
    if rows["ball"]:
        fit, held = ball_lights()
        parts += [f"\n## The DiLiGenT ball\n\nFitted on {len(fit)} lights (every "
                  f"{BALL_STRIDE}th, from light 1), predicted on the other {len(held)}. "
                  "`kd` is fixed to the Lambertian colour (largest channel 1); `exposure` "
                  "scales the whole image.\n\n"]
        header = ["model", "status", "fit RMSE", "fit rel.", "held-out RMSE", "held-out rel.",
                  "exposure", "ks", "n / roughness", "eta", "strongest correlation"]
        lines = []
        for r in rows["ball"]:
            width = "n" if "n" in r else "roughness"
            lines.append([r["model"], r["status"], fmt(r["fit_rmse"]), fmt(r["fit_relative"]),
                          fmt(r["heldout_rmse"]), fmt(r["heldout_relative"]),
                          _with_se(r, "exposure"), _with_se(r, "ks"), _with_se(r, width),
                          _with_se(r, "eta"), r.get("correlation", "")])
        parts += [markdown_table(header, lines),
                  "\n![fit and held-out errors](ball_errors.png)\n\n"
                  "![held-out photographs and predictions](ball_heldout.png)\n"]
    if rows["gray"]:
        parts.append("\n## The UW gray sphere\n\n")
        header = ["model", "status", "reason", "fit RMSE", "fit rel.", "exposure", "ks", "n"]
        lines = [[r["model"], r["status"], r["reason"], fmt(r["fit_rmse"]),
                  fmt(r["fit_relative"]), _with_se(r, "exposure"), _with_se(r, "ks"),
                  _with_se(r, "n")] for r in rows["gray"]]
        parts.append(markdown_table(header, lines))
        parts.append(_gray_verdict(rows["gray"]))
        profile = gray_profile(data_root)
        best = min(profile, key=lambda r: r["loss_over_lambert"])
        held = min(profile, key=lambda r: r["heldout_over_lambert"])
        better = sum(r["heldout_over_lambert"] < 1 for r in profile)
        parts += ["\nThe loss profile over `n` (best `exposure` and `ks >= 0` at each `n`, "
                  "by linear least squares on the ideal sphere; `lumo.real.gray_profile`): "
                  f"the lobe lowers the sum of squares by at most "
                  f"{100 * (1 - best['loss_over_lambert']):.2g}% of Lambert's (at n = "
                  f"{best['n']:.3g}, ks = {best['ks']:.2g}). Fitted to 11 lights and "
                  "predicting the 12th, in turn: the held-out sum of squares falls by "
                  f"at most {100 * (1 - held['heldout_over_lambert']):.2g}% of Lambert's "
                  f"(n = {held['n']:.3g}), and falls at {better} of the {len(profile)} "
                  "exponents.\n\n",
                  markdown_table(["n", "ks", "loss / Lambert's", "held-out loss / Lambert's"],
                                 [[f"{r['n']:.3g}", f"{r['ks']:.3g}",
                                   f"{r['loss_over_lambert']:.4f}",
                                   f"{r['heldout_over_lambert']:.4f}"] for r in profile])]
    if rows["measured"]:
        parts.append("\n## Measured materials (RGL-EPFL)\n\nRelative RMSE of each model's "
                     f"fit to a sphere of the material under {len(MEASURED_SETUPS)} light "
                     "and view directions (the measured render clamped at 0).\n\n")
        models = sorted({r["model"] for r in rows["measured"]}, reverse=True)
        table = {(r["material"], r["model"]): r for r in rows["measured"]}
        header = ["material"] + [f"{m} rel. RMSE" for m in models] + \
                 [f"{m} status" for m in models]
        lines = []
        for material in dict.fromkeys(r["material"] for r in rows["measured"]):
            cells = [table.get((material, m)) for m in models]
            lines.append([material] + [fmt(c["fit_relative"]) if c else "-" for c in cells]
                         + [c["status"] if c else "-" for c in cells])
        parts.append(markdown_table(header, lines))
        header = ["material", "model", "kd", "ks", "n / roughness", "eta", "fit RMSE"]
        lines = []
        for r in rows["measured"]:
            width = "n" if "n" in r else "roughness"
            lines.append([r["material"], r["model"], _with_se(r, "kd"), _with_se(r, "ks"),
                          _with_se(r, width), _with_se(r, "eta"), fmt(r["fit_rmse"])])
        parts += ["\nFitted values:\n\n", markdown_table(header, lines),
                  "\n![measured materials: relative RMSE](measured_errors.png)\n\n"
                  "![each material beside its fits, light 45 degrees from the camera]"
                  "(measured_images.png)\n"]
    if batch.failed:
        parts.append(f"\nFits that failed (see `batch/`): {', '.join(batch.failed)}\n")
    return "".join(parts)


def _gray_verdict(rows) -> str:
    """What the gray sphere's Blinn-Phong fit says about its lobe, from its diagnosis
    (`lumo.fitting.diagnose`: `n` is named unidentifiable where `ks` is 0 or within
    `ZERO_WITHIN` clustered standard errors of it)."""
    from lumo.fitting import ZERO_WITHIN

    phong = next((r for r in rows if r.get("ks") is not None and "n" in r), None)
    if phong is None:
        return ""
    ks, se = phong["ks"], phong.get("ks_se")
    if "n" in phong.get("unidentifiable", "").split():
        return (f"\nThe lobe: {phong['reason']}. The photographs do not show it, and its "
                "exponent is not reported.\n")
    if se is None:
        return ""
    return (f"\nThe lobe: ks = {ks:.3g} ± {se:.2g}, {ks / se:.1f} standard errors (clustered "
            f"over the lights) from 0, beyond the {ZERO_WITHIN:g} that would make `n` "
            f"unidentifiable: the photographs show a weak lobe, and its exponent is "
            f"{_with_se(phong, 'n')}.\n")


def _tone(image):
    """Linear values for display: clipped to [0, 1], gamma 2.2."""
    return np.clip(image, 0.0, 1.0) ** (1 / 2.2)


def figures(rows, per_light, cases, results, output, data_root) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if rows["ball"]:
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4))
        models = [r["model"] for r in rows["ball"]]
        x = np.arange(len(models))
        ax.bar(x - 0.2, [r["fit_relative"] for r in rows["ball"]], 0.4, label="fit lights")
        ax.bar(x + 0.2, [r["heldout_relative"] for r in rows["ball"]], 0.4,
               label="held-out lights")
        ax.set_xticks(x, models, rotation=30, ha="right")
        ax.set_ylabel("relative RMSE")
        ax.set_title("DiLiGenT ball: error per model")
        ax.legend()
        from lumo.photometric import load_set

        data = load_set(pathlib.Path(data_root) / "diligent_ball")
        for label, (held, errors) in per_light.items():
            angle = np.degrees(np.arccos(np.clip(data.directions[held, 2], -1, 1)))
            order = np.argsort(angle)
            bx.plot(angle[order], np.asarray(errors)[order], ".-", label=label, alpha=0.8)
        bx.set_xlabel("held-out light's angle from the camera (degrees)")
        bx.set_ylabel("RMSE")
        bx.set_title("held-out error per light")
        bx.legend(fontsize=7)
        fig.tight_layout()
        written.append(output / "ball_errors.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
        written.append(_ball_images(rows, cases, results, output, data_root, plt))
    if rows["measured"]:
        models = sorted({r["model"] for r in rows["measured"]}, reverse=True)
        materials = list(dict.fromkeys(r["material"] for r in rows["measured"]))
        table = {(r["material"], r["model"]): r["fit_relative"] for r in rows["measured"]}
        fig, ax = plt.subplots(figsize=(9, 4))
        x = np.arange(len(materials))
        w = 0.8 / len(models)
        for k, model in enumerate(models):
            ax.bar(x + (k - (len(models) - 1) / 2) * w,
                   [table.get((m, model), np.nan) for m in materials], w, label=model)
        ax.set_xticks(x, materials, rotation=30, ha="right")
        ax.set_ylabel("relative RMSE")
        ax.set_yscale("log")
        ax.set_title("measured materials: fit error per model")
        ax.legend()
        fig.tight_layout()
        written.append(output / "measured_errors.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
        written.append(_measured_images(rows, cases, results, output, plt))
    return written


def _measured_images(rows, cases, results, output, plt, target: int = 1) -> pathlib.Path:
    """Each material's reference sphere beside each model's fit, under one set-up."""
    from lumo.fitting import Problem

    models = sorted({r["model"] for r in rows["measured"]}, reverse=True)
    materials = list(dict.fromkeys(r["material"] for r in rows["measured"]))
    fig, axes = plt.subplots(len(materials), 1 + len(models),
                             figsize=(1.8 * (1 + len(models)), 1.8 * len(materials)),
                             squeeze=False)
    for row, material in enumerate(materials):
        reference = None
        for col, model in enumerate(models, start=1):
            name = f"real_measured/{material}_{model}"
            if name not in results:
                continue
            spec = cases[name].spec
            values = results[name]["parameters"]
            parameters = tuple(dataclasses.replace(p, init=_clip(values[p.name]["value"],
                                                                 p.bounds))
                               for p in spec.parameters)
            problem = Problem(spec.replace(targets=(spec.targets[target],),
                                           parameters=parameters))
            reference = problem.targets[0]
            scale = max(float(np.percentile(reference, 99)), 1e-6)
            axes[row][col].imshow(_tone(problem.renderer.render(problem.x_init)[0] / scale))
        if reference is not None:
            scale = max(float(np.percentile(reference, 99)), 1e-6)
            axes[row][0].imshow(_tone(reference / scale))
        axes[row][0].set_ylabel(material, fontsize=7)
    return _save_grid(fig, axes, ["measured"] + models, output / "measured_images.png", plt)


def _save_grid(fig, axes, titles, path, plt) -> pathlib.Path:
    """An image grid without ticks, the titles over its first row, saved as PNG."""
    for row in axes:
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    for ax, title in zip(axes[0], titles, strict=True):
        ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _ball_images(rows, cases, results, output, data_root, plt) -> pathlib.Path:
    """Two held-out photographs and each model's prediction of them."""
    from lumo.fitting import Problem

    spec0 = cases["real_ball/" + rows["ball"][0]["model"]].spec
    heldout, held = heldout_spec(spec0, data_root)
    # The held-out light nearest the camera and the one farthest from it.
    z = [t.set["light_z"] for t in heldout.targets]
    picks = [int(np.argmax(z)), int(np.argmin(z))]
    columns = ["photograph"] + [r["model"] for r in rows["ball"]]
    fig, axes = plt.subplots(len(picks), len(columns), figsize=(2.1 * len(columns), 4.6),
                             squeeze=False)
    renders = {}
    for r in rows["ball"]:
        case = cases["real_ball/" + r["model"]]
        values = results["real_ball/" + r["model"]]["parameters"]
        parameters = tuple(dataclasses.replace(p, init=_clip(values[p.name]["value"],
                                                             p.bounds))
                           for p in case.spec.parameters)
        spec, _ = heldout_spec(case.spec, data_root)
        spec = spec.replace(targets=tuple(spec.targets[i] for i in picks),
                            parameters=parameters)
        problem = Problem(spec)
        renders[r["model"]] = (problem.renderer.render(problem.x_init), problem.targets)
    targets = next(iter(renders.values()))[1]
    scale = float(np.percentile(targets[targets > 0], 99.5))
    for row, i in enumerate(picks):
        axes[row][0].imshow(_tone(targets[row] / scale))
        axes[row][0].set_ylabel(f"light {held[i] + 1}")
        for col, r in enumerate(rows["ball"], start=1):
            axes[row][col].imshow(_tone(renders[r["model"]][0][row] / scale))
    return _save_grid(fig, axes, columns, output / "ball_heldout.png", plt)


# --------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", default="results/real", help="report folder "
                   "(default: results/real; the fits go to OUTPUT/batch)")
    p.add_argument("--data", default=str(DEFAULT_DATA),
                   help="the real data (default: ../shared/data from the repository)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--force", action="store_true", help="run finished fits again")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--write-fits", action="store_true",
                   help="regenerate fits/real_*.toml from the data, and run nothing")


def run_cli(args) -> int:
    if args.write_fits:
        check_data(args.data)
        for path in write_fits(args.data):
            print(f"wrote {path}")
        return 0
    for path in run(args.output, data_root=args.data, workers=args.workers,
                    force=args.force, quiet=args.quiet):
        print(f"wrote {path}")
    return 0


def add_parser(commands) -> None:
    """Add `lumo real` to the `lumo` command's subparsers."""
    p = commands.add_parser("real", help="fit the real data (ball, gray sphere, measured "
                                         "materials) and write the report")
    add_arguments(p)
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.set_defaults(run=run_cli)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lumo.real",
                                     description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    args = parser.parse_args(argv)
    from lumo.errors import LumoError

    try:
        return run_cli(args)
    except LumoError as exc:
        if args.debug:
            raise
        print(f"lumo: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
