"""Reading a fit file: TOML, or the dict TOML gives, into a validated `FitSpec`, one
function per table; every error names the file, the field and the value."""

from __future__ import annotations

import math
import pathlib
import re
import tomllib
from importlib import resources
from typing import Any, NoReturn

from lumo.errors import SpecError, did_you_mean
from lumo.fitting.spec.schema import (
    KEYS,
    METHODS,
    SAMPLERS,
    TRANSFERS,
    TRANSFORM_NAMES,
    FitSpec,
    ParameterSpec,
    RenderSpec,
    Scalar,
    SolverSpec,
    TargetSpec,
    default_transform,
)
from lumo.fitting.spec.writer import spec_data

# Where a fit file leaves a key out, it takes the dataclass's default.
_TARGET, _SOLVER, _RENDER = TargetSpec(), SolverSpec(), RenderSpec()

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


class _Reader:
    """Typed access to a parsed TOML table, naming file and field in every error."""

    def __init__(self, file: pathlib.Path | None):
        self.file = file

    def fail(self, field: str, message: str) -> NoReturn:
        raise SpecError(message, file=self.file, field=field)

    def keys(self, table: dict, allowed: tuple[str, ...], field: str) -> None:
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


def _scene(r: _Reader, data: dict) -> tuple[pathlib.Path, dict]:
    """`[scene]`: the scene's file and its `$name` values (`[scene.set]`)."""
    scene = r.table(data, "scene", "scene", required=True)
    r.keys(scene, KEYS["scene"], "scene")
    if "file" not in scene:
        r.fail("scene.file", "missing")
    return r.path(scene["file"], "scene.file"), r.table(scene, "set", "scene.set")


def _targets_data(r: _Reader, data: dict) -> list:
    """The `[[targets]]` tables as TOML gives them: one or more."""
    targets = data.get("targets")
    if not isinstance(targets, list) or not targets:
        r.fail("targets", "expected one or more [[targets]] tables")
    return targets


def _target(r: _Reader, t: Any, field: str) -> TargetSpec:
    """One `[[targets]]` table, its own parameters aside (`_parameters`)."""
    if not isinstance(t, dict):
        r.fail(field, f"expected a table, got {t!r}")
    r.keys(t, KEYS["targets"], field)
    synthetic = t.get("synthetic", _TARGET.synthetic)
    if not isinstance(synthetic, bool):
        r.fail(f"{field}.synthetic", f"expected true or false, got {synthetic!r}")
    has_image = "image" in t
    if synthetic + has_image + ("reference" in t) != 1:
        r.fail(field, "give exactly one of `image = \"...\"`, `synthetic = true` and "
                      "`reference = \"...\"`")
    if "reference_set" in t and "reference" not in t:
        r.fail(f"{field}.reference_set", "values for a reference scene: give `reference`")
    weight = r.number(t.get("weight", _TARGET.weight), f"{field}.weight")
    if weight <= 0:
        r.fail(f"{field}.weight", f"must be > 0, got {weight}")
    noise = r.number(t.get("noise", _TARGET.noise), f"{field}.noise")
    if noise < 0:
        r.fail(f"{field}.noise", f"must be >= 0, got {noise}")
    if noise > 0 and not synthetic:
        r.fail(f"{field}.noise", "noise is added to synthetic targets only")
    for key in ("transfer", "intensity", "clip"):
        if key in t and not has_image:
            r.fail(f"{field}.{key}", f"{key} is an image file's: give `image`")
    transfer = t.get("transfer", _TARGET.transfer)
    if transfer is not None and transfer not in TRANSFERS:
        r.fail(f"{field}.transfer", f"expected one of {', '.join(TRANSFERS)}, got "
                                    f"{transfer!r}{did_you_mean(str(transfer), TRANSFERS)}")
    intensity = None
    if "intensity" in t:
        intensity = _positive_scalar(r, t["intensity"], f"{field}.intensity")
    clip = None
    if "clip" in t:
        clip = r.number(t["clip"], f"{field}.clip")
        if not clip > 0:
            r.fail(f"{field}.clip", f"must be > 0 (inf for none), got {clip}")
    return TargetSpec(
        image=r.path(t["image"], f"{field}.image") if has_image else None,
        synthetic=synthetic,
        set=r.table(t, "set", f"{field}.set"),
        mask=r.path(t["mask"], f"{field}.mask") if "mask" in t else None,
        weight=weight,
        noise=noise,
        noise_seed=r.integer(t.get("noise_seed", _TARGET.noise_seed), f"{field}.noise_seed", 0),
        reference=r.path(t["reference"], f"{field}.reference") if "reference" in t else None,
        reference_set=r.table(t, "reference_set", f"{field}.reference_set"),
        transfer=transfer,
        intensity=intensity,
        clip=clip,
    )


