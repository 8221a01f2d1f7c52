"""lumo's Mitsuba plugins, installed as `lumo.plugins`.

Each module defines its classes against the *current* Mitsuba variant (`mi.BSDF` is a
different class in each variant) and registers them at its bottom. So `register()`
executes every module afresh for the variant that is active; lumo calls it whenever
the variant changes (`lumo.render.backend`).

Modules:
    phong: `lumo_phong`, the Phong/Blinn BSDF.
    cooktorrance: `lumo_cooktorrance`, the Cook-Torrance BSDF.
    hall: `lumo_hall`, Hall's reflection-transmission BSDF.
    blend: `lumo_blend`, the two early transparency models.
    whitted: `lumo_whitted`, Whitted's and Hall's deterministic ray tracing.
    protocol: the contracts (lobes, the interaction a BSDF reads, trace-once).
    scene: what a scene's shapes and BSDFs ask of an integrator.
    _trace_once: the trace-once plumbing (`TraceOnce`) an integrator's recursion gets.
    _mixture: the plumbing the two reflection BSDFs share (a Lambertian lobe mixed in).
    _properties: reading and checking plugin properties, shared by the BSDFs.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import mitsuba as mi

PLUGINS = {
    "lumo_phong": "phong",
    "lumo_whitted": "whitted",
    "lumo_cooktorrance": "cooktorrance",
    "lumo_hall": "hall",
    "lumo_blend": "blend",
}
_registered: set[str] = set()


def register() -> None:
    """Register every lumo plugin with the active Mitsuba variant (idempotent)."""
    variant = mi.variant()
    # The integrator derives from `mi.ad`, which only the AD variants have.
    if variant is None or "_ad_" not in variant or variant in _registered:
        return
    here = pathlib.Path(__file__).parent
    for module_name in sorted(set(PLUGINS.values())):
        spec = importlib.util.spec_from_file_location(
            f"lumo.plugins._{module_name}_{variant}", here / f"{module_name}.py"
        )
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # as an import leaves it (dataclasses look it up)
        spec.loader.exec_module(module)
    _registered.add(variant)
