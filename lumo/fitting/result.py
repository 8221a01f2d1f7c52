"""`FitResult`: what a fit found, how it ended, and what it cost; the loss's and the
image error's definitions (`LOSS_DEFINITION`, `ImageError`)."""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Any

import numpy as np

from lumo.errors import LumoError
from lumo.io import write_exr, write_json

LOSS_DEFINITION = (
    "0.5 * sum over the targets t and their fitted pixels p (in the mask, not clipped) and "
    "channels c of w_t * (render[t,p,c] - target[t,p,c])^2, w_t the target's weight; a "
    "texture map's smoothness terms 0.5 * w * (x_a - x_b)^2 are added to it")
IMAGE_ERROR_DEFINITION = (
    "rmse: sqrt(mean over the fitted pixels' channels of (render - target)^2), unweighted, "
    "in the targets' units; relative: sqrt(sum (render - target)^2 / sum target^2) over the "
    "same pixels, the RMSE over the targets' RMS value; per target the same over its pixels")


@dataclasses.dataclass(frozen=True)
class ImageError:
    """An image error over fitted pixels (`IMAGE_ERROR_DEFINITION`).

    Attributes:
        rmse: over every target's fitted pixels; relative: over the targets' RMS there.
        per_target, per_target_relative: the same per target (NaN for one with no
            fitted pixel).
        residuals: the number of residuals (pixels times channels) it is over.
    """

    rmse: float
    relative: float
    per_target: tuple[float, ...] = ()
    per_target_relative: tuple[float, ...] = ()
    residuals: int = 0

    def to_json(self) -> dict[str, Any]:
        return {"rmse": self.rmse, "relative": self.relative,
                "per_target": list(self.per_target),
                "per_target_relative": list(self.per_target_relative),
                "residuals": self.residuals, "definition": IMAGE_ERROR_DEFINITION}


class Sums:
    """The running sums of `ImageError` over targets, added one at a time."""

    def __init__(self):
        self.squares = self.total = 0.0
        self.count = 0
        self.per_target: list[float] = []
        self.per_relative: list[float] = []

    def add(self, image, target, mask) -> None:
        r = (np.asarray(image, np.float64) - target)[mask]
        kept = np.asarray(target, np.float64)[mask]
        squares, total = float(r @ r), float(kept @ kept)
        self.per_target.append(math.sqrt(squares / r.size) if r.size else math.nan)
        self.per_relative.append(math.sqrt(squares / total) if total > 0 else math.nan)
        self.squares, self.total, self.count = (self.squares + squares, self.total + total,
                                                self.count + r.size)

    def error(self) -> ImageError:
        return ImageError(math.sqrt(self.squares / self.count) if self.count else math.nan,
                          math.sqrt(self.squares / self.total) if self.total > 0 else math.nan,
                          tuple(self.per_target), tuple(self.per_relative), self.count)


def image_error(images, targets, masks) -> ImageError:
    """`ImageError` of `images` against `targets` over `masks`, each `(targets, h, w,
    c)` (a mask `(targets, h, w)` or with its channels)."""
    sums = Sums()
    for image, target, mask in zip(images, targets, masks, strict=True):
        sums.add(image, target, mask)
    return sums.error()


def check_output(directory, inputs, written=("result.json",)) -> None:
    """Refuse an output folder where a fit's files (`written`) would go over what the
    fit read (`inputs`, its scene first): one of those files, or anything in its
    scene's folder (where the scene's textures and meshes live, under names a fit's
    output may take).

    Raises:
        LumoError: naming the folder or the file.
    """
    inputs = [pathlib.Path(p).resolve() for p in inputs]
    here = pathlib.Path(directory).resolve()
    if inputs and here == inputs[0].parent:
        raise LumoError(f"{directory}: the scene's own folder; write the fit's output to a "
                        f"folder of its own (-o)")
    for name in written:
        if (here / name).resolve() in inputs:
            raise LumoError(f"{pathlib.Path(directory) / name}: the fit reads this file; "
                            f"write the fit's output to another folder (-o)")


