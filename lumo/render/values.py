"""The fitted parameters' values in the scenes of a fit.

The parameter vector `x` has one entry per `Component`: a Float key takes one, a
Color3f key three. Values reach the kernels as opaque variables (`dr.opaque`), never as
literals, so a new `x` reuses the kernels compiled for the first one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.errors import SceneError
from lumo.render.scene import check_key


@dataclasses.dataclass(frozen=True)
class Component:
    """One entry of the parameter vector: a scene key and, for colours, a channel."""

    key: str
    channel: int | None  # None for a Float parameter, 0..2 for a Color3f one

    @property
    def label(self) -> str:
        return self.key if self.channel is None else f"{self.key}[{'rgb'[self.channel]}]"


class SceneValues:
    """The values of the `keys` in every one of `scenes`, written and read as one vector.

    Arguments:
        scenes: the scenes; keys: `mi.traverse` keys of Float or Color3f parameters,
            present in every scene; source: the fit file, for errors.

    Raises:
        SceneError: a key is missing from a scene, or is not a Float or Color3f.
    """

    def __init__(self, scenes: Sequence[mi.Scene], keys: Sequence[str], source=None):
        self.keys = list(keys)
        self.params = [mi.traverse(s) for s in scenes]
        self.components: list[Component] = []
        for key in self.keys:
            for params in self.params:
                check_key(params, key, file=source)
            value = self.params[0][key]
            if not dr.is_array_v(value):
                shown = " ".join(repr(value).split())
                shown = shown if len(shown) <= 60 else shown[:57] + "..."
                raise SceneError(
                    f"parameter '{key}' is a plain {type(value).__name__} in Mitsuba "
                    f"({shown}), which Mitsuba does not differentiate (its "
                    f"{self.params[0].properties[key][2].class_name()} keeps it outside "
                    f"Dr.Jit); lumo fits Float and Color3f values and bitmaps' texels "
                    f"(`<texture>.data`)", file=source)
            if isinstance(value, mi.Color3f):
                self.components += [Component(key, c) for c in range(3)]
            elif isinstance(value, mi.Float) and dr.width(value) == 1:
                self.components.append(Component(key, None))
            elif isinstance(self.params[0].properties[key][2], mi.Texture):
                raise SceneError(
                    f"parameter '{key}' is a texture's texels ({dr.width(value)} values); "
                    f"a Renderer's keys take one value each (Float or Color3f): `lumo.fit` "
                    f"fits texels (lumo.fitting.texels)", file=source)
            else:
                raise SceneError(
                    f"parameter '{key}' is a {type(value).__name__} of width "
                    f"{dr.width(value)}; lumo fits Float and Color3f values", file=source)
        # The fitted keys alone, for `assign`: an update schedules every key it holds.
        self._fitted = []
        for params in self.params:
            fitted = params.copy()
            fitted.keep(self.keys)
            self._fitted.append(fitted)
        # Scenes that hold a replayed frozen pass's leaves, with the values they stand
        # for, written back before the scenes are next read (`write_back`).
        self._deferred: dict[int, list] = {}

    @property
    def size(self) -> int:
        """The length of the parameter vector."""
        return len(self.components)

    def current(self) -> np.ndarray:
        """The parameter vector as the (first) scene holds it now."""
        self.write_back()
        x = []
        for comp in self.components:
            value = np.array(self.params[0][comp.key], dtype=np.float64).reshape(-1)
            x.append(value[0] if comp.channel is None else value[comp.channel])
        return np.array(x)

    def assign(self, values, only: int | None = None) -> None:
        """Write Dr.Jit `mi.Float` values (one per component) into every scene (or
        into scene `only`)."""
        if len(values) != self.size:
            raise ValueError(f"expected {self.size} parameter values, got {len(values)}")
        by_key: dict[str, list] = {}
        for comp, v in zip(self.components, values, strict=True):
            by_key.setdefault(comp.key, []).append(v)
        for i in range(len(self.params)) if only is None else [only]:
            params = self._fitted[i]
            for key, vs in by_key.items():
                params[key] = mi.Color3f(*vs) if len(vs) == 3 else vs[0]
            params.update()
            self._deferred.pop(i, None)

    def assign_vector(self, x: np.ndarray, grad_index: int | None = None):
        """Write `x` into every scene as opaque values; enable the gradient of entry
        `grad_index` and return it (else None)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if x.shape != (self.size,):
            raise ValueError(f"expected {self.size} parameter values, got shape {x.shape}")
        values = [dr.opaque(mi.Float, float(v)) for v in x]
        if grad_index is not None:
            dr.enable_grad(values[grad_index])
        self.assign(values)
        return None if grad_index is None else values[grad_index]

    def assign_tangent(self, values, i: int, k: int) -> None:
        """Write `values` into scene `i`, the key of component `k` with its gradient
        enabled and set to that component's unit tangent (the others' keys plain), and
        the tangent carried into what the scene derives from it: the input a forward
        render (`render_forward`) differentiates."""
        self.assign(values, only=i)
        component = self.components[k]
        params = self._fitted[i]
        value = type(params[component.key])(dr.detach(params[component.key]))
        dr.enable_grad(value)
        if component.channel is None:
            dr.set_grad(value, 1.0)
        else:
            dr.set_grad(value, mi.Color3f(*[float(c == component.channel) for c in range(3)]))
        params[component.key] = value
        params.update()
        # What the update derived from the value inside the scene's objects (a BSDF's
        # sampling weights) takes its tangent now: a render's BSDF calls are isolated
        # from the edges to them.
        dr.enqueue(dr.ADMode.Forward, value)
        dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)

    def attach(self, values, i: int) -> list:
        """Fresh leaves with gradients from `values`, written into scene `i` only: the
        graph of one scene's pass, whose edges are kept, must not reach into
        another's."""
        leaves = [mi.Float(v) for v in values]
        for leaf in leaves:
            dr.enable_grad(leaf)
        self.assign(leaves, only=i)
        return leaves

    def defer(self, i: int, values) -> None:
        """Scene `i` holds a replayed pass's leaves (those of its recording), not
        `values`: they are written back only when the scene is next read, not at every
        step of a fit."""
        self._deferred[i] = values

    def write_back(self) -> None:
        """Give every scene left holding a replayed pass's leaves its values."""
        for i, values in list(self._deferred.items()):
            self.assign(values, only=i)

    def replaced(self, i: int) -> list:
        """The values scene `i` holds now for the fitted keys (which a pass replaces)."""
        return [self.params[i][key] for key in self.keys]
