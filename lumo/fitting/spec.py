"""Fit definitions: a TOML file (or Python values) becomes one validated, frozen `FitSpec`.

The format (paths are relative to the fit file):

    [scene]
    file = "../scenes/phong_sphere.xml"     # a Mitsuba XML scene
    [scene.set]                             # values for the scene's $name parameters
    resolution = 64

    [[targets]]                             # one or more
    image = "target.exr"                    #   an EXR image (or a PNG photograph,
                                            #   lumo.fitting.photometric.read_target), or
    synthetic = true                        #   rendered at each parameter's truth, or
    reference = "measured.xml"              #   another scene's render (values < 0
    reference_set = { material = "x" }      #   clamped to 0), with its own values
    set = { light_x = -3 }                  #   optional $name values for this target
    mask = "mask.exr"                       #   optional: pixels > 0 take part
    weight = 1.0                            #   optional weight of its residuals
    noise = 0.01                            #   optional: Gaussian noise of this sigma
    noise_seed = 0                          #   added to a synthetic target
    [targets.parameters.light_a]            #   optional: a parameter of this target's
    key = "light.position"                  #   scene alone (its light), as below; a
    init = [0.45, 0.7, 0.75]                #   point's init and truth take 3 numbers,
    bounds = [-3.0, 3.0]                    #   its bounds apply to each

    [parameters.ks]                         # one table per fitted parameter
    key = "mat.ks"                          #   a mi.traverse key
    init = 0.2
    bounds = [0.0, 1.0]
    truth = 0.4                             #   optional
    transform = "fold"                      #   optional: bounded | fold | log | identity

    [parameters.kd]                         # a bitmap texture's texels (h x w x c)
    key = "mat.kd.data"
    init = 0.3                              #   every texel, or an image ("kd0.exr")
    bounds = [0.0, 1.0]                     #   per texel
    truth = "kd_truth.exr"                  #   optional: the true texels' image
    smoothness = 0.0                        #   optional: weight of neighbours' differences

    [solver]
    method = "lm"                           # lm | gn | dogleg | bfgs | adam
    max_steps = 50
    rtol = 1e-8                             # optional: stop when, between steps,
    atol = 1e-8                             #   u and |residual| change < atol + rtol|.|
    learning_rate = 0.05                    # optional, adam only
    adam_integrator = "prb"                 # optional, adam only: render with this
                                            #   Mitsuba integrator (default the scene's)
    coarse = true                           # optional: steps on a subset of the pixels
                                            #   first, where there are many

    [render]
    spp = 4
    seed = 0
    resolution = [64, 64]                   # optional: overrides the film's size
    reseed = false                          # optional: new samples at every evaluation
    specialise = true                       # optional: trace once where the scene allows
    memory_limit = "2GiB"                   # optional: the traces a fit keeps take
                                            #   half of it at most (default: half
                                            #   the machine's memory)
    sampler = "auto"                        # optional: what draws the fit's samples
    target_spp = 256                        # optional: spp and seed of synthetic
    target_seed = 1                         #   targets (default: the fit's own)
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import re
import tomllib
from importlib import resources
from typing import Any

from lumo.errors import SpecError, did_you_mean
from lumo.fitting.params import TRANSFORMS
from lumo.fitting.solvers import METHODS

Scalar = float | tuple[float, ...]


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
    """`[solver]`: the method (`lumo.fitting.solvers.METHODS`), its step limit and
    tolerances, Adam's learning rate and the integrator Adam renders with (None: the
    scene's), and whether an optimistix fit of many pixels takes its first steps on a
    subset of them (`coarse`; `lumo.fitting.residuals.coarse_stride` says when)."""

    method: str = "lm"
    max_steps: int = 100
    rtol: float = 1e-8
    atol: float = 1e-8
    learning_rate: float = 0.05
    adam_integrator: str | None = None
    coarse: bool = True


@dataclasses.dataclass(frozen=True)
class RenderSpec:
    """`[render]`: samples per pixel and seed (the same every render of a fit), the
    film's size, new samples per evaluation (`reseed`), the spp and seed of synthetic
    targets (None: the fit's own), whether to trace once where the scene allows
    (`specialise`), the sampler that draws the fit's samples, and the memory that
    bounds a fit's traces (`memory_limit`, bytes, of which the traces kept take half at
    most, `lumo.render.renderer.Traces`, and past a quarter of which the analysis renders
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
    to a square)."""

    spp: int = 4
    seed: int = 0
    resolution: tuple[int, int] | None = None
    reseed: bool = False
    target_spp: int | None = None
    specialise: bool = True
    target_seed: int | None = None
    sampler: str = "auto"
    memory_limit: int | None = None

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


SAMPLERS = ("auto", "scene", "independent", "stratified", "multijitter", "orthogonal",
            "ldsampler")

_UNITS = {"": 1, "B": 1, "KB": 10**3, "MB": 10**6, "GB": 10**9, "TB": 10**12,
          "KIB": 2**10, "MIB": 2**20, "GIB": 2**30, "TIB": 2**40}


def memory_size(value: Any) -> int | None:
    """A size in bytes from a number of bytes or a string such as `"1.5GiB"` or
    `"800MB"` (binary and decimal units); None where it is neither, or not positive."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        number, unit = float(value), ""
    elif isinstance(value, str):
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", value)
        if match is None:
            return None
        number, unit = float(match.group(1)), match.group(2).upper()
    else:
        return None
    if unit not in _UNITS or not math.isfinite(number) or number * _UNITS[unit] < 1:
        return None
    return int(number * _UNITS[unit])


