"""Fit definitions: a TOML file (or Python values) becomes one validated, frozen `FitSpec`.

The format: `TEMPLATE`, an annotated fit file of every table and key with its default
(README's "Fit files" is the same text, tested).

Modules:
    schema: the dataclasses `FitSpec`, `TargetSpec`, `ParameterSpec`, `SolverSpec`, `RenderSpec`, their defaults and `KEYS`, the names a key takes (`METHODS`, `TRANSFORM_NAMES`, `SAMPLERS`) and `TEMPLATE`; nothing of the fit pipeline
    reader: `load_spec`, `parse_spec` (a fit file into a `FitSpec`, every error naming file and field) and `validate_spec` (a `FitSpec` built in Python)
    writer: `spec_data`, a `FitSpec` back into its fit file's tables
"""

from lumo.fitting.spec.reader import (
    default_spec_path,
    load_spec,
    memory_size,
    parse_spec,
    validate_spec,
)
from lumo.fitting.spec.schema import (
    KEYS,
    METHODS,
    SAMPLERS,
    TEMPLATE,
    TRANSFORM_NAMES,
    FitSpec,
    ParameterSpec,
    RenderSpec,
    SolverSpec,
    TargetSpec,
    default_memory_limit,
    default_transform,
)
from lumo.fitting.spec.writer import spec_data

__all__ = [
    "KEYS",
    "METHODS",
    "SAMPLERS",
    "TEMPLATE",
    "TRANSFORM_NAMES",
    "FitSpec",
    "ParameterSpec",
    "RenderSpec",
    "SolverSpec",
    "TargetSpec",
    "default_memory_limit",
    "default_spec_path",
    "default_transform",
    "load_spec",
    "memory_size",
    "parse_spec",
    "spec_data",
    "validate_spec",
]
