"""Real data: the photographed ball, the gray sphere and the measured materials.

    lumo real [-o results/real] [--data ../shared/data] [--workers N]
    lumo real --write-fits        # regenerate fits/real_*.toml from the data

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
  angle to tell `eta` from `ks`; tests/fitting/test_cooktorrance_recovery.py shows the same
  trade-off with a front light), and Cook-Torrance with `eta` fitted too, which shows
  that trade-off on the photographs.
- **gray** (`../shared/data/uw_spheres/gray`, 12 lights, 8-bit, no intensities):
  Lambert and Blinn-Phong on all 12 lights, whose directions come from the mirror ball
  photographed under the same lights (`lumo.fitting.photometric.mirror_ball_lights`;
  the set's `lights.txt` is 1.2 to 8.5 degrees off). The sphere is nearly matte; the
  report adds the loss profile over `n` (`gray_profile`), fitted and predicting each
  light from the other 11, which shows how much the photographs say about the lobe.
  Lambert is fitted under `lights.txt` too, and with each light's direction fitted from
  its own photograph (`lambert_own_lights`), compared per light with the mirror ball's
  and `lights.txt` (`gray_lights`).
- **measured** (`../shared/data/rgl_measured`, 7 materials): a sphere of each material
  rendered by Mitsuba's `measured` plugin (values below 0 clamped to 0) under six
  light and view directions, fitted by Blinn-Phong (energy normalisation) and
  Cook-Torrance (`modern`, Beckmann) with `kd` (RGB), `ks` and the lobe's width (and
  `eta`).

Errors are RMSEs over the fitted pixels (valid, in the mask), in the normalised image
units, and relative RMSEs (over the targets' RMS value): `fit` over the fit lights,
`held out` over the others.

Modules:
    data: the datasets, `check_data`, and the fit files made from them (`write_fits`).
    evaluate: image errors, the ball's held-out lights, the gray sphere's profile.
    text: the report's text and tables (`report_text`, `write_table`).
    figures: the report's figures (`write_figures`).

`run`, here, runs the fits and writes the report.
"""

from __future__ import annotations

import json
import pathlib

from lumo.io import write_text
from lumo.studies.real.data import (
    BALL_STRIDE,
    DEFAULT_DATA,
    FITS,
    MATERIALS,
    MEASURED_SETUPS,
    ball_lights,
    ball_suite,
    check_data,
    checkout_data,
    fit_files,
    gray_suite,
    lambert_colour,
    light_set,
    measured_suite,
    write_fits,
)
from lumo.studies.real.evaluate import (
    ImageFit,
    gray_lights,
    gray_profile,
    heldout_spec,
    image_error,
)
from lumo.studies.real.figures import write_figures
from lumo.studies.real.text import gray_verdict, report_text, strongest_correlation, write_table
from lumo.studies.report import standard_errors_meaningful

__all__ = [
    "BALL_STRIDE",
    "DEFAULT_DATA",
    "FITS",
    "MATERIALS",
    "MEASURED_SETUPS",
    "ImageFit",
    "ball_lights",
    "ball_suite",
    "check_data",
    "checkout_data",
    "fit_files",
    "gray_lights",
    "gray_profile",
    "gray_suite",
    "gray_verdict",
    "heldout_spec",
    "image_error",
    "lambert_colour",
    "light_set",
    "measured_suite",
    "report_text",
    "run",
    "strongest_correlation",
    "write_figures",
    "write_fits",
    "write_table",
]

SUITES = {"real_ball": "ball", "real_gray": "gray", "real_measured": "measured"}


def run(output, *, data_root=DEFAULT_DATA, workers: int = 1, force: bool = False,
        quiet: bool = False, fits=None) -> list[pathlib.Path]:
    """Run the real-data fits (`lumo batch`, into `output/batch`) and write the report.

    Arguments:
        output: the report folder.
        data_root: the real data (default: `checkout_data()`).
        workers, force, quiet: as `lumo.batch.run_batch` takes them.
        fits: the fit files (default: the installed `fits/real_*.toml`).

    Returns:
        The files written.
    """
    from lumo.batch import FAILED, run_batch
    from lumo.fitting.suite import collect_cases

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
    rows: dict[str, list[dict[str, object]]] = {"ball": [], "gray": [], "measured": []}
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
        row["se_meaningful"], row["se_caveat"] = standard_errors_meaningful(result)
        uncertainty = result.get("uncertainty") or {}
        row["unidentifiable"] = " ".join(uncertainty.get("unidentifiable") or [])
        row["correlation"] = strongest_correlation(uncertainty)
        row["covariance"] = " by ".join(v for v in (uncertainty.get("covariance"),
                                                     uncertainty.get("clustered_by")) if v)
        rows[SUITES[suite]].append(row)
    written = [write_table(rows[k], output / f"{k}.csv") for k in rows if rows[k]]
    written += write_figures(rows, per_light, cases, results, output, data_root)
    written.append(write_text(output / "report.md", report_text(rows, batch, data_root)))
    return written
