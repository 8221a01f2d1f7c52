"""Fit definitions: a TOML file (or Python values) becomes one validated, frozen `FitSpec`.

The format: `TEMPLATE`, an annotated fit file of every table and key with its default
(README's "Fit files" is the same text, tested).

Modules:
    schema: the tables' dataclasses, their defaults and `KEYS`, the names, `TEMPLATE`.
    reader: `load_spec`, `parse_spec` and `validate_spec`, errors naming the field.
    writer: `spec_data`, a `FitSpec` back into its fit file's tables.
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
    TRANSFERS,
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
    "TRANSFERS",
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
