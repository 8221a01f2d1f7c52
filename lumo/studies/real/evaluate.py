"""How well the fitted models render the photographs: image errors over the fitted
pixels, the ball's held-out lights (`heldout_spec`), and the gray sphere's loss profile
over the Blinn-Phong exponent (`gray_profile`)."""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

from lumo.fitting.predict import ImageError, spec_error
from lumo.studies.real.data import DEFAULT_DATA, ball_lights, light_direction, light_set

# The fit's and the held-out lights' errors are `lumo predict`'s: the same targets read
# and masked as the fit reads them, the same measure (`ImageError`).
ImageFit = ImageError


def image_error(spec, values: dict[str, Any], *, chunk: int = 20) -> ImageError:
    """The RMSE of the render at `values` against the targets of `spec` over their
    fitted pixels (the masks, less clipped pixels), by chunks of `chunk` targets:
    `lumo.fitting.predict.spec_error`, the path of `lumo predict`."""
    return spec_error(spec, values, chunk=chunk)


def heldout_spec(case_spec, data_root=DEFAULT_DATA):
    """The ball case's fit with its targets replaced by the held-out lights (and
    without the fit lights' own parameters: a held-out light is as calibrated).

    Returns:
        The spec and the held-out lights (0-based indices).
    """
    from lumo.fitting.photometric import load_set
    from lumo.fitting.spec import TargetSpec

    data = load_set(pathlib.Path(data_root) / "diligent_ball")
    _, held = ball_lights(len(data))
    targets = tuple(TargetSpec(image=data.images[i], mask=data.mask,
                               set=light_set(data.directions[i])) for i in held)
    return case_spec.replace(targets=targets, parameters=tuple(
        p for p in case_spec.parameters if p.target is None)), held


# --------------------------------------------------------------------------------------
# The gray sphere's loss profile
# --------------------------------------------------------------------------------------


def _gray_pixels(data_root):
    """Per light of the gray sphere: the valid pixels' values (mean of the channels),
    `max(N.L, 0)` and the Blinn-Phong lobe's base `max(N.H, 0)` (0 where `N.L <= 0`),
    on the ideal sphere's normals from the mask (`N.z > 0`), under the lights the mirror
    ball gives (as in `fits/real_gray.toml`)."""
    from lumo.fitting.photometric import load_set, mirror_ball_lights, sphere_from_mask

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


def gray_lights(row: dict[str, Any], data_root=DEFAULT_DATA) -> list[dict[str, float]]:
    """Per light of the gray sphere, the angles in degrees between its directions:
    `lights.txt`'s and the mirror ball's (`mirror_ball_lights`), and the direction
    fitted from its photograph (the row's `theta_i`, `phi_i`: `light.theta`,
    `light.phi`) against each."""
    from lumo.fitting.photometric import angle_between, load_set, mirror_ball_lights

    folder = pathlib.Path(data_root) / "uw_spheres"
    given = load_set(folder / "gray").directions
    given = given / np.linalg.norm(given, axis=1, keepdims=True)
    ball = mirror_ball_lights(load_set(folder / "chrome"))
    out = []
    for i in range(len(given)):
        fitted = light_direction(row[f"theta_{i}"], row[f"phi_{i}"])
        out.append({"light": i + 1, "lights_txt_vs_ball": float(angle_between(given[i], ball[i])),
                    "fitted_vs_ball": float(angle_between(fitted, ball[i])),
                    "fitted_vs_lights_txt": float(angle_between(fitted, given[i]))})
    return out