def written_files(maps, images: int) -> list[str]:
    """The files `FitResult.save` writes: `result.json`, each map's texels and standard
    errors (`maps`, their names) and each of the `images` targets' render and residual."""
    return (["result.json"] + [f"{name}{end}" for name in maps for end in (".exr", "_std.exr")]
            + [f"{kind}_{i}.exr" for i in range(images) for kind in ("render", "residual")])


def check_spec_output(directory, spec) -> None:
    """`check_output` before a fit runs, against every file its result may write: a map
    for each parameter of a bitmap's texels (`.data`), a render and residual per target.

    Raises:
        LumoError: naming the folder or the file.
    """
    maps = [p.name for p in spec.parameters if p.key.endswith(".data")]
    check_output(directory, spec.inputs, written_files(maps, len(spec.targets)))


def relative_error(value, truth, axes: str | None = None) -> float:
    """`max |value - truth| / |truth|` over the components of a value, a colour's
    channels; for a point (`axes` `xyz`), `|value - truth| / |truth|` of the vectors."""
    value, truth = np.atleast_1d(value), np.atleast_1d(truth)
    if axes == "xyz":
        return float(np.linalg.norm(value - truth) / max(float(np.linalg.norm(truth)), 1e-30))
    return float(np.max(np.abs(value - truth) / np.maximum(np.abs(truth), 1e-30)))


def solve_time(data: dict[str, Any]) -> str:
    """A result's solve time as `lumo fit`, `lumo batch` and `lumo report` state it
    (`data`: `result.json`'s dict): the solve's seconds, warm or cold (`settings.clock`;
    a result written before it does not say), the solver's start-up apart."""
    seconds = f"{data['seconds']:.3g} s solve"
    warmth = ((data.get("settings") or {}).get("clock") or {})
    if "warm" in warmth:
        seconds += (f" ({'warm' if warmth['warm'] else 'cold'}: fit "
                    f"{warmth['fit_in_process']} of its process)")
    setup = data.get("setup_seconds")
    return seconds + (f", {setup:.3g} s start-up apart" if setup else "")


@dataclasses.dataclass(frozen=True)
class Solution:
    """Where a solve ended (`x`, physical), how (`status`), after how many steps, and
    its linear solves' conjugate-gradient `iterations` (None where it has none)."""

    x: np.ndarray
    status: str
    steps: int
    iterations: int | None = None


