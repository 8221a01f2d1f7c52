"""Suites: one TOML file that defines many fits, as cases over a base fit.

A file in `fits/` is one fit (the format of `lumo.fitting.spec`) or a suite. A suite has a
`[suite]` table; the rest of the file, if any, is the base fit (or changes to the
`base` file), and every case is that base with the case's overrides merged in:

    [suite]
    base = "phong_sphere.toml"      # optional: a fit file to start from (relative to
                                    #   this file; it must be a valid fit on its own)
    name = "phong_grid"             # optional: the results folder (default: file stem)

    [scene.set]                     # optional: fit tables that change the base for
    resolution = 24                 #   every case (paths relative to this file)

    [[suite.cases]]                 # a list of named cases, each a set of overrides
    name = "blinn"
    scene.set = { lobe = "half", normalization = "lecture" }

    [suite.grid]                    # and/or a grid: the cross product of its axes,
    "parameters.ks.truth" = [0.2, 0.7]   # each a dotted path into the fit and the list
    "parameters.n.truth" = [8, 150]      # of values it takes

With both `cases` and `grid`, every case is crossed with every grid point. Merging is
recursive for tables and replaces everything else: an override of `targets` (an array)
gives the whole array. A grid point is named after its values (`ks.truth=0.2,n.truth=8`:
each axis by its path less the table it is in, `parameters`, `scene.set`, `solver` or
`render`), and a case crossed with a grid point is `<case>_<point>`. Each merged case
is validated by `lumo.fitting.spec.parse_spec`; an error names the file, the case and the field.

What a batch runs is a list of `Case`s: `suite/case` (its folder under the results) for
the cases of a suite, `stem` for a file that is one fit.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import pathlib
import re
import tomllib
from collections.abc import Iterable
from typing import Any

from lumo.errors import SpecError, did_you_mean
from lumo.fitting.spec import FitSpec, load_spec, parse_spec

_SUITE = {"name", "base", "cases", "grid"}
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._=,+-]*")
_UNSAFE = re.compile(r"[^A-Za-z0-9._=,+-]")
# The fields of a fit file that hold paths (relative to the file they are written in).
_PATHS = (("scene", "file"),)
_TARGET_PATHS = ("image", "mask", "reference")
# The tables a grid axis's name leaves out.
_PREFIXES = (("scene", "set"), ("parameters",), ("scene",), ("solver",), ("render",))


class SuiteError(SpecError):
    """A suite is invalid, or one of its cases is: names the file, the case and the field."""

    def __init__(self, message: str, *, file: object = None, case: str | None = None,
                 field: str | None = None):
        super().__init__(message, file=file, field=field)
        self.case = case
        where = ", ".join(x for x in (self.file, case and f"case '{case}'",
                                      field and f"field '{field}'") if x)
        self.args = (f"{where}: {message}" if where else message,)


@dataclasses.dataclass(frozen=True)
class Case:
    """One fit of a batch.

    Attributes:
        name: `suite/case`, or the file's stem for a file that is one fit; the fit's
            folder under the batch's results.
        spec: the validated fit.
        definition: the fit's table after merging (as `parse_spec` read it), recorded
            beside the result so that a changed definition is run again.
    """

    name: str
    spec: FitSpec
    definition: dict[str, Any] = dataclasses.field(repr=False)


def load_cases(path) -> tuple[Case, ...]:
    """The fits of one file: itself if it is one fit, else its suite's cases.

    Raises:
        SpecError: the file is missing or not valid TOML, or a fit fails validation.
        SuiteError: the `[suite]` table or one of its cases is invalid.
    """
    path = pathlib.Path(path)
    data = _read_toml(path)
    if "suite" not in data:
        spec = load_spec(path)
        return (Case(_check_name(path.stem, path, "file name"), spec, data),)
    suite = data.pop("suite")
    if not isinstance(suite, dict):
        raise SuiteError(f"expected a table, got {suite!r}", file=path, field="suite")
    for key in suite:
        if key not in _SUITE:
            raise SuiteError(f"unknown key '{key}'{did_you_mean(key, _SUITE)}", file=path,
                             field=f"suite.{key}")
    name = suite.get("name", path.stem)
    if not isinstance(name, str):
        raise SuiteError(f"expected a name, got {name!r}", file=path, field="suite.name")
    name = _check_name(name, path, "suite.name")
    base = _merge(_base(suite, path), data, path, None)

    cases = _cases(suite.get("cases"), path)
    points = _grid(suite.get("grid"), path)
    if cases is None and points is None:
        raise SuiteError("a suite needs `[[suite.cases]]`, a `[suite.grid]`, or both",
                         file=path, field="suite")
    combined = []
    for (case_name, case), (point_name, point) in itertools.product(
            cases or [("", {})], points or [("", [])]):
        label = "_".join(n for n in (case_name, point_name) if n)
        merged = _merge(base, case, path, label)
        for keys, value in point:
            merged = _merge(merged, _nest(keys, value), path, label)
        combined.append((label, merged))

    seen: set[str] = set()
    out = []
    for label, merged in combined:
        if label in seen:
            raise SuiteError("two cases have this name", file=path, case=label)
        seen.add(label)
        try:
            spec = parse_spec(merged, path)
        except SpecError as exc:
            raise SuiteError(_message(exc), file=exc.file or path, case=label,
                             field=exc.field) from exc
        out.append(Case(f"{name}/{label}", spec, merged))
    return tuple(out)


def collect_cases(paths: Iterable) -> tuple[Case, ...]:
    """The fits of files and directories (each directory's `*.toml`, sorted), in order.

    Raises:
        SpecError, SuiteError: as `load_cases`; also a missing path, a directory with no
            fit file, and two fits with one name (two files with one stem or suite name).
    """
    cases: list[Case] = []
    where: dict[str, pathlib.Path] = {}
    for item in paths:
        item = pathlib.Path(item)
        if item.is_dir():
            files = sorted(item.glob("*.toml"))
            if not files:
                raise SpecError("no fit file (*.toml) in this directory", file=item)
        elif item.exists():
            files = [item]
        else:
            raise SpecError("no such fit file or directory", file=item)
        for file in files:
            if file.resolve() in where.values():
                continue  # named twice (a file and its directory): run it once
            for case in load_cases(file):
                other = where.get(case.name)
                if other is not None:
                    raise SuiteError(f"a fit of {other} has the same name; rename one "
                                     f"(`[suite] name = ...`)", file=file, case=case.name)
                where[case.name] = file.resolve()
                cases.append(case)
    return tuple(cases)


# --------------------------------------------------------------------------------------
# Reading the suite table
# --------------------------------------------------------------------------------------


def _read_toml(path: pathlib.Path) -> dict:
    if not path.is_file():
        raise SpecError("no such fit file", file=path)
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"not valid TOML: {exc}", file=path) from exc


def _check_name(name: str, file: pathlib.Path, field: str) -> str:
    if not _NAME.fullmatch(name):
        raise SuiteError(f"{name!r} cannot name a results folder: use letters, digits and "
                         f"._=,+- (not first)", file=file, field=field)
    return name


def _base(suite: dict, path: pathlib.Path) -> dict:
    """The `base` fit file's table, its paths made absolute, or {} without one."""
    if "base" not in suite:
        return {}
    value = suite["base"]
    if not isinstance(value, str) or not value:
        raise SuiteError(f"expected a fit file, got {value!r}", file=path, field="suite.base")
    file = path.parent / value
    data = _read_toml(file)
    if "suite" in data:
        raise SuiteError(f"{value} is a suite; a base must be one fit", file=path,
                         field="suite.base")
    load_spec(file)  # the base is a fit on its own: its errors name its own file
    return _rebase(data, file.parent.absolute())


def _rebase(data: dict, directory: pathlib.Path) -> dict:
    """`data` with its relative paths made absolute, so that they still name the same
    files once merged into a suite elsewhere (`parse_spec` reads paths relative to the
    suite file)."""
    data = copy.deepcopy(data)

    def fix(table: Any, key: str) -> None:
        if isinstance(table, dict) and isinstance(table.get(key), str):
            p = pathlib.Path(table[key])
            if not p.is_absolute():
                table[key] = str(directory / p)

    for outer, key in _PATHS:
        fix(data.get(outer), key)
    for target in data.get("targets", []) if isinstance(data.get("targets"), list) else []:
        for key in _TARGET_PATHS:
            fix(target, key)
    return data


def _cases(value: Any, path: pathlib.Path) -> list[tuple[str, dict]] | None:
    if value is None:
        return None
    if not isinstance(value, list) or not value:
        raise SuiteError("expected one or more [[suite.cases]] tables", file=path,
                         field="suite.cases")
    out = []
    for i, case in enumerate(value):
        field = f"suite.cases[{i}]"
        if not isinstance(case, dict):
            raise SuiteError(f"expected a table, got {case!r}", file=path, field=field)
        case = dict(case)
        name = case.pop("name", None)
        if not isinstance(name, str):
            raise SuiteError("every case needs `name = \"...\"`" if name is None
                             else f"expected a name, got {name!r}", file=path,
                             field=f"{field}.name")
        out.append((_check_name(name, path, f"{field}.name"), case))
    return out


def _grid(value: Any, path: pathlib.Path) -> list[tuple[str, list]] | None:
    """The grid's points in order, each `(name, [(keys, value), ...])`."""
    if value is None:
        return None
    if not isinstance(value, dict) or not value:
        raise SuiteError("expected a table of `path = [values]`", file=path, field="suite.grid")
    axes: list[tuple[tuple[str, ...], list]] = []

    def walk(table: dict, prefix: tuple[str, ...]) -> None:
        for key, item in table.items():
            keys = prefix + tuple(key.split("."))
            if isinstance(item, dict):
                walk(item, keys)
                continue
            field = "suite.grid." + ".".join(keys)
            if not isinstance(item, list) or not item:
                raise SuiteError(f"expected a list of the values to try, got {item!r}",
                                 file=path, field=field)
            axes.append((keys, item))

    walk(value, ())
    labels = _labels([keys for keys, _ in axes])
    points = []
    for values in itertools.product(*(v for _, v in axes)):
        name = ",".join(f"{label}={_value_name(v)}"
                        for label, v in zip(labels, values, strict=True))
        points.append((name, [(keys, v) for (keys, _), v in zip(axes, values, strict=True)]))
    return points


def _labels(paths: list[tuple[str, ...]]) -> list[str]:
    """Short names for grid axes: the path less the table it is in (`ks.truth` for
    `parameters.ks.truth`, `lobe` for `scene.set.lobe`), or the whole path where two
    short names would be the same."""
    short = []
    for keys in paths:
        for prefix in _PREFIXES:
            if keys[:len(prefix)] == prefix and len(keys) > len(prefix):
                keys = keys[len(prefix):]
                break
        short.append(".".join(keys))
    return [s if short.count(s) == 1 else ".".join(keys) for s, keys in zip(short, paths,
                                                                           strict=True)]


def _value_name(value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, list):
        text = "-".join(_value_name(v) for v in value)
    elif isinstance(value, dict):
        text = "-".join(_value_name(v) for v in value.values())
    else:
        text = str(value)
    return _UNSAFE.sub("_", text)


# --------------------------------------------------------------------------------------
# Merging
# --------------------------------------------------------------------------------------


def _nest(keys: tuple[str, ...], value: Any) -> dict:
    for key in reversed(keys):
        value = {key: value}
    return value


def _merge(base: dict, override: dict, path: pathlib.Path, case: str | None,
           prefix: str = "") -> dict:
    """`base` with `override` merged in: tables recursively, any other value replaced."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        field = f"{prefix}{key}"
        if isinstance(value, dict) and key in out and not isinstance(out[key], dict):
            kind = "an array" if isinstance(out[key], list) else "a value"
            raise SuiteError(f"cannot merge a table into {kind}; give the whole value",
                             file=path, case=case, field=field)
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value, path, case, f"{field}.")
        else:
            out[key] = copy.deepcopy(value)
    return out


def _message(exc: SpecError) -> str:
    """A `SpecError`'s message without the file and field it starts with."""
    text = str(exc)
    where = ", ".join(x for x in (exc.file, exc.field and f"field '{exc.field}'") if x)
    return text[len(where) + 2:] if where and text.startswith(f"{where}: ") else text
