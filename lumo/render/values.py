"""The fitted parameters' values in the scenes of a fit.

The parameter vector `x` has one entry per `Component`: a Float key takes one, a
Color3f or Point3f key (a point light's `position`) three. A key applies to every
scene, or to one (a target's own light). Values reach the kernels as opaque variables
(`dr.opaque`), never as literals, so a new `x` reuses the kernels compiled for the
first one.

Keys of lumo's own, which `mi.traverse` does not list, place emitters through their
`to_world` (`TRANSFORMED`): a directional light's direction, `<light>.theta`, the angle
in degrees of the direction toward the light from +z, and `<light>.phi`, its azimuth in
degrees about +z from +x toward +y (`DIRECTION`; the light shines along its +z); and a
spot light's `<light>.position` (three components; its orientation kept).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.errors import SceneError
from lumo.render.analysis import moved_light
from lumo.render.scene import check_key

DIRECTION = ("theta", "phi")
# lumo's own keys of an emitter's `to_world`, by the emitter's class name.
TRANSFORMED = {"DirectionalEmitter": DIRECTION, "SpotLight": ("position",)}


def transform_of(params: mi.SceneParameters, key: str) -> str | None:
    """The `to_world` key of the emitter that `key`, one of lumo's own (`TRANSFORMED`),
    places or turns, else None."""
    prefix, _, name = key.rpartition(".")
    transform = f"{prefix}.to_world"
    if key in params or transform not in params:
        return None
    owner = params.properties[transform][2]
    return transform if (isinstance(owner, mi.Emitter) and
                         name in TRANSFORMED.get(owner.class_name(), ())) else None


def own_keys(scene: mi.Scene, params: mi.SceneParameters) -> list[str]:
    """The keys lumo fits in `scene` that Mitsuba does not list as differentiable: an
    emitter's angles and place written as its `to_world` (`TRANSFORMED`), and a light
    position that the integrator lights anew (`lumo.render.analysis.moved_light`; Mitsuba
    flags a point light's `position` non-differentiable)."""
    keys = []
    for emitter in scene.emitters():
        if not emitter.id():  # unnamed: `mi.traverse` names it by its address
            continue
        names = TRANSFORMED.get(emitter.class_name(), ()) + ("position",)
        keys += [key for key in dict.fromkeys(f"{emitter.id()}.{name}" for name in names)
                 if transform_of(params, key) is not None
                 or moved_light(scene, key) is not None]
    return keys


def _matrix(transform) -> np.ndarray:
    """A `to_world`'s 4 x 4 matrix (float64)."""
    return np.array(transform.matrix, dtype=np.float64).reshape(4, 4)


def angles(matrix: np.ndarray) -> tuple[float, float]:
    """`(theta, phi)` in degrees of the direction toward a directional light whose
    `to_world` has the 4 x 4 `matrix` (it shines along its +z)."""
    return direction_angles(-matrix[:3, 2])


def direction_angles(toward) -> tuple[float, float]:
    """`(theta, phi)` in degrees of the direction `toward` (any length): `DIRECTION`."""
    toward = np.asarray(toward, dtype=np.float64)
    toward = toward / np.linalg.norm(toward)
    return (float(np.degrees(np.arccos(np.clip(toward[2], -1.0, 1.0)))),
            float(np.degrees(np.arctan2(toward[1], toward[0]))))


def shining(theta, phi) -> mi.AffineTransform4f:
    """The `to_world` of a directional light whose direction toward it has the angles
    `theta`, `phi` (degrees, `mi.Float`; attached to them)."""
    t, f = dr.deg2rad(theta), dr.deg2rad(phi)
    toward = mi.Vector3f(dr.sin(t) * dr.cos(f), dr.sin(t) * dr.sin(f), dr.cos(t))
    frame = mi.Frame3f(-toward)
    return mi.AffineTransform4f(mi.Matrix4f(
        frame.s.x, frame.t.x, frame.n.x, 0.0, frame.s.y, frame.t.y, frame.n.y, 0.0,
        frame.s.z, frame.t.z, frame.n.z, 0.0, 0.0, 0.0, 0.0, 1.0))


def standing(rotation: np.ndarray, x, y, z) -> mi.AffineTransform4f:
    """A `to_world` of `rotation` (3 x 3) at the position `(x, y, z)` (`mi.Float`;
    attached to them)."""
    r = rotation.tolist()
    return mi.AffineTransform4f(mi.Matrix4f(
        r[0][0], r[0][1], r[0][2], x, r[1][0], r[1][1], r[1][2], y,
        r[2][0], r[2][1], r[2][2], z, 0.0, 0.0, 0.0, 1.0))


def _axes(value) -> str | None:
    """The names of a fitted 3-vector's components (`rgb`, `xyz`), None for another
    value."""
    return "rgb" if isinstance(value, mi.Color3f) else (
        "xyz" if isinstance(value, mi.Point3f) else None)


@dataclasses.dataclass(frozen=True)
class Component:
    """One entry of the parameter vector: a scene key, for a 3-vector its component
    (`axes[channel]`, `rgb` or `xyz`), and the scene it applies to (None: every one)."""

    key: str
    channel: int | None  # None for a Float parameter, 0..2 for a 3-vector's
    scene: int | None = None
    axes: str = "rgb"

    @property
    def label(self) -> str:
        label = self.key if self.channel is None else f"{self.key}[{self.axes[self.channel]}]"
        return label if self.scene is None else f"{label}@{self.scene}"


class SceneValues:
    """The values of the `keys` in `scenes`, written and read as one vector.

    Arguments:
        scenes: the scenes; keys: `mi.traverse` keys of Float, Color3f or Point3f
            parameters, or a directional light's `theta` and `phi` (`DIRECTION`);
            scopes: per key, the index of the one scene it applies to, or None for
            every scene (the default for all); source: the fit file, for errors.

    Raises:
        SceneError: a key is missing from a scene it applies to, or is not a Float,
            Color3f or Point3f, or one key applies to a scene twice.
    """

    def __init__(self, scenes: Sequence[mi.Scene], keys: Sequence[str], source=None,
                 scopes: Sequence[int | None] | None = None):
        self.keys = list(keys)
        self.scopes = [None] * len(self.keys) if scopes is None else list(scopes)
        self.params = [mi.traverse(s) for s in scenes]
        self.components: list[Component] = []
        # Per key of lumo's own, its emitter's `to_world` key (`transform_of`).
        self.transforms: dict[str, str] = {}
        for key, scope in zip(self.keys, self.scopes, strict=True):
            within = range(len(self.params)) if scope is None else [scope]
            for i in within:
                if transform_of(self.params[i], key) is None:
                    check_key(self.params[i], key, file=source,
                              own=own_keys(scenes[i], self.params[i]))
                if sum(k == key and s in (None, i)
                       for k, s in zip(self.keys, self.scopes, strict=True)) > 1:
                    raise SceneError(f"parameter '{key}' is fitted twice in target {i}'s "
                                     f"scene", file=source)
            transform = transform_of(self.params[within[0]], key)
            if transform is not None:
                self.transforms[key] = transform
                self.components += ([Component(key, None, scope)] if key.endswith(DIRECTION)
                                    else [Component(key, c, scope, "xyz") for c in range(3)])
                continue
            value = self.params[within[0]][key]
            if not dr.is_array_v(value):
                shown = " ".join(repr(value).split())
                shown = shown if len(shown) <= 60 else shown[:57] + "..."
                raise SceneError(
                    f"parameter '{key}' is a plain {type(value).__name__} in Mitsuba "
                    f"({shown}), which Mitsuba does not differentiate (its "
                    f"{self.params[within[0]].properties[key][2].class_name()} keeps it outside "
                    f"Dr.Jit); lumo fits Float and Color3f values and bitmaps' texels "
                    f"(`<texture>.data`)", file=source)
            axes = _axes(value)
            if axes is not None:
                self.components += [Component(key, c, scope, axes) for c in range(3)]
            elif isinstance(value, mi.Float) and dr.width(value) == 1:
                self.components.append(Component(key, None, scope))
            elif isinstance(self.params[within[0]].properties[key][2], mi.Texture):
                raise SceneError(
                    f"parameter '{key}' is a texture's texels ({dr.width(value)} values); "
                    f"a Renderer's keys take one value each (Float or Color3f): `lumo.fit` "
                    f"fits texels (lumo.fitting.texels)", file=source)
            else:
                raise SceneError(
                    f"parameter '{key}' is a {type(value).__name__} of width "
                    f"{dr.width(value)}; lumo fits Float and Color3f values", file=source)
        # Per scene, the components that apply to it, and its fitted keys alone, for
        # `assign`: an update schedules every key it holds.
        self.local = [[k for k, c in enumerate(self.components) if c.scene in (None, i)]
                      for i in range(len(self.params))]
        # An emitter's place (a point light's position) apart: its update reads the
        # value on the host (the emitter keeps a scalar copy), which a frozen pass
        # cannot record; the emitter samples the value as written (`attach`).
        self._fitted: list[mi.SceneParameters] = []
        self._placed: list[mi.SceneParameters] = []
        # Per scene, the `to_world` of each emitter that a key of lumo's own places, as
        # loaded: what those keys leave as it was (an angle not fitted, a spot's
        # orientation).
        self._loaded: list[dict[str, np.ndarray]] = []
        for i, params in enumerate(self.params):
            held_keys = {self.components[k].key for k in self.local[i]}
            turned = {self.transforms[key] for key in held_keys if key in self.transforms}
            held_keys -= set(self.transforms)
            placed = {key for key in held_keys
                      if isinstance(params.properties[key][2], mi.Emitter)
                      and isinstance(params[key], mi.Point3f)} | turned
            for kept, held in ((self._fitted, held_keys - placed), (self._placed, placed)):
                copy = params.copy()
                copy.keep(sorted(held))
                kept.append(copy)
            self._loaded.append({t: _matrix(params[t]) for t in turned})
        # Scenes that hold a replayed frozen pass's leaves, with the values they stand
        # for, written back before the scenes are next read (`write_back`).
        self._deferred: dict[int, list] = {}

    @property
    def size(self) -> int:
        """The length of the parameter vector."""
        return len(self.components)

    def current(self) -> np.ndarray:
        """The parameter vector as the scenes hold it now (the first, for a key of
        every scene)."""
        self.write_back()
        x = []
        for comp in self.components:
            params = self.params[comp.scene or 0]
            if comp.key in self.transforms:
                transform = params[self.transforms[comp.key]]
                name = comp.key.rpartition(".")[2]
                x.append(angles(_matrix(transform))[DIRECTION.index(name)]
                         if name in DIRECTION else _matrix(transform)[comp.channel, 3])
                continue
            value = np.array(params[comp.key], dtype=np.float64).reshape(-1)
            x.append(value[0] if comp.channel is None else value[comp.channel])
        return np.array(x)

    def assign(self, values, only: int | None = None) -> None:
        """Write Dr.Jit `mi.Float` values (one per component) into every scene (or
        into scene `only`), each component into the scenes it applies to."""
        if len(values) != self.size:
            raise ValueError(f"expected {self.size} parameter values, got {len(values)}")
        for i in range(len(self.params)) if only is None else [only]:
            self._write(i, [values[k] for k in self.local[i]])

    def _holder(self, i: int, key: str) -> mi.SceneParameters:
        """The parameters of scene `i` that write `key`."""
        return self._placed[i] if key in self._placed[i] else self._fitted[i]

    def _write(self, i: int, values, placed: bool = True) -> None:
        """Write scene `i`'s own components' values (`local[i]`'s order) into it, and
        update what the scene derives from them (an emitter's place only where
        `placed`)."""
        by_key: dict[str, list] = {}
        for k, v in zip(self.local[i], values, strict=True):
            by_key.setdefault(self.components[k].key, []).append(v)
        turned: dict[str, dict] = {}  # an emitter's to_world -> its keys' values
        for key, vs in by_key.items():
            if key in self.transforms:
                turned.setdefault(self.transforms[key], {})[key.rpartition(".")[2]] = vs
                continue
            params = self._holder(i, key)
            params[key] = type(params[key])(*vs) if len(vs) == 3 else vs[0]
        for transform, given in turned.items():
            loaded = self._loaded[i][transform]
            if "position" in given:  # a spot light, turned as loaded
                value = standing(loaded[:3, :3], *(mi.Float(v) for v in given["position"]))
            else:
                theta, phi = (given.get(name, [default])[0] for name, default in zip(
                    DIRECTION, angles(loaded), strict=True))
                value = shining(mi.Float(theta), mi.Float(phi))
            self._placed[i][transform] = value
        self._fitted[i].update()
        if placed:
            self._placed[i].update()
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
        """Write `values` into scene `i`, the key of component `k` (one of `local[i]`)
        with its gradient
        enabled and set to that component's unit tangent (the others' keys plain), and
        the tangent carried into what the scene derives from it: the input a forward
        render (`render_forward`) differentiates."""
        self.assign(values, only=i)
        component = self.components[k]
        if component.key in self.transforms:
            value = mi.Float(dr.detach(values[k]))
            dr.enable_grad(value)
            dr.set_grad(value, 1.0)
            self._write(i, [value if j == k else values[j] for j in self.local[i]])
            dr.enqueue(dr.ADMode.Forward, value)
            dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
            return
        params = self._holder(i, component.key)
        value = type(params[component.key])(dr.detach(params[component.key]))
        dr.enable_grad(value)
        if component.channel is None:
            dr.set_grad(value, 1.0)
        else:
            dr.set_grad(value, type(value)(*[float(c == component.channel) for c in range(3)]))
        params[component.key] = value
        params.update()
        # What the update derived from the value inside the scene's objects (a BSDF's
        # sampling weights) takes its tangent now: a render's BSDF calls are isolated
        # from the edges to them.
        dr.enqueue(dr.ADMode.Forward, value)
        dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)

    def attach(self, values, i: int) -> list:
        """Fresh leaves with gradients from `values` (one per component), for the
        components of scene `i` (`local[i]`), written into scene `i` only: the graph
        of one scene's pass, whose edges are kept, must not reach into another's."""
        leaves = [mi.Float(values[k]) for k in self.local[i]]
        for leaf in leaves:
            dr.enable_grad(leaf)
        self._write(i, leaves, placed=False)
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
        """The values scene `i` holds now for its fitted keys (which a pass replaces)."""
        return [self.params[i][self.transforms.get(key, key)] for key in self.scene_keys(i)]

    def scene_keys(self, i: int) -> list[str]:
        """The fitted keys that apply to scene `i` (the keys of every scene, and its
        own)."""
        return list(dict.fromkeys(self.components[k].key for k in self.local[i]))
