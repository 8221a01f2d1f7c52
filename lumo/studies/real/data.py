"""The real data and the fit files made from it.

The datasets (`diligent_ball`, `uw_spheres/gray`, `rgl_measured` under the data
folder), `check_data` that they are there, and the generation of `fits/real_ball.toml`,
`fits/real_gray.toml` and `fits/real_measured.toml` (`ball_suite`, `gray_suite`,
`measured_suite`, written by `write_fits`; `lumo real --write-fits`). The files are
written by tomlkit, every float rounded to 6 significant digits, under a comment that
says what they hold.
"""

from __future__ import annotations

import os
import pathlib
from importlib import resources
from numbers import Integral, Real
from typing import Any

import numpy as np

from lumo.errors import SpecError
from lumo.io import write_text

# The source checkout this module lies in: lumo/studies/real/data.py, three folders down.
CHECKOUT = pathlib.Path(__file__).resolve().parents[3]


def checkout_data() -> pathlib.Path:
    """The default data folder: `../shared/data` beside the source checkout this module
    lies in (the folder holding `lumo/` and `fits/`). An installed lumo has no checkout
    around it: `lumo real --data` (`data_root`) names the data there."""
    return CHECKOUT.parent / "shared" / "data"


DEFAULT_DATA = checkout_data()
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

EXPOSURE = {"key": "light.irradiance.value", "init": 0.5, "bounds": [0.001, 100.0],
            "transform": "log"}
KS = {"key": "mat.ks", "init": 0.05, "bounds": [0.0, 100.0]}
N = {"key": "mat.n", "init": 200.0, "bounds": [1.0, 100000.0], "transform": "log"}
ROUGHNESS = {"key": "mat.roughness", "init": 0.1, "bounds": [0.001, 1.0], "transform": "log"}
ETA = {"key": "mat.eta", "init": 1.5, "bounds": [1.01, 4.0], "transform": "bounded"}
SOLVER = {"method": "lm", "max_steps": 60, "rtol": 1e-6, "atol": 1e-8}
PHONG_SCENE = "../scenes/photometric_phong.xml"
COOKTORRANCE_SCENE = "../scenes/photometric_cooktorrance.xml"


def check_data(data_root=DEFAULT_DATA) -> None:
    """Raise a `SpecError` naming what is missing unless the real data is there."""
    data_root = pathlib.Path(data_root)
    for folder in ("diligent_ball", "uw_spheres/gray", "rgl_measured"):
        if not (data_root / folder).is_dir():
            raise SpecError(f"the real data is absent: no {data_root / folder} (the "
                            f"project's shared data, ../shared/data from the repository)")


def fit_files() -> list[pathlib.Path]:
    """`fits/real_*.toml`, as installed (`lumo.fits`)."""
    return [pathlib.Path(str(resources.files("lumo.fits") / name)) for name in FITS]


def ball_lights(count: int = 96) -> tuple[list[int], list[int]]:
    """The ball's fit lights and held-out lights (0-based indices)."""
    fit = list(range(0, count, BALL_STRIDE))
    return fit, [i for i in range(count) if i not in fit]


def light_direction(theta: float, phi: float) -> np.ndarray:
    """The unit direction toward a light whose `light.theta` and `light.phi` (degrees,
    `lumo.render.values.DIRECTION`) are `theta`, `phi`: `direction_angles`' inverse."""
    t, f = np.radians(theta), np.radians(phi)
    return np.array([np.sin(t) * np.cos(f), np.sin(t) * np.sin(f), np.cos(t)])


def _direction(k: int, direction) -> dict[str, dict]:
    """Target `k`'s own `theta_k` and `phi_k` (its light's direction), started at
    `direction`."""
    from lumo.render.values import direction_angles

    theta, phi = direction_angles(direction)
    return {f"theta_{k}": {"key": "light.theta", "init": theta, "bounds": [-180.0, 180.0],
                           "transform": "identity"},
            f"phi_{k}": {"key": "light.phi", "init": phi, "bounds": [-360.0, 360.0],
                         "transform": "identity"}}


