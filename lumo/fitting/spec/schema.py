"""The fit file's schema: its tables and keys as frozen dataclasses, their defaults, the
names a key takes (methods, transforms, samplers), and `TEMPLATE`, the annotated fit
file of every table and key.

The dataclasses' defaults are the fit file's: the reader takes a key's default from
here, and `TEMPLATE` shows it. tests/fitting/test_spec.py holds the template to the
schema (it reads as a fit, its keys are `KEYS`, a key it comments out shows the
dataclass's default, its lists of names are these) and README's "Fit files" block to
the template, character for character. The module imports nothing of the fit
pipeline; the solvers take their methods' names from it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
from typing import Any

Scalar = float | tuple[float, ...]

LEAST_SQUARES_METHODS = ("lm", "gn", "dogleg")
MINIMISER_METHODS = ("bfgs",)
METHODS = LEAST_SQUARES_METHODS + MINIMISER_METHODS + ("adam",)
# `lumo.fitting.params.TRANSFORMS`' keys, in its order (a transform's code is its index).
TRANSFORM_NAMES = ("bounded", "fold", "log", "identity")
TRANSFERS = ("srgb", "linear")  # a target image's `transfer` (`lumo.fitting.colour`)
SAMPLERS = ("auto", "scene", "independent", "stratified", "multijitter", "orthogonal",
            "ldsampler")


@dataclasses.dataclass(frozen=True)
class TargetSpec:
    """One target of a fit (`[[targets]]`): a synthetic render at the truth, an image
    file (EXR, or a PNG photograph), or another scene's render (`reference`).

    Attributes:
        image: the target image; synthetic: render it at the parameters' truth instead;
            reference: a scene whose render is the target, with `reference_set` values.
        set: `$name` values of the fit's scene for this target (its light, its view).
        mask: an image whose pixels > 0 take part; weight: the residuals' weight.
        noise, noise_seed: Gaussian noise of this sigma added to a synthetic target.
        transfer: an image's transfer function (`srgb` or `linear`) where its file says
            none (None: the file's, else linear); intensity: what an image that is not a
            photometric-stereo set's is divided by (a number or RGB; None: 1); clip: the
            linear value at or above which a channel saturated (None: a PNG's maximum,
            an EXR none). See `lumo.fitting.photometric.Photograph`.
    """

    image: pathlib.Path | None = None
    synthetic: bool = False
    set: dict[str, Any] = dataclasses.field(default_factory=dict)
    mask: pathlib.Path | None = None
    weight: float = 1.0
    noise: float = 0.0
    noise_seed: int = 0
    reference: pathlib.Path | None = None
    reference_set: dict[str, Any] = dataclasses.field(default_factory=dict)
    transfer: str | None = None
    intensity: Scalar | None = None
    clip: float | None = None


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """One fitted parameter (`[parameters.NAME]`).

    Attributes:
        name: its name in results; key: the `mi.traverse` key (a Float or Color3f, or
            a bitmap texture's texels, `mat.kd.data`: `lumo.fitting.texels`).
        init: the start (a float, or three for a colour; for texels, every texel's, or
            the path of an image of them); bounds: `(lo, hi)` (per texel).
        truth: the known answer, for synthetic targets and errors (None: unknown; for
            texels a number or an image's path).
        transform: `bounded`, `fold`, `log` or `identity` (`lumo.fitting.params`);
            None takes `default_transform(bounds)`, as a fit file does.
        smoothness: for texels, the weight `w` of extra residuals `sqrt(w) (x_a - x_b)`
            over every pair of side-by-side texels of each channel (0: none).
        target: the index of the one target whose scene it applies to (a
            `[targets.parameters]` table), or None: every target's.
    """

    name: str
    key: str
    init: Scalar | pathlib.Path
    bounds: tuple[float, float]
    truth: Scalar | pathlib.Path | None = None
    transform: str | None = None  # None: `default_transform(bounds)`, as in a fit file
    smoothness: float = 0.0
    target: int | None = None

    @property
    def field(self) -> str:
        """Its table in a fit file: `parameters.NAME`, or `targets[i].parameters.NAME`."""
        return (f"parameters.{self.name}" if self.target is None
                else f"targets[{self.target}].parameters.{self.name}")

    def __post_init__(self):
        if self.transform is None:
            try:
                transform = default_transform(tuple(self.bounds))
            except (TypeError, ValueError):  # bounds that validation refuses, by name
                transform = "bounded"
            object.__setattr__(self, "transform", transform)


@dataclasses.dataclass(frozen=True)
class SolverSpec:
    """`[solver]`: the method (`METHODS`), its step limit and tolerances, Adam's
    learning rate, its rate at the last step as a share of the first
    (`learning_rate_decay`: 1 keeps it constant, as Mitsuba's tutorials do), and the
    integrator Adam renders with (None: the scene's), and whether
    an optimistix fit of many pixels takes its first steps on a subset of them
    (`coarse`; `lumo.fitting.residuals.coarse_stride` says when); and how many times
    a least-squares fit that ends in another basin than the truth's starts again from
    elsewhere (`restarts`; `lumo.fitting.run._restarts`)."""

    method: str = "lm"
    max_steps: int = 100
    rtol: float = 1e-8
    atol: float = 1e-8
    learning_rate: float = 0.05
    learning_rate_decay: float = 1.0
    adam_integrator: str | None = None
    coarse: bool = True
    restarts: int = 2


@dataclasses.dataclass(frozen=True)
class RenderSpec:
    """`[render]`: samples per pixel and seed (the same every render of a fit), the
    film's size, new samples per evaluation (`reseed`), the spp and seed of synthetic
    targets (None: the fit's own), whether to trace once where the scene allows
    (`specialise`), the sampler that draws the fit's samples, and the memory that
    bounds a fit's traces (`memory_limit`, bytes, of which the traces kept take half at
    most, `lumo.render.traces.Traces`, and past a quarter of which the analysis renders
    each target's Jacobian when it uses it, `lumo.fitting.problem.Problem.streamed`; None:
    `default_memory_limit()`, on each of a sharded fit's workers too).

    `sampler` is a Mitsuba sampler plugin (`SAMPLERS`) that draws the fit's own camera
    and light samples in place of the scene's, which still renders targets with other
    samples (`target_spp`, `target_seed`) as it declares; where the scene's integrator
    is lumo's (Mitsuba's integrators draw from the scene's sampler). `auto` is `multijitter` for
    the optimistix methods and the scene's own for Adam (Mitsuba's workflow, which
    renders with it); `scene` is always the scene's. A fit's fixed samples are a fixed
    error field that the fit absorbs as a bias (`benchmarks/calibration.py` measures
    it): at the same spp, multi-jittered pixel samples make it 5 to 20 times smaller
    than independent ones, and take any spp (`stratified` and `ldsampler` round it up
    to a square).

    `decorrelate`: against targets that do not share the fit's samples, the answer is
    the root of the residuals of the fit's samples times the Jacobian of another draw
    (`lumo.fitting.problem.Problem.decorrelated`); false keeps the one draw's least
    squares, whose minimum the render's variance pulls off the truth."""

    spp: int = 4
    seed: int = 0
    resolution: tuple[int, int] | None = None
    reseed: bool = False
    target_spp: int | None = None
    specialise: bool = True
    target_seed: int | None = None
    sampler: str = "auto"
    memory_limit: int | None = None
    decorrelate: bool = True

    @property
    def own_samples(self) -> bool:
        """Whether synthetic and reference targets are rendered with the fit's own
        samples (neither `target_spp` nor `target_seed` given)."""
        return self.target_spp is None and self.target_seed is None

    def fit_sampler(self, method: str) -> str | None:
        """The sampler plugin that draws a fit's own samples with `method`, or None:
        the scene's."""
        if self.sampler == "scene" or (self.sampler == "auto" and method == "adam"):
            return None
        return "multijitter" if self.sampler == "auto" else self.sampler


@dataclasses.dataclass(frozen=True)
class FitSpec:
    """One fit, as a fit file (TOML) describes it: the scene and its `$name` values,
    the targets, the fitted parameters, the solver and the render settings.
    `load_spec` reads and validates a file; `lumo.fit` validates one built in Python
    the same way. `source` is the file it came from (named in errors)."""

    scene: pathlib.Path
    targets: tuple[TargetSpec, ...]
    parameters: tuple[ParameterSpec, ...]
    scene_set: dict[str, Any] = dataclasses.field(default_factory=dict)
    solver: SolverSpec = SolverSpec()
    render: RenderSpec = RenderSpec()
    source: pathlib.Path | None = None

    def replace(self, **changes) -> FitSpec:
        return dataclasses.replace(self, **changes)

    def resolved(self) -> FitSpec:
        """The spec with every path it holds absolute, resolved in this process's
        folder: what another process, started in another folder, reads as this one
        does (a sharded fit's Dask workers)."""

        def absolute(path):
            return None if path is None else pathlib.Path(path).resolve()

        def value(v):  # a parameter's init or truth: a number, or an image's path
            return absolute(v) if isinstance(v, pathlib.Path) else v

        return self.replace(
            scene=absolute(self.scene), source=absolute(self.source),
            targets=tuple(dataclasses.replace(t, image=absolute(t.image), mask=absolute(t.mask),
                                              reference=absolute(t.reference))
                          for t in self.targets),
            parameters=tuple(dataclasses.replace(p, init=value(p.init), truth=value(p.truth))
                             for p in self.parameters))

    @property
    def inputs(self) -> tuple[str, ...]:
        """The files the fit reads: its scene first, then its fit file, targets,
        masks, references and images of parameters (a map's init or truth)."""
        files = [self.scene, self.source]
        for t in self.targets:
            files += [t.image, t.mask, t.reference]
        for p in self.parameters:
            files += [v for v in (p.init, p.truth) if isinstance(v, pathlib.Path)]
        return tuple(str(f) for f in files if f is not None)


def default_transform(bounds: tuple[float, float]) -> str:
    """`log` for a positive range spanning two decades or more (an exponent `n`),
    `fold` for a finite range from 0 (a coefficient such as `ks` in [0, 1], which a fit
    must be able to end on exactly 0: the sigmoid of `bounded` reaches its bounds only
    at infinity), `bounded` for any other finite range, else `identity`."""
    lo, hi = bounds
    if lo > 0 and math.isfinite(hi) and hi / lo >= 100:
        return "log"
    if lo == 0 and math.isfinite(hi):
        return "fold"
    if math.isfinite(lo) and math.isfinite(hi):
        return "bounded"
    return "identity"


def default_memory_limit() -> int:
    """Half the machine's physical memory: what a fit's traces may take where its fit
    file gives no `[render] memory_limit`."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2


def _keys(cls: type, *leave_out: str) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls) if f.name not in leave_out)


# The keys of each table of a fit file: "" the top level; "parameters" a parameter's
# table, `[parameters.NAME]` and a target's own `[targets.parameters.NAME]`.
KEYS: dict[str, tuple[str, ...]] = {
    "": ("scene", "targets", "parameters", "solver", "render"),
    "scene": ("file", "set"),  # `FitSpec.scene` and `FitSpec.scene_set`
    "targets": (*_keys(TargetSpec), "parameters"),
    "parameters": _keys(ParameterSpec, "name", "target"),
    "solver": _keys(SolverSpec),
    "render": _keys(RenderSpec),
}

TEMPLATE = """\
# A fit file (TOML): one fit. Paths are relative to it. What is commented out may be
# left out (a key, or a table). A key commented out shows its default, or an example
# where it has none (a file, a size: the comment says what leaving it out does); a
# key written out shows an example.

[scene]
file = "../scenes/phong_sphere.xml"     # a Mitsuba XML scene
[scene.set]                             # values for the scene's $name parameters
resolution = 64

[[targets]]                             # one or more, each one of:
synthetic = true                        #   rendered with each parameter at its truth,
# image = "target.exr"                  #   an image (an EXR, or a PNG photograph:
                                        #   see Real data; its size, channels and
                                        #   finiteness are checked), or
# reference = "measured.xml"            #   another scene's render (values < 0
# reference_set = { material = "x" }    #   clamped to 0), with its own $name values
set = { light_x = -3, light_y = 1 }     # $name values for this target (its light)
# mask = "mask.exr"                     # pixels with a channel > 0 take part (one
                                        #   must; default: every pixel)
# weight = 1.0                          # the weight of its residuals
# noise = 0.0                           # Gaussian noise of this sigma added to a
# noise_seed = 0                        #   synthetic target, drawn from this seed
# transfer = "srgb"                     # an image's transfer function where its file
                                        #   says none: srgb | linear (default: linear;
                                        #   an 8-bit PNG beside deeper ones must say)
# intensity = 1.0                       # what an image of no photometric set is
                                        #   divided by, 1 or RGB (default: 1; one
                                        #   beside a set's images must say)
# clip = 1.0                            # the linear value from which a channel
                                        #   saturated (default: a PNG's maximum, for
                                        #   an EXR none; one beside PNGs must say)

# [targets.parameters.light_a]          # a parameter of this target's scene alone
# key = "light.position"                #   (its light, its exposure), as below;
# init = [0.45, 0.7, 0.75]              #   names are unique across the fit
# bounds = [-3.0, 3.0]                  #   (bounds per component)

[parameters.n]                          # one table per fitted parameter
key = "mat.n"                           # a mi.traverse key (Float, RGB or a point),
                                        #   or a light's theta or phi (see Lights
                                        #   and exposure)
init = 80.0                             # a number, or 3 (RGB, a point)
bounds = [1.0, 1000.0]                  # [lo, hi], per component
truth = 40.0                            # the known answer (default: unknown, null
                                        #   in result.json)
# transform = "log"                     # bounded | fold | log | identity (default: log
                                        #   for a positive range of two decades or
                                        #   more, fold for a finite range from 0,
                                        #   bounded for another finite range, else
                                        #   identity)

# [parameters.kd]                       # a bitmap texture's texels (Texture maps)
# key = "mat.kd.data"
# init = 0.3                            #   every texel, or an EXR image of them
# bounds = [0.0, 1.0]                   #   per texel
# truth = "kd_truth.exr"                #   a number, or an EXR image of them
# smoothness = 0.0                      #   the weight of neighbours' differences

[solver]
# method = "lm"                         # lm | gn | dogleg | bfgs | adam
# max_steps = 100
# rtol = 1e-8                           # stop when, between steps, u and |residual|
# atol = 1e-8                           #   change by less than atol + rtol |.|
# learning_rate = 0.05                  # adam only
# learning_rate_decay = 1.0             # adam only: the rate at the last step as a
                                        #   share of the first (1: constant)
# adam_integrator = "prb"               # adam only: render with this Mitsuba
                                        #   integrator (default: the scene's)
# coarse = true                         # first steps on a subset of the pixels,
                                        #   where there are many
# restarts = 2                          # starts again from elsewhere (at most 2),
                                        #   after a local minimum or a stall

[render]
# spp = 4                               # samples per pixel and their seed, the same
# seed = 0                              #   every render of a fit
# resolution = [64, 64]                 # the film's [width, height] (default: the
                                        #   scene's)
# reseed = false                        # new samples at every evaluation
# specialise = true                     # trace once where the scene allows
# decorrelate = true                    # the Jacobian from another draw of the
                                        #   samples, against targets of others
# memory_limit = "2GiB"                 # what a fit's traces may hold, the traces
                                        #   kept half of it at most (default: half
                                        #   the machine's memory)
# sampler = "auto"                      # what draws the fit's samples, where the
                                        #   integrator is lumo's: auto | scene |
                                        #   independent | stratified | multijitter
                                        #   | orthogonal | ldsampler (auto:
                                        #   multijitter, the scene's for adam;
                                        #   scene: the scene's)
# target_spp = 64                       # spp and seed of synthetic and reference
# target_seed = 1                       #   targets, drawn by the scene's own sampler
                                        #   (default: the fit's own samples)
"""
