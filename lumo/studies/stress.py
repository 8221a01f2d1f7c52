"""The stress matrix (`lumo stress`): fits at the edges of the models, each with a verdict.

A case (`StressCase`) is a fit definition (built here, as a fit file would be) with
known answers. Running it checks that the renders and Jacobians at the start and at the
truth are finite, fits, and judges the case's outcome (its `Verdict`):

- `pass`: the fit converged (`successful`) and every parameter is within the case's
  tolerance of its truth (relative; absolute where the truth is 0);
- `explained`: the fit ended with a status that says why it cannot give the answer
  (`unidentifiable`, `ill_conditioned`, `local_minimum`, `stalled`, `clipped_target`,
  `constant_target`), and the parameters it does not disclaim are within tolerance
  (`local_minimum`, `stalled` and the target statuses disclaim every parameter: the
  fit stopped away from the answer, or the targets are not what the model renders);
- `UNEXPLAINED`: anything else: `successful` with a wrong answer, a non-finite render
  or Jacobian, a fit that raised, or one that stopped without saying why.

The matrix (`cases(full=True)`): Phong exponents 1 to 1e5; Cook-Torrance roughness 1e-3
to 1 and eta 1 to 4 and from inside; `ks = 0`, `kd = 0`, `ks + kd = 1`; grazing and
back light, the light at the camera (the exact mirror direction at the centre), flipped
normals; Hall's eta (refraction through a sphere: total internal reflection and the
critical angle inside); and targets that are all black, clipped, half-float EXR, very
bright (pixels to 2e4), or constant. `cases(full=False)` is the reduced matrix the tests
run.

    results = run(cases(full=False), "out")    # writes out/stress.md and out/stress.csv
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
from collections.abc import Callable
from importlib import resources
from typing import Any

import numpy as np

EXPLAINING = ("unidentifiable", "ill_conditioned", "local_minimum", "misfit", "stalled",
              "clipped_target", "constant_target")
TARGET_STATUSES = ("clipped_target", "constant_target")


@dataclasses.dataclass(frozen=True)
class StressCase:
    """One fit of the matrix.

    Arguments:
        name: unique, e.g. `phong/n=1e4`.
        group: `parameters`, `geometry` or `targets`.
        fit: the fit definition, as parsed TOML (the scene's path absolute).
        tolerance: the largest error that counts as right.
        image: for targets that are not the model's own renders: the synthetic
            targets the fit would have had `(targets, height, width, 3)` ->
            `[(image, mask or None), ...]`, one per target, written as EXR files that
            the fit reads.
        half: write those images as 16-bit float EXR.
        note: what the case is about, for the report.
    """

    name: str
    group: str
    fit: dict[str, Any]
    tolerance: float = 1e-3
    image: Callable[[np.ndarray], list[tuple[np.ndarray, np.ndarray | None]]] | None = None
    half: bool = False
    note: str = ""


@dataclasses.dataclass(frozen=True)
class Verdict:
    """A case run and judged: its outcome (see the module doc), the fit's status and
    reason, the parameters' errors against their truths, and what the run took."""

    name: str
    group: str
    outcome: str  # pass | explained | UNEXPLAINED
    status: str
    reason: str
    error: float | None  # the largest error over the parameters the status keeps
    errors: dict[str, float]
    steps: int
    seconds: float
    finite: bool
    note: str = ""


# --------------------------------------------------------------------------------------
# The matrix
# --------------------------------------------------------------------------------------


def _scene(name: str) -> str:
    return str(resources.files("lumo.scenes") / name)


PHONG_LIGHTS = [{"light_x": 2, "light_y": 2, "light_z": 4},
                {"light_x": -3, "light_y": 1, "light_z": 3}]


def _phong(n=40.0, ks=0.4, kd="0.2, 0.3, 0.6", lights=PHONG_LIGHTS, resolution=24,
           extra_set=None, n_init=None, ks_init=None, max_steps=60):
    return {
        "scene": {"file": _scene("stress_phong.xml"),
                  "set": {"resolution": resolution, "kd": kd, **(extra_set or {})}},
        "targets": [{"synthetic": True, "set": dict(light)} for light in lights],
        "parameters": {
            "ks": {"key": "mat.ks", "init": ks_init if ks_init is not None else 0.2,
                   "bounds": [0.0, 1.0], "truth": ks},
            "n": {"key": "mat.n", "init": n_init if n_init is not None else 2.0 * n,
                  "bounds": [0.5, 3e5], "truth": n},
        },
        "solver": {"method": "lm", "max_steps": max_steps, "rtol": 1e-8, "atol": 1e-8},
        "render": {"spp": 4, "seed": 0},
    }


def _cooktorrance(fitted: dict[str, dict], roughness=0.2, eta=1.5, ks=0.6, resolution=24,
                  angles=(20, 100, 160)):
    return {
        "scene": {"file": _scene("cooktorrance_sphere.xml"),
                  "set": {"resolution": resolution, "roughness": roughness, "eta": eta,
                          "ks": ks}},
        "targets": [{"synthetic": True, "set": {"light_angle": a}} for a in angles],
        "parameters": fitted,
        "solver": {"method": "lm", "max_steps": 60, "rtol": 1e-8, "atol": 1e-8},
        "render": {"spp": 4, "seed": 0},
    }


def _hall(eta, init, bounds=(1.01, 3.0)):
    return {
        "scene": {"file": _scene("hall_sphere.xml"), "set": {"resolution": 24}},
        "targets": [{"synthetic": True}],
        # fold (eta = u inside the bounds): the sigmoid of `bounded` flattens near a
        # bound, and eta = 1.0001 sits 5e-5 of the range from it, where LM crawls.
        "parameters": {"eta": {"key": "glass.eta", "init": init, "bounds": list(bounds),
                               "truth": eta, "transform": "fold"}},
        # The tolerances of fits/hall_sphere_eta.toml: each step of eta is 24 renders'
        # worth of ray tree, and 1e-6 is well inside the case's tolerance.
        "solver": {"method": "lm", "max_steps": 40, "rtol": 1e-6, "atol": 1e-6},
        "render": {"spp": 1, "seed": 0},
    }


def _black(targets):
    return [(np.zeros_like(t), None) for t in targets]


def _constant(targets):
    return [(np.full_like(t, 0.5), None) for t in targets]


def _clipped(targets, masked=False):
    out = []
    for t in targets:
        level = np.float32(0.5 * t.max())
        mask = (t < level).all(axis=-1, keepdims=True).astype(np.float32) if masked else None
        out.append((np.minimum(t, level), mask))
    return out


def _as_is(targets):
    return [(t, None) for t in targets]


def _fmt(x: float) -> str:
    return f"{x:g}"


def cases(full: bool = True) -> list[StressCase]:
    """The stress matrix; `full=False` gives the reduced one the tests run (a few fits
    that cover each kind of outcome)."""
    out: list[StressCase] = []
    exponents = [1.0, 10.0, 100.0, 1e3, 1e4, 1e5] if full else [1e3]
    for n in exponents:
        out.append(StressCase(f"phong/n={_fmt(n)}", "parameters", _phong(n=n),
                              note="the highlight's exponent"))
    if full:
        out.append(StressCase("phong/n=10000, 64x64", "parameters", _phong(n=1e4, resolution=64),
                              note="the sharp highlight, resolved by more pixels"))
    out.append(StressCase("phong/ks=0", "parameters", _phong(ks=0.0),
                          note="no highlight: n has no effect"))
    if full:
        out.append(StressCase("phong/kd=0", "parameters", _phong(kd="0, 0, 0"),
                              note="no diffuse light"))
        out.append(StressCase("phong/ks+kd=1", "parameters", _phong(ks=0.5, kd="0.5, 0.5, 0.5"),
                              note="the energy shared between the lobes"))
        for m in [1e-3, 3e-3, 1e-2, 0.1, 0.5, 1.0]:
            fitted = {"ks": {"key": "mat.ks", "init": 0.3, "bounds": [0.0, 2.0], "truth": 0.6},
                      "roughness": {"key": "mat.roughness", "init": min(1.5 * m, 2.0),
                                    "bounds": [5e-4, 2.0], "truth": m}}
            out.append(StressCase(f"cooktorrance/roughness={_fmt(m)}", "parameters",
                                  _cooktorrance(fitted, roughness=m), note="the microfacet slope"))
        for eta, bounds in [(1.0, (1.0, 5.0)), (1.0001, (1.0, 5.0)), (1.33, (1.0, 5.0)),
                            (1.5, (1.0, 5.0)), (2.42, (1.0, 5.0)), (4.0, (1.0, 5.0)),
                            (0.75, (0.3, 0.99))]:
            init = 0.9 if eta < 1 else (1.3 if eta < 1.2 else min(1.3 * eta, 4.5))
            fitted = {"ks": {"key": "mat.ks", "init": 0.4, "bounds": [0.0, 2.0], "truth": 0.6},
                      "eta": {"key": "mat.eta", "init": init, "bounds": list(bounds),
                              "truth": eta}}
            out.append(StressCase(f"cooktorrance/eta={_fmt(eta)}", "parameters",
                                  _cooktorrance(fitted, roughness=0.2, eta=eta,
                                                angles=(20, 60, 100, 140, 160)),
                                  note="Fresnel" + (" from inside" if eta < 1 else "")))
        out.append(StressCase("cooktorrance/ks=0", "parameters", _cooktorrance(
            {"ks": {"key": "mat.ks", "init": 0.3, "bounds": [0.0, 2.0], "truth": 0.0},
             "roughness": {"key": "mat.roughness", "init": 0.3, "bounds": [5e-4, 2.0],
                           "truth": 0.2}}, ks=0.0), note="no highlight: roughness has no "
                                                         "effect"))
    # Geometry.
    out.append(StressCase("phong/flipped normals", "geometry",
                          _phong(extra_set={"flip_normals": True}),
                          note="the normals point inside: a one-sided BSDF is black"))
    if full:
        out.append(StressCase("phong/grazing light", "geometry",
                              _phong(lights=[{"light_x": 5, "light_y": 0, "light_z": 0.0},
                                             {"light_x": 0, "light_y": -5, "light_z": 0.05}]),
                              note="the light at 90 and 89.4 degrees from the view"))
        out.append(StressCase("phong/back light", "geometry",
                              _phong(lights=[{"light_x": 0.3, "light_y": 0.2, "light_z": -5}]),
                              note="wi = -wo at the centre: only the rim is lit"))
        out.append(StressCase("phong/light at the camera", "geometry",
                              _phong(lights=[{"light_x": 0, "light_y": 0, "light_z": 5},
                                             {"light_x": 0.5, "light_y": 0, "light_z": 5}]),
                              note="the exact mirror direction at the centre"))
        for eta in [1.0001, 1.33, 1.5, 2.42]:
            init = 1.05 if eta < 1.2 else 0.9 * eta
            bounds = (1.00001, 3.0)
            out.append(StressCase(f"hall/eta={_fmt(eta)}", "geometry", _hall(eta, init, bounds),
                                  tolerance=1e-3,
                                  note="refraction through a sphere: total internal reflection "
                                       "and the critical angle inside"))
    # Targets.
    out.append(StressCase("targets/all black", "targets", _phong(), image=_black,
                          note="a black image"))
    out.append(StressCase("targets/clipped", "targets", _phong(), image=_clipped,
                          note="the highlight clipped at half its peak"))
    if full:
        out.append(StressCase("targets/clipped, masked", "targets", _phong(),
                              image=lambda t: _clipped(t, masked=True),
                              note="the clipped pixels masked out"))
        out.append(StressCase("targets/half-float EXR", "targets", _phong(), image=_as_is,
                              half=True, tolerance=2e-2,
                              note="the targets stored as 16-bit floats"))
        out.append(StressCase("targets/bright HDR", "targets",
                              _phong(extra_set={"intensity": 25e4}), image=_as_is,
                              note="pixels up to 2e4"))
    out.append(StressCase("targets/constant", "targets", _phong(), image=_constant,
                          note="0.5 everywhere"))
    return out


# --------------------------------------------------------------------------------------
# Running a case
# --------------------------------------------------------------------------------------


def _write_targets(case: StressCase, directory: pathlib.Path) -> dict[str, Any]:
    """The fit definition with its synthetic targets replaced by EXR files."""
    from lumo.fitting.problem import Problem
    from lumo.fitting.spec import parse_spec
    from lumo.io import write_exr

    if case.image is None:
        raise ValueError(f"stress case '{case.name}' has no synthetic targets to write")
    problem = Problem(parse_spec(case.fit))
    fit = {**case.fit, "targets": []}
    directory.mkdir(parents=True, exist_ok=True)
    for i, (image, mask) in enumerate(case.image(problem.targets.astype(np.float32))):
        path = directory / f"target_{i}.exr"
        if case.half:
            _write_half_exr(path, image)
        else:
            write_exr(path, image)
        target = {"image": str(path), "set": case.fit["targets"][i].get("set", {})}
        if mask is not None:
            write_exr(directory / f"mask_{i}.exr", mask)
            target["mask"] = str(directory / f"mask_{i}.exr")
        fit["targets"].append(target)
    return fit


def _write_half_exr(path: pathlib.Path, image: np.ndarray) -> None:
    """An RGB EXR of 16-bit floats (written to a temporary name, then renamed)."""
    import os

    import OpenEXR

    channels = {c: np.ascontiguousarray(image[..., i].astype(np.float16))
                for i, c in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    tmp = path.with_name(f".{path.name}.tmp.exr")
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(tmp))
    os.replace(tmp, path)


def _finite(spec) -> bool:
    """Renders and Jacobians at the start and at the truth have no NaN or infinity."""
    from lumo.fitting.problem import Problem

    problem = Problem(spec)
    ok = bool(np.isfinite(problem.targets).all())
    for x in (problem.x_init, problem.x_truth):
        images, jacobian = problem.renderer.render_with_jacobian(x)
        ok &= bool(np.isfinite(images).all() and np.isfinite(jacobian).all())
    return ok


def _errors(result, truths: dict[str, Any]) -> dict[str, float]:
    """Per parameter, `max |x - truth| / |truth|` over its components, `|x - truth|`
    where the truth is 0."""
    out = {}
    for name, p in result.parameters.items():
        value, truth = np.atleast_1d(p["value"]), np.atleast_1d(truths[name])
        scale = np.where(truth != 0, np.abs(truth), 1.0)
        out[name] = float(np.max(np.abs(value - truth) / scale))
    return out


def run_case(case: StressCase, directory: pathlib.Path | None = None) -> Verdict:
    """Fit one case and judge it (see the module doc)."""
    import tempfile

    from lumo.fitting.run import fit
    from lumo.fitting.spec import parse_spec

    start = time.perf_counter()
    truths = {name: p["truth"] for name, p in case.fit["parameters"].items()}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            where = pathlib.Path(tmp) if directory is None else directory
            data = _write_targets(case, where) if case.image else case.fit
            spec = parse_spec(data)
            finite = _finite(spec)
            result = fit(spec)
    except Exception as exc:  # a case that raises is an outcome, not the end of the run
        return Verdict(case.name, case.group, "UNEXPLAINED", "error",
                       f"{type(exc).__name__}: {exc}", None, {}, 0,
                       time.perf_counter() - start, False, case.note)
    seconds = time.perf_counter() - start
    errors = _errors(result, truths)
    # What the diagnosis names has no standard error (`lumo.fitting.diagnosis.disclaim`).
    disclaimed = set((result.uncertainty or {}).get("unidentifiable", []))
    kept = {k: v for k, v in errors.items()
            if k not in disclaimed and not any(d.startswith(f"{k}[") for d in disclaimed)}
    if result.status in TARGET_STATUSES + ("local_minimum", "misfit", "stalled"):
        kept = {}
    error = max(kept.values()) if kept else None
    right = error is None or error <= case.tolerance
    if not finite or result.images is None or not np.isfinite(result.images).all():
        outcome, finite = "UNEXPLAINED", False
    elif result.status == "successful":
        outcome = "pass" if right else "UNEXPLAINED"
    elif result.status in EXPLAINING:
        outcome = "explained" if right else "UNEXPLAINED"
    else:
        outcome = "UNEXPLAINED"
    shown = max(errors.values()) if error is None and errors else error
    return Verdict(case.name, case.group, outcome, result.status, result.reason, shown,
                   errors, result.steps, seconds, finite, case.note)


# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------

COLUMNS = ("case", "group", "outcome", "status", "error", "steps", "seconds", "finite",
           "reason")


def cells(o: Verdict) -> list[str]:
    """The verdict's row of the tables, one text per `COLUMNS` entry."""
    error = "-" if o.error is None or not math.isfinite(o.error) else f"{o.error:.2e}"
    return [o.name, o.group, o.outcome, o.status, error, str(o.steps), f"{o.seconds:.1f}",
            "yes" if o.finite else "NO", o.reason]


def summary(outcomes: list[Verdict]) -> str:
    counts = {k: sum(o.outcome == k for o in outcomes)
              for k in ("pass", "explained", "UNEXPLAINED")}
    total = sum(o.seconds for o in outcomes)
    return (f"{len(outcomes)} cases: {counts['pass']} pass, {counts['explained']} explained, "
            f"{counts['UNEXPLAINED']} unexplained ({total:.0f} s)")


def markdown(outcomes: list[Verdict]) -> str:
    lines = ["# lumo stress", "", summary(outcomes), "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for o in outcomes:
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells(o)) + " |")
    return "\n".join(lines) + "\n"


def csv_text(outcomes: list[Verdict]) -> str:
    import csv
    import io

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for o in outcomes:
        row = cells(o)
        row[4] = "" if o.error is None else repr(o.error)
        row[6] = f"{o.seconds:.3f}"
        writer.writerow(row)
    return buffer.getvalue()


def run(selected: list[StressCase], output=None,
        on_case: Callable[[Verdict], None] | None = None,
        keep_targets: bool = False) -> list[Verdict]:
    """Run the cases in order; with `output`, write `stress.md` and `stress.csv` there
    (atomically, after every case, so an interrupted run leaves what it did)."""
    from lumo.io import write_text

    outcomes = []
    for case in selected:
        where = None
        if output is not None and keep_targets and case.image:
            where = pathlib.Path(output) / "targets" / case.name.replace("/", "_")
        outcomes.append(run_case(case, where))
        if on_case:
            on_case(outcomes[-1])
        if output is not None:
            write_text(pathlib.Path(output) / "stress.md", markdown(outcomes))
            write_text(pathlib.Path(output) / "stress.csv", csv_text(outcomes))
    return outcomes