@dataclasses.dataclass(frozen=True)
class Analysis:
    """What a problem kind says at a fit's solution: the fit's `status` and `reason`
    (which may claim less than the solver's, `lumo.fitting.diagnosis`), its
    `uncertainty` (None where it could not be taken) and, for texel maps, per map its
    texels and their standard errors (`FitResult.maps`)."""

    status: str
    reason: str
    uncertainty: Any = None  # lumo.fitting.uncertainty.Uncertainty
    maps: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The outcome of one fit.

    Attributes:
        status: how the fit ended (`successful`, `max_steps_reached`,
            `unidentifiable`, `ill_conditioned`, `local_minimum`, `misfit`, `stalled`, a target's
            trouble, or optimistix's name for another outcome; `lumo.fitting.diagnosis`);
            never an exception. reason: a sentence saying why.
        steps: solver steps taken; renders: primal renders plus forward/reverse passes.
        seconds: wall-clock time of the solve (scene loading and targets excluded).
        setup_seconds: readying the solver before it (importing JAX, loading or
            compiling its steps; once per process and configuration).
        parameters: per name, `{"value", "init", "truth"}` in physical units (a float,
            or a list for RGB); `truth` is None where unknown.
        history: per step, `{"step", "seconds", "renders", "loss", "values"}`.
        method: the solver's name; loss: the final `0.5 * sum(r^2)`.
        render_seconds: one plain render of every target, the unit of render
            equivalents (`seconds / render_seconds`).
        uncertainty: standard errors, correlations and unidentifiable parameters
            from the Jacobian at the solution (`lumo.fitting.uncertainty`).
        settings: `spp`, `resolution` `[w, h]`, `seed`, the `sampler` of the fit's
            samples and the number of `targets`.
        residual_count: the number of residuals (image RMSE = `sqrt(2 loss / count)`
            where every weight is 1). target_squares: the targets' weighted sum of
            squares over the same residuals (relative RMSE = `sqrt(2 loss /
            target_squares)`, as the history's curves take it).
        image_error: the final renders' image error on the fit targets, unweighted
            (`ImageError`'s `to_json`: `rmse`, `relative`, per
            target, and its `definition`); `result.json` adds `loss_definition`.
        images, targets: the final renders and the targets, `(targets, h, w, c)`.
        analysis: what the scene needs and what the fit left out (`lumo inspect`'s
            lines for the first target's scene).
        maps: per texture-map parameter (`lumo.fitting.texture_fit`), its fitted
            `texels` `(h, w, c)`, their standard errors `std` (NaN where unobserved;
            None where not computed) and the `observed` mask; `parameters` names the
            files `save` writes them to (`<name>.exr`, `<name>_std.exr`).
    """

    status: str
    steps: int
    renders: int
    seconds: float
    parameters: dict[str, dict[str, Any]]
    history: list[dict[str, Any]]
    method: str
    loss: float
    reason: str = ""
    render_seconds: float | None = None
    settings: dict[str, Any] | None = None
    residual_count: int | None = None
    uncertainty: dict[str, Any] | None = None
    images: np.ndarray | None = dataclasses.field(default=None, repr=False)
    targets: np.ndarray | None = dataclasses.field(default=None, repr=False)
    source: str | None = None
    analysis: tuple[str, ...] = ()
    setup_seconds: float = 0.0
    maps: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict, repr=False)
    inputs: tuple[str, ...] = ()  # the files the fit read: `save` never writes over them
    target_squares: float | None = None
    image_error: dict[str, Any] | None = None

    @property
    def values(self) -> dict[str, Any]:
        return {name: p["value"] for name, p in self.parameters.items()}

    def relative_errors(self) -> dict[str, float | None]:
        """Per parameter, `max |value - truth| / |truth|` (a point's, `|value - truth| /
        |truth|` of the vectors: `relative_error`), None where
        truth is unknown."""
        errors: dict[str, float | None] = {}
        for name, p in self.parameters.items():
            if p.get("map"):  # the RMS relative error over its observed texels
                errors[name] = p.get("relative_error")
                continue
            if p["truth"] is None:
                errors[name] = None
                continue
            errors[name] = relative_error(p["value"], p["truth"], p.get("axes"))
        return errors

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "reason": self.reason,
            "method": self.method,
            "steps": self.steps,
            "renders": self.renders,
            "seconds": self.seconds,
            "setup_seconds": self.setup_seconds,
            "render_seconds": self.render_seconds,
            "render_equivalents": (None if not self.render_seconds
                                   else self.seconds / self.render_seconds),
            "loss": self.loss,
            "loss_definition": LOSS_DEFINITION,
            "residual_count": self.residual_count,
            "target_squares": self.target_squares,
            "image_error": self.image_error,
            "settings": self.settings,
            "parameters": self.parameters,
            "relative_errors": self.relative_errors(),
            "uncertainty": self.uncertainty,
            "history": self.history,
            "source": self.source,
            "analysis": list(self.analysis),
        }

    def _check_output(self, directory: pathlib.Path) -> None:
        images = 0 if self.images is None else len(self.images)
        check_output(directory, self.inputs, written_files(self.maps, images))

    def save(self, directory) -> pathlib.Path:
        """Write `result.json`, the final renders and residuals (EXR) and each map's
        texels and standard errors (`<name>.exr`, `<name>_std.exr`) to `directory`."""
        directory = pathlib.Path(directory)
        self._check_output(directory)
        directory.mkdir(parents=True, exist_ok=True)
        for name, texels in self.maps.items():
            write_exr(directory / f"{name}.exr", texels["texels"])
            if texels["std"] is not None:
                write_exr(directory / f"{name}_std.exr", texels["std"])
        if self.images is not None:
            for i, image in enumerate(self.images):
                write_exr(directory / f"render_{i}.exr", image)
                if self.targets is not None:
                    write_exr(directory / f"residual_{i}.exr", image - self.targets[i])
        return write_json(directory / "result.json", self.to_json())
