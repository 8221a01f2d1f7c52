"""Prediction: a fit's material rendered under other scene parameters (other lights,
views, exposure) and scored against held-out images, with the fit's own masking and
normalisation.

    prediction = lumo.predict("out/result.json", "fits/heldout.toml", output="pred")
    print(prediction.error.rmse, prediction.error.relative)

The held-out fit file is an ordinary fit file: its scene, `[render]` settings, its
targets (images with their masks, photometric sets with their intensities and clipped
pixels, synthetic or reference renders) and its parameters' keys and bounds. Each of its
parameters that applies to every target takes the result's fitted value (a texture
map's, the map's EXR file beside `result.json`); a target's own parameter
(`[targets.parameters]`) keeps the result's value where the result has it, else its
`init`. The targets are read and masked by the same code as a fit's (`Problem`), so a
prediction's errors are on the same pixels and in the same units as the fit's.

The errors (`ImageError`, `IMAGE_ERROR_DEFINITION`): the RMSE over the fitted pixels'
channels, unweighted, and the same over the targets' RMS value on those pixels
(relative), over all targets and per target. A result's own image error is the same
measure on its fit targets (`result.json`'s `image_error`).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

from lumo.errors import SpecError
from lumo.fitting.result import (
    IMAGE_ERROR_DEFINITION,
    LOSS_DEFINITION,
    FitResult,
    ImageError,
    Sums,
)
from lumo.io import write_exr, write_json

__all__ = ["IMAGE_ERROR_DEFINITION", "LOSS_DEFINITION", "ImageError", "Prediction",
           "fitted_values", "predict", "read_result", "spec_error", "started_at"]

def started_at(spec, values: dict[str, Any], targets: range | None = None) -> tuple:
    """The parameters of `spec` started at `values` (name -> value; a map's, the
    `pathlib.Path` of its texels' EXR), clipped to their bounds: the fit's problem built
    there renders the fitted model. A target's own parameter absent from `values`
    keeps its `init`. `targets`: the targets kept (default all), a target's own
    parameters renumbered among them and the others' left out.

    Raises:
        SpecError: a parameter for every target that `values` lacks.
    """
    targets = range(len(spec.targets)) if targets is None else targets
    out = []
    for p in spec.parameters:
        if p.target is not None and p.target not in targets:
            continue
        if p.name not in values and p.target is None:
            raise SpecError(f"the fitted result has no parameter {p.name!r} (it has "
                            f"{', '.join(sorted(values)) or 'none'})", file=spec.source,
                            field=p.field)
        init = _clip(values[p.name], p.bounds) if p.name in values else p.init
        out.append(dataclasses.replace(p, init=init, target=None if p.target is None
                                       else targets.index(p.target)))
    return tuple(out)


def _clip(value, bounds):
    lo, hi = bounds
    if isinstance(value, pathlib.Path):  # a map's texels: checked against them on reading
        return value
    if isinstance(value, (list, tuple)):
        return tuple(min(max(v, lo), hi) for v in value)
    return min(max(value, lo), hi)


def spec_error(spec, values: dict[str, Any], *, chunk: int = 20, output=None,
               on_chunk=None) -> ImageError:
    """The `ImageError` of the render at `values` (`started_at`) against the targets of
    `spec`, read and masked as the fit reads them, by chunks of `chunk` targets.

    Arguments:
        output: a folder for each target's `render_<i>.exr` and `residual_<i>.exr`
            (None: none written).
        on_chunk: called with the number of targets done after each chunk.
    """
    from lumo.fitting.run import load_problem

    sums = Sums()
    output = None if output is None else pathlib.Path(output)
    for start in range(0, len(spec.targets), chunk):
        part = spec.targets[start:start + chunk]
        problem = load_problem(spec.replace(targets=part, parameters=started_at(
            spec, values, range(start, start + len(part)))))
        images = problem.render(problem.x_init)
        for i in range(len(part)):
            sums.add(images[i], problem.targets[i], problem.masks[i])
            if output is not None:
                write_exr(output / f"render_{start + i}.exr", images[i])
                write_exr(output / f"residual_{start + i}.exr",
                          images[i] - problem.targets[i])
        if on_chunk is not None:
            on_chunk(start + len(part))
    return sums.error()


def fitted_values(result: dict[str, Any], folder) -> dict[str, Any]:
    """Per parameter of a `result.json` (`result`, read from `folder`), its fitted
    value: a number, a list for RGB, or for a texture map the path of its EXR."""
    folder = pathlib.Path(folder)
    return {name: folder / p["value"] if p.get("map") else p["value"]
            for name, p in result["parameters"].items()}


def read_result(path) -> dict[str, Any]:
    """A `result.json` (or the folder holding one) as a dict.

    Raises:
        SpecError: no such file, or not a lumo result.
    """
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / "result.json"
    if not path.is_file():
        raise SpecError("no such result file", file=path)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"not valid JSON: {exc}", file=path) from exc
    if not isinstance(data, dict):
        raise SpecError("not a lumo result: not a JSON object", file=path)
    for key in ("method", "status", "history", "parameters"):
        if key not in data:
            raise SpecError(f"not a lumo result: no '{key}'", file=path)
    return data | {"_path": str(path)}


@dataclasses.dataclass(frozen=True)
class Prediction:
    """A fit's material rendered for the targets of another fit file and scored.

    Attributes:
        error: the image error over the held-out targets (`ImageError`).
        result: the `result.json` predicted from; fit: the held-out fit file.
        values: the fitted values used, by parameter (a map's, its EXR file).
        unused: the result's parameters the fit file does not name (a fit target's
            own, say), left out.
        settings: the held-out renders' `spp`, `resolution` and number of `targets`.
        fit_error: the result's own image error on its fit targets, where it has one.
        seconds: the prediction's wall-clock time (scenes, targets, renders).
    """

    error: ImageError
    result: str
    fit: str | None
    values: dict[str, Any]
    unused: tuple[str, ...] = ()
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    fit_error: dict[str, Any] | None = None
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"result": self.result, "fit": self.fit,
                "heldout_error": self.error.to_json(), "fit_error": self.fit_error,
                "values": {k: str(v) if isinstance(v, pathlib.Path) else v
                           for k, v in self.values.items()},
                "unused": list(self.unused), "settings": self.settings,
                "seconds": self.seconds}

    def save(self, directory) -> pathlib.Path:
        """Write `prediction.json` to `directory`."""
        return write_json(pathlib.Path(directory) / "prediction.json", self.to_json())


def predict(result, spec, *, output=None, scene_set=None, chunk: int = 20,
            on_chunk=None) -> Prediction:
    """Render a fitted result for the targets of `spec` and score it against them.

    Arguments:
        result: a `FitResult`, a `result.json`'s path (or its folder), or its dict
            (with `_path`, as `read_result` gives it).
        spec: the held-out fit: a `FitSpec` or a fit file's path.
        output: a folder for `prediction.json` and each target's `render_<i>.exr`
            and `residual_<i>.exr` (None: nothing written).
        scene_set: `$name` values that override the fit file's `[scene.set]`.
        chunk: targets loaded and rendered at once.

    Returns:
        A `Prediction`.

    Raises:
        SpecError, SceneError, ImageError: bad input, named by file and field.
    """
    import time

    from lumo.fitting.spec import FitSpec, load_spec

    start = time.perf_counter()
    if isinstance(result, FitResult):
        data, folder, name = result.to_json(), None, "(in memory)"
        if any(p.get("map") for p in result.parameters.values()):
            raise SpecError("a result with texture maps is predicted from its saved "
                            "result.json (the maps' EXR files)")
    else:
        data = result if isinstance(result, dict) else read_result(result)
        name = data.get("_path", "(in memory)")
        folder = pathlib.Path(name).parent
    spec = spec if isinstance(spec, FitSpec) else load_spec(spec)
    if scene_set:
        spec = spec.replace(scene_set={**spec.scene_set, **scene_set})
    if not spec.targets:
        raise SpecError("the fit file has no targets to predict", file=spec.source,
                        field="targets")
    values = fitted_values(data, folder or ".")
    named = {p.name for p in spec.parameters}
    used = {k: v for k, v in values.items() if k in named}
    error = spec_error(spec, used, chunk=chunk, output=output, on_chunk=on_chunk)
    first = spec.render
    prediction = Prediction(
        error=error, result=name, fit=None if spec.source is None else str(spec.source),
        values=used, unused=tuple(k for k in values if k not in named),
        settings={"spp": first.spp, "targets": len(spec.targets),
                  "scene_set": {k: v for k, v in spec.scene_set.items()
                                if isinstance(v, (int, float, str, bool))}},
        fit_error=data.get("image_error"), seconds=time.perf_counter() - start)
    if output is not None:
        prediction.save(output)
    return prediction