def light_set(direction) -> dict[str, float]:
    """The `$light_*` scene values of a direction toward the light (normalised)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    return {"light_x": float(d[0]), "light_y": float(d[1]), "light_z": float(d[2])}


def lambert_colour(data, lights) -> np.ndarray:
    """The Lambertian albedo (RGB) of a photometric set over `lights`, on its
    ground-truth normals (else the ideal sphere's from the mask)."""
    from lumo.fitting.photometric import lambert_albedo, sphere_from_mask

    mask = data.object_mask()
    normals = data.normals if data.normals is not None \
        else sphere_from_mask(mask).normals(*mask.shape)
    return lambert_albedo(data, lights, normals, mask & (normals[..., 2] > 0))


# --------------------------------------------------------------------------------------
# The fit files
# --------------------------------------------------------------------------------------


def _rounded(value):
    """`value` with every float rounded to 6 significant digits (and NumPy scalars and
    tuples made the Python values TOML writes)."""
    if isinstance(value, bool | str):
        return value
    if isinstance(value, Integral):
        return int(value)
    if isinstance(value, Real):
        return float(f"{float(value):.6g}")
    if isinstance(value, list | tuple):
        return [_rounded(v) for v in value]
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    raise TypeError(type(value))


def _toml(comment: str, document: dict, target_notes=()) -> str:
    """A fit file: the comment, then the document as TOML, each of its `targets` under
    its note (`# light 7`)."""
    import tomlkit

    def styled(value, inline: bool):
        # Tables inside an array of tables are inline where they hold no table.
        if isinstance(value, dict):
            flat = not any(isinstance(v, dict) or _tables(v) for v in value.values())
            out = tomlkit.inline_table() if inline and flat else tomlkit.table()
            for key, v in value.items():
                out.add(key, styled(v, inline))
            return out
        if _tables(value):
            array = tomlkit.aot()
            for item in value:
                array.append(styled(item, True))
            return array
        return value

    doc = tomlkit.document()
    for key, value in _rounded(document).items():
        doc.add(key, styled(value, False))
    for note, target in zip(target_notes, doc.get("targets", []), strict=False):
        target.comment(note)
    return comment + tomlkit.dumps(doc)


def _tables(value) -> bool:
    """Whether `value` is a non-empty list of tables (an array of tables)."""
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _photometric_suite(data, folder, name: str, lights, cases, fits_dir, extra_set: dict,
                       render: dict, directions=None) -> dict:
    """A suite of fits to the photographs of `data`, read from `folder` as given (not
    resolved: the fit files name `../shared/...` even where that is a symlink), under
    the set's light directions or `directions` (lights, 3)."""
    from lumo.fitting.photometric import sphere_from_mask, sphere_from_normals

    directions = data.directions if directions is None else directions
    mask = data.object_mask()
    height, width = mask.shape
    sphere = sphere_from_normals(data.normals) if data.normals is not None \
        else sphere_from_mask(mask)
    scene_set = {k: (round(v, 4) if isinstance(v, float) else v)
                 for k, v in sphere.scene_values(width, height).items()}
    scene_set.update(extra_set)
    return {"suite": {"name": name, "cases": cases},
            "scene": {"file": PHONG_SCENE, "set": scene_set}, "solver": SOLVER,
            "render": render, "targets": _targets(data, folder, lights, fits_dir, directions)}


def _targets(data, folder, lights, fits_dir, directions) -> list[dict]:
    """The `[[targets]]` of the photographs `lights` of `data` (in `folder`, named
    relative to `fits_dir`) under `directions` (lights, 3)."""
    return [{"image": os.path.relpath(folder / data.images[i].name, fits_dir),
             "mask": os.path.relpath(folder / data.mask.name, fits_dir),
             "set": light_set(directions[i])} for i in lights]


def ball_suite(data_root, fits_dir) -> str:
    """`fits/real_ball.toml`: Lambert, Phong and Cook-Torrance fitted to the DiLiGenT
    ball's fit lights (`ball_lights`)."""
    from lumo.fitting.photometric import load_set

    folder = pathlib.Path(data_root) / "diligent_ball"
    data = load_set(folder)
    fit, _ = ball_lights(len(data))
    albedo = lambert_colour(data, fit)
    # The Phong scene's $names that Cook-Torrance lacks are set per case.
    cases: list[dict[str, Any]] = [
        {"name": "lambert",
         "scene": {"set": {"ks": 0.0, "lobe": "half", "normalization": "lecture"}},
         "parameters": {"exposure": dict(EXPOSURE, init=0.2)}}]
    for lobe in ("half", "mirror"):
        for normalization in ("lecture", "energy"):
            exposure = dict(EXPOSURE, init=0.2 if normalization == "lecture" else 0.6)
            cases.append({"name": f"phong_{lobe}_{normalization}",
                          "scene": {"set": {"lobe": lobe, "normalization": normalization}},
                          "parameters": {"exposure": exposure, "ks": KS, "n": N}})
    cases.append({"name": "cooktorrance",
                  "scene": {"file": COOKTORRANCE_SCENE,
                            "set": {"convention": "modern", "eta": 1.5}},
                  "parameters": {"exposure": dict(EXPOSURE, init=0.6), "ks": KS,
                                 "roughness": ROUGHNESS}})
    # The same with eta fitted too: it shows why the case above fixes it (ks and eta
    # trade off, their correlation within 1e-6 of -1).
    cases.append({"name": "cooktorrance_eta",
                  "scene": {"file": COOKTORRANCE_SCENE, "set": {"convention": "modern"}},
                  "parameters": {"exposure": dict(EXPOSURE, init=0.6), "ks": KS,
                                 "roughness": ROUGHNESS, "eta": dict(ETA, init=2.0)}})
    # Cook-Torrance with the fit lights refined: each one's intensity (a gain on its
    # image, the first light's fixed at 1: the exposure is the common scale), or its
    # direction; the held-out lights stay as calibrated.
    targets = _targets(data, folder, fit, pathlib.Path(fits_dir), data.directions)
    gains = [dict(target, parameters={f"gain_{k}": {
        "key": "integrator.exposure", "init": 1.0, "bounds": [0.5, 2.0],
        "transform": "bounded"}}) if k else target for k, target in enumerate(targets)]
    turned = [dict(target, parameters=_direction(k, data.directions[i]))
              for k, (i, target) in enumerate(zip(fit, targets, strict=True))]
    plain = next(case for case in cases if case["name"] == "cooktorrance")
    for name, refined in (("cooktorrance_own_intensities", gains),
                          ("cooktorrance_own_directions", turned)):
        cases.append({"name": name, "scene": plain["scene"], "parameters": plain["parameters"],
                      "targets": refined})
    comment = (
        "# The DiLiGenT ball (../shared/data/diligent_ball), real 16-bit photographs under\n"
        "# 96 calibrated lights: each model fitted on every sixth light (16), the other 80\n"
        "# held out (`lumo real` predicts them). Generated by `lumo real --write-fits` from\n"
        "# the data: the sphere's centre and radius (pixels) from the ground-truth normals,\n"
        "# kd the chromaticity of the Lambertian albedo over the fit lights (largest\n"
        "# channel 1), the light directions from light_directions.txt; the PNG targets are\n"
        "# divided by their light_intensities.txt row and their clipped pixels left out\n"
        "# (lumo.fitting.photometric). `exposure`, the light's irradiance, is the images'\n"
        "# unknown scale. The last two cases refine the fit lights' intensities (a gain\n"
        "# per light, the first one's fixed) or directions (light.theta, light.phi) with\n"
        "# Cook-Torrance. Run: lumo batch fits/real_ball.toml\n\n")
    return _toml(comment, _photometric_suite(
        data, folder, "real_ball", fit, cases, pathlib.Path(fits_dir),
        {"kd": [round(float(a), 4) for a in albedo / albedo.max()]},
        {"spp": 4, "seed": 0}), [f"light {i + 1}" for i in fit])


def gray_suite(data_root, fits_dir) -> str:
    """`fits/real_gray.toml`: Lambert and Blinn-Phong fitted to the UW gray sphere under
    the lights its mirror ball gives."""
    from lumo.fitting.photometric import load_set, mirror_ball_lights

    folder = pathlib.Path(data_root) / "uw_spheres" / "gray"
    data = load_set(folder)
    lights = mirror_ball_lights(load_set(folder.parent / "chrome"))
    lambert = {"scene": {"set": {"ks": 0.0}},
               "parameters": {"exposure": dict(EXPOSURE, init=0.7)}}
    # The same under lights.txt, and with each light's direction fitted from its own
    # photograph, started at lights.txt (no mirror ball).
    given = _targets(data, folder, range(len(data)), pathlib.Path(fits_dir), data.directions)
    own = [dict(target, parameters=_direction(i, data.directions[i]))
           for i, target in enumerate(given)]
    cases = [{"name": "lambert", **lambert},
             {"name": "lambert_lights_txt", **lambert, "targets": given},
             {"name": "lambert_own_lights", **lambert, "targets": own},
             {"name": "phong_half_lecture",
              "scene": {"set": {"lobe": "half", "normalization": "lecture"}},
              "parameters": {"exposure": dict(EXPOSURE, init=0.7),
                             "ks": dict(KS, init=0.1), "n": dict(N, init=50.0)}}]
    comment = (
        "# The UW gray sphere (../shared/data/uw_spheres/gray), real 8-bit photographs under\n"
        "# 12 lights of unknown (equal) intensity: Lambert and Blinn-Phong fitted on all 12.\n"
        "# The light directions are calibrated from the mirror ball photographed under the\n"
        "# same lights (uw_spheres/chrome, lumo.fitting.photometric.mirror_ball_lights):\n"
        "# lights.txt disagrees with it by 1.2 to 8.5 degrees, and the gray sphere's own\n"
        "# shading sides with the ball. Lambert is fitted under lights.txt too, and with\n"
        "# each light's direction (light.theta, light.phi) fitted from its photograph,\n"
        "# started at lights.txt. Generated by `lumo real --write-fits`: the sphere's\n"
        "# centre and radius from the mask. Run: lumo batch fits/real_gray.toml\n\n")
    return _toml(comment, _photometric_suite(
        data, folder, "real_gray", range(len(data)), cases, pathlib.Path(fits_dir),
        {"kd": [1.0, 1.0, 1.0]}, {"spp": 2, "seed": 0}, directions=lights),
        [f"light {i + 1}" for i in range(len(data))])


def measured_suite() -> str:
    """`fits/real_measured.toml`: Blinn-Phong and Cook-Torrance fitted to a sphere of
    each measured material (`MATERIALS`) under `MEASURED_SETUPS`."""
    from lumo.fitting.photometric import Sphere

    res = MEASURED_RESOLUTION
    scene_set = Sphere(res / 2, res / 2, 0.45 * res).scene_values(res, res)
    kd = {"key": "mat.kd", "init": [0.3, 0.3, 0.3], "bounds": [0.0, 1.0]}
    models = {
        "phong": ({"file": PHONG_SCENE, "set": {"lobe": "half", "normalization": "energy"}},
                  {"kd": kd, "ks": dict(KS, init=0.2), "n": dict(N, init=50.0)}),
        "cooktorrance": ({"file": COOKTORRANCE_SCENE, "set": {"convention": "modern"}},
                         {"kd": kd, "ks": dict(KS, init=0.2), "roughness": ROUGHNESS,
                          "eta": ETA}),
    }
    cases = []
    for material in MATERIALS:
        for model, (scene, parameters) in models.items():
            targets = [{"reference": "../scenes/photometric_measured.xml",
                        "reference_set": {"material": material},
                        "set": {"view_angle": view, **light_set(light)}}
                       for view, light in MEASURED_SETUPS]
            cases.append({"name": material.removesuffix("_rgb") + "_" + model,
                          "scene": scene, "parameters": parameters, "targets": targets})
    comment = (
        "# The seven RGL-EPFL measured materials (../shared/data/rgl_measured): a sphere of\n"
        "# each, rendered by Mitsuba's `measured` plugin (scenes/photometric_measured.xml;\n"
        "# values below 0 clamped to 0) under six light and view directions, fitted by\n"
        "# Blinn-Phong (energy normalisation) and Cook-Torrance (modern, Beckmann), as Ngan,\n"
        "# Durand and Matusik (2005) compared analytic models with measured data. Generated\n"
        "# by `lumo real --write-fits`. Run: lumo batch fits/real_measured.toml\n\n")
    # The targets with the fit's own samples: the silhouette's partly covered pixels and
    # a highlight smaller than a pixel are sampled at the same points in both, so the
    # residual is the models' difference alone.
    return _toml(comment, {"suite": {"name": "real_measured", "cases": cases},
                           "scene": {"file": PHONG_SCENE, "set": scene_set},
                           "solver": SOLVER, "render": {"spp": 4, "seed": 0}})


def write_fits(data_root=DEFAULT_DATA, fits_dir=CHECKOUT / "fits") -> list[pathlib.Path]:
    """Write `fits/real_ball.toml`, `real_gray.toml` and `real_measured.toml` (the
    checkout's `fits/` unless `fits_dir` says otherwise)."""
    fits_dir = pathlib.Path(fits_dir)
    texts = {"real_ball.toml": ball_suite(data_root, fits_dir),
             "real_gray.toml": gray_suite(data_root, fits_dir),
             "real_measured.toml": measured_suite()}
    return [write_text(fits_dir / name, text) for name, text in texts.items()]
