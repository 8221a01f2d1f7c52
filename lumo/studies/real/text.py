"""The real-data report's text: `report.md` (`report_text`) and the CSV tables
(`write_table`), from the rows `lumo.studies.real.run` gathers."""

from __future__ import annotations

import pathlib

from lumo.io import write_text
from lumo.studies.real.data import BALL_STRIDE, MEASURED_SETUPS, ball_lights, light_direction
from lumo.studies.real.evaluate import gray_lights, gray_profile
from lumo.studies.report import csv_text, fmt, markdown_table, readable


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
    # `lumo report`'s rule: the value to its standard error's digits, and no bare ± for
    # a fit that stopped short (`se_meaningful`, from the result's own check).
    return readable(value, se, meaningful=row.get("se_meaningful", True))


def write_table(rows, path) -> pathlib.Path:
    """The rows as a CSV file at `path`."""
    return write_text(path, csv_text(rows))


def report_text(rows, batch, data_root) -> str:
    """`report.md`: the rows of each suite (`ball`, `gray`, `measured`) as tables, with
    the gray sphere's loss profile and the fits of `batch` that failed."""
    parts = ["# lumo on real data\n\n",
             "Written by `lumo real` from the fits of `fits/real_ball.toml`, "
             "`fits/real_gray.toml` and `fits/real_measured.toml`, run by `lumo batch` "
             f"(results in `batch/`). Data: `{data_root}`.\n\n",
             "Errors: RMSE over the fitted pixels (inside the mask, clipped pixels left "
             "out) in the images' units (normalised by light intensity, 1 = the depth's "
             "maximum), and the relative RMSE (RMSE over the targets' RMS value). "
             "Values are ± one standard error, clustered by target (the sandwich "
             "covariance over the fit's photographs or renders, `lumo.fitting.uncertainty`): the "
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
        parts += [markdown_table(header, lines), _ball_refined_text(rows["ball"], data_root),
                  "\n![fit and held-out errors](ball_errors.png)\n\n"
                  "![held-out photographs and predictions](ball_heldout.png)\n"]
    if rows["gray"]:
        parts.append("\n## The UW gray sphere\n\n")
        header = ["model", "status", "reason", "fit RMSE", "fit rel.", "exposure", "ks", "n",
                  "± from"]
        lines = [[r["model"], r["status"], r["reason"], fmt(r["fit_rmse"]),
                  fmt(r["fit_relative"]), _with_se(r, "exposure"), _with_se(r, "ks"),
                  _with_se(r, "n"), r.get("covariance", "")] for r in rows["gray"]]
        parts.append(markdown_table(header, lines))
        if any(r.get("covariance") != "clustered by targets" for r in rows["gray"]):
            parts.append("\nA fit with as many parameters as photographs or more (each "
                         "light's direction fitted) has too few photographs to cluster by: "
                         "its ± are clustered by pixel, which counts the misfit of "
                         "neighbouring pixels as independent, and are too small.\n")
        parts.append(gray_verdict(rows["gray"]))
        parts.append(_gray_lights_text(rows["gray"], data_root))
        profile = gray_profile(data_root)
        best = min(profile, key=lambda r: r["loss_over_lambert"])
        held_out = min(profile, key=lambda r: r["heldout_over_lambert"])
        better = sum(r["heldout_over_lambert"] < 1 for r in profile)
        parts += ["\nThe loss profile over `n` (best `exposure` and `ks >= 0` at each `n`, "
                  "by linear least squares on the ideal sphere; `lumo.studies.real.gray_profile`): "
                  f"the lobe lowers the sum of squares by at most "
                  f"{100 * (1 - best['loss_over_lambert']):.2g}% of Lambert's (at n = "
                  f"{best['n']:.3g}, ks = {best['ks']:.2g}). Fitted to 11 lights and "
                  "predicting the 12th, in turn: the held-out sum of squares falls by "
                  f"at most {100 * (1 - held_out['heldout_over_lambert']):.2g}% of Lambert's "
                  f"(n = {held_out['n']:.3g}), and falls at {better} of the {len(profile)} "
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
    short = [(suite, r) for suite in ("ball", "gray", "measured") for r in rows[suite]
             if not r.get("se_meaningful", True)]
    if short:
        parts.append("\nStandard errors not meaningful (marked so above; the CSV files keep "
                     "the numbers):\n\n")
        parts += [f"- {suite} {' '.join(str(r[k]) for k in ('material', 'model') if k in r)}: "
                  f"{r.get('se_caveat') or 'the fit stopped short of a minimum'}\n"
                  for suite, r in short]
    if batch.failed:
        parts.append(f"\nFits that failed (see `batch/`): {', '.join(batch.failed)}\n")
    return "".join(parts)


def _ball_refined_text(rows, data_root) -> str:
    """What refining the ball's fit lights (`cooktorrance_own_intensities`,
    `cooktorrance_own_directions`) did to Cook-Torrance's fit and held-out errors."""
    import numpy as np

    from lumo.fitting.photometric import angle_between, load_set

    by_model = {r["model"]: r for r in rows}
    plain = by_model.get("cooktorrance")
    gains, turned = (by_model.get(f"cooktorrance_own_{k}") for k in ("intensities", "directions"))
    if plain is None or gains is None or turned is None:
        return ""
    gain = np.array([v for k, v in gains.items()
                     if k.startswith("gain_") and not k.endswith("_se")])
    data = load_set(pathlib.Path(data_root) / "diligent_ball")
    fit, _ = ball_lights(len(data))
    moved = []
    for k, i in enumerate(fit):
        fitted = light_direction(turned[f"theta_{k}"], turned[f"phi_{k}"])
        calibrated = data.directions[i] / np.linalg.norm(data.directions[i])
        moved.append(float(angle_between(fitted, calibrated)))

    def errors(r):
        return f"{r['fit_relative']:.4g} / {r['heldout_relative']:.4g}"

    return (f"\nThe fit lights refined with Cook-Torrance (relative RMSE fit / held out; "
            f"the held-out lights as calibrated): as calibrated {errors(plain)}; each fit "
            f"light's intensity fitted (a gain, the first light's fixed) {errors(gains)}, "
            f"the gains {gain.min():.4g} to {gain.max():.4g}; each one's direction fitted "
            f"{errors(turned)}, the directions {min(moved):.2f} to {max(moved):.2f} "
            "degrees from the calibration. A refined light fits its own photograph better; "
            "only a change that holds for the lights not fitted lowers the held-out "
            "error.\n")


def _gray_lights_text(rows, data_root) -> str:
    """The gray sphere's light directions fitted from its own photographs
    (`lambert_own_lights`) against the mirror ball's and `lights.txt`, per light."""
    import numpy as np

    own = next((r for r in rows if r["model"] == "lambert_own_lights"), None)
    if own is None:
        return ""
    lights = gray_lights(own, data_root)
    ball = np.array([r["fitted_vs_ball"] for r in lights])
    given = np.array([r["lights_txt_vs_ball"] for r in lights])
    return (f"\nThe light directions from the photographs (`lambert_own_lights`: Lambert, "
            "each light's `theta` and `phi` fitted with the exposure, started at "
            f"`lights.txt`): {ball.min():.2g} to {ball.max():.2g} degrees from the mirror "
            f"ball's (median {np.median(ball):.2g}), where `lights.txt` is {given.min():.2g} "
            f"to {given.max():.2g} (median {np.median(given):.2g}). Degrees between "
            "directions, per light:\n\n" + markdown_table(
                ["light", "lights.txt vs ball", "fitted vs ball", "fitted vs lights.txt"],
                [[str(r["light"]), f"{r['lights_txt_vs_ball']:.2f}", f"{r['fitted_vs_ball']:.2f}",
                  f"{r['fitted_vs_lights_txt']:.2f}"] for r in lights]))


def gray_verdict(rows) -> str:
    """What the gray sphere's Blinn-Phong fit says about its lobe, from its diagnosis
    (`lumo.fitting.diagnosis.diagnose`: `n` is named unidentifiable where `ks` is 0 or within
    `ZERO_WITHIN` clustered standard errors of it)."""
    from lumo.fitting.diagnosis import ZERO_WITHIN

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