def default_memory_limit() -> int:
    """Half the machine's physical memory: what a fit's traces may take where its fit
    file gives no `[render] memory_limit`."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2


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


# --------------------------------------------------------------------------------------
# Reading and validation
# --------------------------------------------------------------------------------------

_TOP = {"scene", "targets", "parameters", "solver", "render"}
_SCENE = {"file", "set"}
_TARGET = {"image", "synthetic", "set", "mask", "weight", "noise", "noise_seed", "reference",
           "reference_set", "parameters"}
_PARAMETER = {"key", "init", "bounds", "truth", "transform", "smoothness"}
_SOLVER = {f.name for f in dataclasses.fields(SolverSpec)}
_RENDER = {f.name for f in dataclasses.fields(RenderSpec)}


class _Reader:
    """Typed access to a parsed TOML table, naming file and field in every error."""

    def __init__(self, file: pathlib.Path | None):
        self.file = file

    def fail(self, field: str, message: str):
        raise SpecError(message, file=self.file, field=field)

    def keys(self, table: dict, allowed: set[str], field: str) -> None:
        for key in table:
            if key not in allowed:
                where = f"{field}.{key}" if field else key
                self.fail(where, f"unknown key '{key}'{did_you_mean(key, allowed)}")

    def table(self, data: dict, key: str, field: str, required: bool = False) -> dict:
        if key not in data:
            if required:
                self.fail(field, "missing")
            return {}
        value = data[key]
        if not isinstance(value, dict):
            self.fail(field, f"expected a table, got {value!r}")
        return value

    def number(self, value: Any, field: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(field, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            self.fail(field, f"expected a finite number, got {value!r}")
        return float(value)

    def scalar_or_vector(self, value: Any, field: str) -> Scalar:
        if isinstance(value, list):
            if len(value) not in (1, 3):
                self.fail(field, f"expected a number or 3 numbers (RGB, a point), got {value!r}")
            return tuple(self.number(v, field) for v in value)
        return self.number(value, field)

    def boolean(self, value: Any, field: str) -> bool:
        if not isinstance(value, bool):
            self.fail(field, f"expected true or false, got {value!r}")
        return value

    def integer(self, value: Any, field: str, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(field, f"expected an integer, got {value!r}")
        if value < minimum:
            self.fail(field, f"must be >= {minimum}, got {value}")
        return value

    def path(self, value: Any, field: str) -> pathlib.Path:
        if not isinstance(value, str) or not value:
            self.fail(field, f"expected a file name, got {value!r}")
        path = pathlib.Path(value)
        if not path.is_absolute() and self.file is not None:
            path = self.file.parent / path
        return path


def _components(value: Scalar) -> tuple[float, ...]:
    return value if isinstance(value, tuple) else (value,)


def _value_or_image(r: _Reader, value: Any, field: str) -> Scalar | pathlib.Path:
    """A number, an RGB triple, or the path of an EXR image (a string ending `.exr`)."""
    if isinstance(value, str) and value.lower().endswith(".exr"):
        return r.path(value, field)
    return r.scalar_or_vector(value, field)


def _optional_name(r: _Reader, table: dict, key: str, field: str) -> str | None:
    """A plugin name (a non-empty string), or None where the key is absent."""
    value = table.get(key)
    if value is not None and (not isinstance(value, str) or not value):
        r.fail(f"{field}.{key}", f"expected a Mitsuba plugin name, got {value!r}")
    return value


def _parameter(r: _Reader, name: str, p: Any, field: str,
               target: int | None = None) -> ParameterSpec:
    """One `[parameters.NAME]` table (or a target's own, `target` its index)."""
    if "[" in name or "]" in name:
        r.fail(field, f"a parameter's name takes no brackets, got {name!r}: results "
               f"name a colour's components name[r], name[g], name[b]")
    if not isinstance(p, dict):
        r.fail(field, f"expected a table, got {p!r}")
    r.keys(p, _PARAMETER, field)
    for required in ("key", "init", "bounds"):
        if required not in p:
            r.fail(f"{field}.{required}", "missing")
    if not isinstance(p["key"], str) or not p["key"]:
        r.fail(f"{field}.key", f"expected a mi.traverse key, got {p['key']!r}")
    bounds = p["bounds"]
    if not isinstance(bounds, list) or len(bounds) != 2:
        r.fail(f"{field}.bounds", f"expected [lo, hi], got {bounds!r}")
    lo, hi = (r.number(b, f"{field}.bounds") for b in bounds)
    if not lo < hi:
        r.fail(f"{field}.bounds", f"lo must be < hi, got [{lo}, {hi}]")
    # A texture map's init and truth may be images (`lumo.fitting.texels`, which
    # checks them against the map and the bounds).
    init = _value_or_image(r, p["init"], f"{field}.init")
    truth = _value_or_image(r, p["truth"], f"{field}.truth") if "truth" in p else None
    for label, value in (("init", init), ("truth", truth)):
        if value is None or isinstance(value, pathlib.Path):
            continue
        for v in _components(value):
            if not lo <= v <= hi:
                r.fail(f"{field}.{label}", f"{v} lies outside the bounds [{lo}, {hi}]")
    if (truth is not None and not isinstance(truth, pathlib.Path)
            and not isinstance(init, pathlib.Path)
            and len(_components(truth)) != len(_components(init))):
        r.fail(f"{field}.truth", "must have as many components as init")
    transform = p.get("transform", default_transform((lo, hi)))
    if transform not in TRANSFORMS:
        r.fail(
            f"{field}.transform",
            f"unknown transform {transform!r}{did_you_mean(str(transform), TRANSFORMS)}",
        )
    if transform == "log" and lo <= 0:
        r.fail(f"{field}.transform", f"log needs bounds above 0, got [{lo}, {hi}]")
    if transform in ("bounded", "fold") and not (math.isfinite(lo) and math.isfinite(hi)):
        r.fail(f"{field}.transform", f"{transform} needs finite bounds")
    smoothness = r.number(p.get("smoothness", 0.0), f"{field}.smoothness")
    if smoothness < 0:
        r.fail(f"{field}.smoothness", f"must be >= 0, got {smoothness}")
    return ParameterSpec(name, p["key"], init, (lo, hi), truth, transform, smoothness, target)


def parse_spec(data: dict, file: pathlib.Path | None = None) -> FitSpec:
    """Validate a parsed fit definition (a dict as TOML gives it).

    Raises:
        SpecError: an unknown key, a wrong type, bounds with lo >= hi, an initial value
            or truth outside the bounds, an unknown method or transform.
    """
    r = _Reader(file)
    if not isinstance(data, dict):
        r.fail("", f"expected a table at the top, got {data!r}")
    if "suite" in data:
        r.fail("suite", "this is a suite of fits, not one fit: run it with `lumo batch`")
    r.keys(data, _TOP, "")

    scene = r.table(data, "scene", "scene", required=True)
    r.keys(scene, _SCENE, "scene")
    if "file" not in scene:
        r.fail("scene.file", "missing")
    scene_file = r.path(scene["file"], "scene.file")
    scene_set = r.table(scene, "set", "scene.set")

    targets_data = data.get("targets")
    if not isinstance(targets_data, list) or not targets_data:
        r.fail("targets", "expected one or more [[targets]] tables")
    targets = []
    for i, t in enumerate(targets_data):
        field = f"targets[{i}]"
        if not isinstance(t, dict):
            r.fail(field, f"expected a table, got {t!r}")
        r.keys(t, _TARGET, field)
        synthetic = t.get("synthetic", False)
        if not isinstance(synthetic, bool):
            r.fail(f"{field}.synthetic", f"expected true or false, got {synthetic!r}")
        has_image = "image" in t
        if synthetic + has_image + ("reference" in t) != 1:
            r.fail(field, "give exactly one of `image = \"...\"`, `synthetic = true` and "
                          "`reference = \"...\"`")
        if "reference_set" in t and "reference" not in t:
            r.fail(f"{field}.reference_set", "values for a reference scene: give `reference`")
        weight = r.number(t.get("weight", 1.0), f"{field}.weight")
        if weight <= 0:
            r.fail(f"{field}.weight", f"must be > 0, got {weight}")
        noise = r.number(t.get("noise", 0.0), f"{field}.noise")
        if noise < 0:
            r.fail(f"{field}.noise", f"must be >= 0, got {noise}")
        if noise > 0 and not synthetic:
            r.fail(f"{field}.noise", "noise is added to synthetic targets only")
        targets.append(
            TargetSpec(
                image=r.path(t["image"], f"{field}.image") if has_image else None,
                synthetic=synthetic,
                set=r.table(t, "set", f"{field}.set"),
                mask=r.path(t["mask"], f"{field}.mask") if "mask" in t else None,
                weight=weight,
                noise=noise,
                noise_seed=r.integer(t.get("noise_seed", 0), f"{field}.noise_seed", 0),
                reference=(r.path(t["reference"], f"{field}.reference") if "reference" in t
                           else None),
                reference_set=r.table(t, "reference_set", f"{field}.reference_set"),
            )
        )

    parameters = [_parameter(r, name, p, f"parameters.{name}")
                  for name, p in r.table(data, "parameters", "parameters").items()]
    for i, t in enumerate(targets_data):
        for name, p in r.table(t, "parameters", f"targets[{i}].parameters").items():
            parameters.append(_parameter(r, name, p, f"targets[{i}].parameters.{name}", i))
    if not parameters:
        r.fail("parameters", "no parameter to fit")
    seen: dict[str, str] = {}
    for p in parameters:
        if p.name in seen:
            r.fail(p.field, f"the name '{p.name}' is taken by {seen[p.name]}: names are "
                   f"unique across the fit")
        seen[p.name] = p.field
    keys: dict[str, ParameterSpec] = {}
    for p in parameters:  # a key fitted for every target and as one target's own
        other = keys.get(p.key)
        if other is not None and None in (other.target, p.target):
            r.fail(f"{p.field}.key", f"'{p.key}' is fitted for every target by "
                   f"{(other if other.target is None else p).field}: a target's own "
                   f"parameter takes another key")
        keys.setdefault(p.key, p)

    solver_data = r.table(data, "solver", "solver")
    r.keys(solver_data, _SOLVER, "solver")
    method = solver_data.get("method", "lm")
    if method not in METHODS:
        r.fail("solver.method", f"unknown method {method!r}{did_you_mean(str(method), METHODS)}")
    solver = SolverSpec(
        method=method,
        max_steps=r.integer(solver_data.get("max_steps", 100), "solver.max_steps", 1),
        rtol=r.number(solver_data.get("rtol", 1e-8), "solver.rtol"),
        atol=r.number(solver_data.get("atol", 1e-8), "solver.atol"),
        learning_rate=r.number(solver_data.get("learning_rate", 0.05), "solver.learning_rate"),
        adam_integrator=_optional_name(r, solver_data, "adam_integrator", "solver"),
        coarse=r.boolean(solver_data.get("coarse", True), "solver.coarse"),
    )

    render_data = r.table(data, "render", "render")
    r.keys(render_data, _RENDER, "render")
    resolution = render_data.get("resolution")
    if resolution is not None:
        if isinstance(resolution, int):
            resolution = [resolution, resolution]
        if not isinstance(resolution, list) or len(resolution) != 2:
            r.fail("render.resolution", f"expected [width, height], got {resolution!r}")
        resolution = tuple(r.integer(v, "render.resolution", 1) for v in resolution)
    reseed = r.boolean(render_data.get("reseed", False), "render.reseed")
    specialise = r.boolean(render_data.get("specialise", True), "render.specialise")
    sampler = render_data.get("sampler", "auto")
    if sampler not in SAMPLERS:
        r.fail("render.sampler", f"expected one of {', '.join(SAMPLERS)}, got {sampler!r}"
               f"{did_you_mean(str(sampler), SAMPLERS)}")
    memory_limit = None
    if "memory_limit" in render_data:
        memory_limit = memory_size(render_data["memory_limit"])
        if memory_limit is None:
            r.fail("render.memory_limit", f"expected a size such as \"2GiB\" or \"800MB\", "
                   f"or a number of bytes, got {render_data['memory_limit']!r}")
    render = RenderSpec(
        specialise=specialise,
        sampler=sampler,
        memory_limit=memory_limit,
        spp=r.integer(render_data.get("spp", 4), "render.spp", 1),
        seed=r.integer(render_data.get("seed", 0), "render.seed", 0),
        resolution=resolution,
        reseed=reseed,
        target_spp=(None if "target_spp" not in render_data
                    else r.integer(render_data["target_spp"], "render.target_spp", 1)),
        target_seed=(None if "target_seed" not in render_data
                     else r.integer(render_data["target_seed"], "render.target_seed", 0)),
    )
    return FitSpec(
        scene=scene_file,
        targets=tuple(targets),
        parameters=tuple(parameters),
        scene_set=dict(scene_set),
        solver=solver,
        render=render,
        source=file,
    )


def validate_spec(spec: FitSpec) -> FitSpec:
    """Check a `FitSpec` built in Python (not read by `parse_spec`) as a file would be.

    Raises:
        SpecError: the same errors `parse_spec` raises for the same values.
    """
    parse_spec(spec_data(spec), spec.source)
    return spec


def spec_data(spec: FitSpec) -> dict[str, Any]:
    """The fit file's tables for `spec`, as `tomllib` reads them: `parse_spec`'s
    inverse."""
    data: dict[str, Any] = {
        "scene": {"file": str(spec.scene), "set": dict(spec.scene_set)},
        "targets": [],
        "parameters": {},
        "solver": dataclasses.asdict(spec.solver),
        "render": {k: v for k, v in dataclasses.asdict(spec.render).items() if v is not None},
    }
    for t in spec.targets:
        target = {"synthetic": t.synthetic, "set": dict(t.set), "weight": t.weight,
                  "noise": t.noise, "noise_seed": t.noise_seed}
        if t.image is not None:
            target["image"] = str(t.image)
            del target["synthetic"]
        if t.reference is not None:
            target["reference"] = str(t.reference)
            target["reference_set"] = dict(t.reference_set)
            del target["synthetic"]
        if t.mask is not None:
            target["mask"] = str(t.mask)
        data["targets"].append(target)
    for p in spec.parameters:
        if p.target is not None and not 0 <= p.target < len(data["targets"]):
            raise SpecError(f"target {p.target} of parameter '{p.name}' is not one of the "
                            f"fit's {len(data['targets'])} targets", file=spec.source,
                            field=f"parameters.{p.name}.target")
        into = data["parameters"] if p.target is None else \
            data["targets"][p.target].setdefault("parameters", {})
        entry: dict[str, Any] = {"key": p.key, "bounds": list(p.bounds),
                                 "transform": p.transform}
        if p.smoothness:
            entry["smoothness"] = p.smoothness
        for name in ("init", "truth"):
            value = getattr(p, name)
            if isinstance(value, pathlib.Path):
                entry[name] = str(value)
            elif value is not None:
                entry[name] = list(value) if isinstance(value, tuple) else value
        into[p.name] = entry
    if isinstance(data["render"].get("resolution"), tuple):
        data["render"]["resolution"] = list(data["render"]["resolution"])
    return data


def load_spec(path) -> FitSpec:
    """Read and validate a fit file (TOML).

    Raises:
        SpecError: the file is missing, is not valid TOML, or fails validation.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise SpecError("no such fit file", file=path)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"not valid TOML: {exc}", file=path) from exc
    return parse_spec(data, path)


def default_spec_path() -> pathlib.Path:
    """The embedded default fit, `fits/phong_sphere.toml`."""
    return pathlib.Path(str(resources.files("lumo.fits") / "phong_sphere.toml"))
