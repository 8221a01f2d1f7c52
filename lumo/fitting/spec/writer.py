"""Writing a fit back: a `FitSpec` as the tables of its fit file (`spec_data`), which
`parse_spec` reads into the same `FitSpec`."""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any

from lumo.errors import SpecError
from lumo.fitting.spec.schema import FitSpec, ParameterSpec, TargetSpec


def _target(t: TargetSpec) -> dict[str, Any]:
    """A `[[targets]]` table; its own parameters are added by `_parameter`."""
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
    for key in ("transfer", "intensity", "clip"):
        value = getattr(t, key)
        if value is not None:
            target[key] = list(value) if isinstance(value, tuple) else value
    return target


def _parameter(p: ParameterSpec) -> dict[str, Any]:
    """A `[parameters.NAME]` table."""
    entry: dict[str, Any] = {"key": p.key, "bounds": list(p.bounds), "transform": p.transform}
    if p.smoothness:
        entry["smoothness"] = p.smoothness
    for name in ("init", "truth"):
        value = getattr(p, name)
        if isinstance(value, pathlib.Path):
            entry[name] = str(value)
        elif value is not None:
            entry[name] = list(value) if isinstance(value, tuple) else value
    return entry


def spec_data(spec: FitSpec) -> dict[str, Any]:
    """The fit file's tables for `spec`, as `tomllib` reads them: `parse_spec`'s
    inverse.

    Raises:
        SpecError: a parameter's `target` is not the index of one of the fit's targets.
    """
    data: dict[str, Any] = {
        "scene": {"file": str(spec.scene), "set": dict(spec.scene_set)},
        "targets": [_target(t) for t in spec.targets],
        "parameters": {},
        "solver": dataclasses.asdict(spec.solver),
        "render": {k: v for k, v in dataclasses.asdict(spec.render).items() if v is not None},
    }
    for p in spec.parameters:
        if p.target is not None and not 0 <= p.target < len(data["targets"]):
            raise SpecError(f"target {p.target} of parameter '{p.name}' is not one of the "
                            f"fit's {len(data['targets'])} targets", file=spec.source,
                            field=f"parameters.{p.name}.target")
        into = data["parameters"] if p.target is None else \
            data["targets"][p.target].setdefault("parameters", {})
        into[p.name] = _parameter(p)
    if isinstance(data["render"].get("resolution"), tuple):
        data["render"]["resolution"] = list(data["render"]["resolution"])
    return data