def _positive_scalar(r: _Reader, value: Any, field: str) -> float | tuple[float, ...]:
    """A number or three (RGB), each > 0."""
    values = value if isinstance(value, list) else [value]
    if len(values) not in (1, 3):
        r.fail(field, f"expected a number or 3 (RGB), got {value!r}")
    numbers = tuple(r.number(v, field) for v in values)
    if not all(0 < v < math.inf for v in numbers):
        r.fail(field, f"each must be > 0 and finite, got {value!r}")
    return numbers[0] if len(numbers) == 1 else numbers


def _bounds(r: _Reader, p: dict, field: str) -> tuple[float, float]:
    bounds = p["bounds"]
    if not isinstance(bounds, list) or len(bounds) != 2:
        r.fail(f"{field}.bounds", f"expected [lo, hi], got {bounds!r}")
    lo, hi = (r.number(b, f"{field}.bounds") for b in bounds)
    if not lo < hi:
        r.fail(f"{field}.bounds", f"lo must be < hi, got [{lo}, {hi}]")
    return lo, hi


def _start_and_truth(r: _Reader, p: dict, field: str, lo: float, hi: float):
    """`init` and `truth` (None where absent), numbers within the bounds with as many
    components each, or images of a texture map's texels (`lumo.fitting.texels`, which
    checks them against the map and the bounds)."""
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
    return init, truth


def _transform(r: _Reader, p: dict, field: str, lo: float, hi: float) -> str:
    transform = p.get("transform", default_transform((lo, hi)))
    if transform not in TRANSFORM_NAMES:
        r.fail(
            f"{field}.transform",
            f"unknown transform {transform!r}{did_you_mean(str(transform), TRANSFORM_NAMES)}",
        )
    if transform == "log" and lo <= 0:
        r.fail(f"{field}.transform", f"log needs bounds above 0, got [{lo}, {hi}]")
    if transform in ("bounded", "fold") and not (math.isfinite(lo) and math.isfinite(hi)):
        r.fail(f"{field}.transform", f"{transform} needs finite bounds")
    return transform


def _parameter(r: _Reader, name: str, p: Any, field: str,
               target: int | None = None) -> ParameterSpec:
    """One `[parameters.NAME]` table (or a target's own, `target` its index)."""
    if "[" in name or "]" in name:
        r.fail(field, f"a parameter's name takes no brackets, got {name!r}: results "
               f"name a colour's components name[r], name[g], name[b]")
    if not isinstance(p, dict):
        r.fail(field, f"expected a table, got {p!r}")
    r.keys(p, KEYS["parameters"], field)
    for required in ("key", "init", "bounds"):
        if required not in p:
            r.fail(f"{field}.{required}", "missing")
    if not isinstance(p["key"], str) or not p["key"]:
        r.fail(f"{field}.key", f"expected a mi.traverse key, got {p['key']!r}")
    lo, hi = _bounds(r, p, field)
    init, truth = _start_and_truth(r, p, field, lo, hi)
    transform = _transform(r, p, field, lo, hi)
    smoothness = r.number(p.get("smoothness", ParameterSpec.smoothness), f"{field}.smoothness")
    if smoothness < 0:
        r.fail(f"{field}.smoothness", f"must be >= 0, got {smoothness}")
    return ParameterSpec(name, p["key"], init, (lo, hi), truth, transform, smoothness, target)


def _parameters(r: _Reader, data: dict, targets: list) -> list[ParameterSpec]:
    """`[parameters.NAME]` and the targets' own `[targets.parameters.NAME]`: one or
    more, their names unique across the fit, a key fitted for every target nowhere a
    target's own."""
    parameters = [_parameter(r, name, p, f"parameters.{name}")
                  for name, p in r.table(data, "parameters", "parameters").items()]
    for i, t in enumerate(targets):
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
    return parameters


