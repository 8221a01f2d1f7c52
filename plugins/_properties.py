"""Reading and checking plugin properties, shared by lumo's BSDFs.

Each function reads one property of a `mi.Properties` and raises a `ValueError` naming
the plugin, the property and the bad value; Mitsuba's loader then reports it with the
scene file, and `lumo.load_scene` turns it into a `SceneError`. The classes come from
the active variant at call time (`mi.Color3f` differs between variants).

Values are opaque (`dr.opaque`): a kernel reads them from memory instead of carrying
them as literals, so scenes that differ only in their values (another exponent, another
colour, a lobe on or off in `lumo_hall`) share their compiled kernels. The reflection
BSDFs leave a zero lobe out themselves (`lumo.plugins._mixture.in_use`).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.plugins.protocol import Domain


def textured(props, plugin: str, name: str, default, domain: Domain, *, rgb: bool):
    """A property that may vary over the surface: a Mitsuba texture (`<texture>`, read
    at the hit's `uv`), whose texels, where it has them (a bitmap's `data`), must lie
    in the `domain`; else an RGB value (`rgb`) or a number, as `color` and `number`
    read them."""
    if name in props and isinstance(props[name], mi.Texture):
        texture = props[name]
        params = mi.traverse(texture)
        if "data" in params:
            texels = np.asarray(params["data"], dtype=np.float64)
            low, high = float(texels.min()), float(texels.max())
            if not (domain.contains(low) and domain.contains(high)):
                raise ValueError(f"{plugin}: property '{name}' must be {domain} in every "
                                 f"texel, got texels from {low:g} to {high:g}")
        return texture
    if rgb:
        return color(props, plugin, name, default)
    return number(props, plugin, name, default, domain)


def _plain(props, plugin: str, name: str, kind: str):
    """The property's value, refused where it is a texture (or, for a number, a
    colour): the property takes one value, the same over the surface (`textured` reads
    those that may vary)."""
    value = props[name]
    if isinstance(value, mi.Texture):
        raise ValueError(f"{plugin}: property '{name}' is a texture ({value.class_name()}); "
                         f"{plugin} takes {kind} there, the same over the whole surface")
    if kind == "a number" and not isinstance(value, float | int):
        raise ValueError(f"{plugin}: property '{name}' must be a number (<float>), got "
                         f"{type(value).__name__} {value}")
    return value


def color(props, plugin: str, name: str, default):
    """An RGB property (a number means grey), every channel >= 0."""
    if name not in props:
        return dr.opaque(mi.Color3f, default)
    value = _plain(props, plugin, name, "an RGB value or a number")
    if isinstance(value, float | int):
        value = [float(value)] * 3
    else:
        value = [float(c) for c in mi.ScalarColor3f(value)]
    if not all(c >= 0 for c in value):
        shown = ", ".join(f"{c:g}" for c in value)
        raise ValueError(f"{plugin}: property '{name}' must be >= 0 in every channel, "
                         f"got [{shown}]")
    return dr.opaque(mi.Color3f, value)


def number(props, plugin: str, name: str, default, domain: Domain):
    """A float property within its `domain`."""
    value = float(_plain(props, plugin, name, "a number") if name in props else default)
    if not domain.contains(value):
        raise ValueError(f"{plugin}: property '{name}' must be {domain}, got {value}")
    return dr.opaque(mi.Float, value)


def choice(props, plugin: str, name: str, default: str, choices) -> str:
    """A string property, one of `choices`."""
    value = str(props.get(name, default))
    if value not in choices:
        raise ValueError(f"{plugin}: property '{name}' must be one of {tuple(choices)}, "
                         f"got {value!r}")
    return value