def _solver(r: _Reader, data: dict) -> SolverSpec:
    """`[solver]`."""
    s = r.table(data, "solver", "solver")
    r.keys(s, KEYS["solver"], "solver")
    method = s.get("method", _SOLVER.method)
    if method not in METHODS:
        r.fail("solver.method", f"unknown method {method!r}{did_you_mean(str(method), METHODS)}")
    return SolverSpec(
        method=method,
        max_steps=r.integer(s.get("max_steps", _SOLVER.max_steps), "solver.max_steps", 1),
        rtol=r.number(s.get("rtol", _SOLVER.rtol), "solver.rtol"),
        atol=r.number(s.get("atol", _SOLVER.atol), "solver.atol"),
        learning_rate=r.number(s.get("learning_rate", _SOLVER.learning_rate),
                               "solver.learning_rate"),
        learning_rate_decay=r.number(s.get("learning_rate_decay", _SOLVER.learning_rate_decay),
                                     "solver.learning_rate_decay"),
        adam_integrator=_optional_name(r, s, "adam_integrator", "solver"),
        coarse=r.boolean(s.get("coarse", _SOLVER.coarse), "solver.coarse"),
        restarts=r.integer(s.get("restarts", _SOLVER.restarts), "solver.restarts", 0),
    )


def _resolution(r: _Reader, value: Any) -> tuple[int, int] | None:
    """`[render] resolution`: `[width, height]`, or one number for both."""
    if value is None:
        return None
    if isinstance(value, int):
        value = [value, value]
    if not isinstance(value, list) or len(value) != 2:
        r.fail("render.resolution", f"expected [width, height], got {value!r}")
    width, height = (r.integer(v, "render.resolution", 1) for v in value)
    return width, height


def _render(r: _Reader, data: dict) -> RenderSpec:
    """`[render]`."""
    d = r.table(data, "render", "render")
    r.keys(d, KEYS["render"], "render")
    resolution = _resolution(r, d.get("resolution"))
    reseed = r.boolean(d.get("reseed", _RENDER.reseed), "render.reseed")
    specialise = r.boolean(d.get("specialise", _RENDER.specialise), "render.specialise")
    sampler = d.get("sampler", _RENDER.sampler)
    if sampler not in SAMPLERS:
        r.fail("render.sampler", f"expected one of {', '.join(SAMPLERS)}, got {sampler!r}"
               f"{did_you_mean(str(sampler), SAMPLERS)}")
    memory_limit = None
    if "memory_limit" in d:
        memory_limit = memory_size(d["memory_limit"])
        if memory_limit is None:
            r.fail("render.memory_limit", f"expected a size such as \"2GiB\" or \"800MB\", "
                   f"or a number of bytes, got {d['memory_limit']!r}")
    return RenderSpec(
        specialise=specialise,
        sampler=sampler,
        memory_limit=memory_limit,
        decorrelate=r.boolean(d.get("decorrelate", _RENDER.decorrelate), "render.decorrelate"),
        spp=r.integer(d.get("spp", _RENDER.spp), "render.spp", 1),
        seed=r.integer(d.get("seed", _RENDER.seed), "render.seed", 0),
        resolution=resolution,
        reseed=reseed,
        target_spp=(None if "target_spp" not in d
                    else r.integer(d["target_spp"], "render.target_spp", 1)),
        target_seed=(None if "target_seed" not in d
                     else r.integer(d["target_seed"], "render.target_seed", 0)),
    )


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
    r.keys(data, KEYS[""], "")
    scene_file, scene_set = _scene(r, data)
    targets_data = _targets_data(r, data)
    targets = [_target(r, t, f"targets[{i}]") for i, t in enumerate(targets_data)]
    parameters = _parameters(r, data, targets_data)
    return FitSpec(
        scene=scene_file,
        targets=tuple(targets),
        parameters=tuple(parameters),
        scene_set=dict(scene_set),
        solver=_solver(r, data),
        render=_render(r, data),
        source=file,
    )


def validate_spec(spec: FitSpec) -> FitSpec:
    """Check a `FitSpec` built in Python (not read by `parse_spec`) as a file would be.

    Raises:
        SpecError: the same errors `parse_spec` raises for the same values.
    """
    parse_spec(spec_data(spec), spec.source)
    return spec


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
