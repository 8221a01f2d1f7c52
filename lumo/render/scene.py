"""Loading Mitsuba scenes that use lumo's plugins, and finding their parameters."""

from __future__ import annotations

import pathlib
import re
from collections.abc import Sequence
from typing import Any
from xml.etree import ElementTree

import mitsuba as mi

from lumo.errors import SceneError, SpecError, did_you_mean
from lumo.plugins import protocol
from lumo.render import backend


def _xml_value(value: Any) -> str:
    """A Python value as the string Mitsuba's `$name` substitution expects."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return ", ".join(str(v) for v in value)
    return str(value)


def load_scene(path, values: dict[str, Any] | None = None) -> mi.Scene:
    """Load a Mitsuba XML scene, substituting `$name` parameters from `values`.

    The active variant is set first (the default one if none is), so the plugins
    are registered.

    Raises:
        SceneError: the file is missing, or Mitsuba cannot load it (the message is
            Mitsuba's, with the file named).
    """
    backend.ensure_variant()
    path = pathlib.Path(path)
    if not path.is_file():
        raise SceneError("no such scene file", file=path)
    kwargs = {name: _xml_value(v) for name, v in (values or {}).items()}
    try:
        # (The stub's `**kwargs` after `parallel: bool` makes mypy check a str against it.)
        return mi.load_file(str(path), **kwargs)  # type: ignore[arg-type]
    except RuntimeError as exc:
        message = str(exc).strip().splitlines()
        if message and message[0].endswith("Found unused parameters:"):
            # Mitsuba lists them as `  - $name=value`.
            listed = {line.strip().removeprefix("- $").partition("=")[0] for line in message[1:]}
            unused = [name for name in kwargs if name in listed]  # in the caller's order
            raise SceneError(_unused_message(path, unused), file=path) from None
        raise SceneError(f"Mitsuba cannot load the scene: {message[-1] if message else exc}",
                         file=path) from exc


def scene_defaults(path) -> list[str]:
    """The `$name` parameters a scene file declares (its `<default name=...>`), in its
    order; none for a file that is not XML."""
    return list(declared_defaults(path))


def declared_defaults(path) -> dict[str, str]:
    """The `$name` parameters a scene file declares, each with its default value as
    written (the first where one is declared twice), in its order; none for a file
    that is not XML."""
    try:
        tree = ElementTree.parse(path)
    except (ElementTree.ParseError, OSError):
        return {}
    out: dict[str, str] = {}
    for e in tree.iter("default"):
        if e.get("name"):
            out.setdefault(e.get("name", ""), e.get("value", ""))
    return out


def _unused_message(path, unused: list[str]) -> str:
    """What is wrong with `$name` values the scene at `path` does not use: which, the
    closest of its own to each, and its own."""
    known = scene_defaults(path)
    names = ", ".join(f"'{name}'{did_you_mean(name, known)}" for name in unused)
    plural = "s" if len(unused) > 1 else ""
    have = (f"its $ parameters (<default> names) are: {', '.join(known)}" if known
            else "it declares no $ parameters (<default> names)")
    return f"the scene has no $ parameter{plural} {names}; {have}"


def check_key(params: mi.SceneParameters, key: str, *, file=None, field=None,
              own: Sequence[str] = ()) -> None:
    """Raise a `SceneError` naming the keys that exist if `key` is not one of them: the
    differentiable ones, and `own`, the keys lumo fits besides
    (`lumo.render.values.own_keys`)."""
    if key in params.keys():
        return
    # Keys under an id Mitsuba made up change from run to run: never a suggestion.
    stable = [k for k in params.keys() if not made_up(k)]
    differentiable = [k for k in params.keys()
                      if params.flags(k) & mi.ParamFlags.NonDifferentiable.value == 0]
    hidden = sum(made_up(k) for k in differentiable)
    differentiable = [k for k in differentiable if not made_up(k)]
    unnamed = (f" ({hidden} more under ids Mitsuba made up, which change from run to run: "
               f"give those objects an id)" if hidden else "")
    besides = f", and lumo's own: {', '.join(own)}" if own else ""
    raise SceneError(
        f"the scene has no parameter '{key}'{did_you_mean(key, [*own, *stable])}; "
        f"its differentiable parameters are: {', '.join(differentiable)}{unnamed}{besides}",
        file=file,
        field=field,
    )


# The ids Mitsuba gives an object that has none: `object_<address>` (a camera, a mesh),
# `_unnamed_<n>`.
_MADE_UP = re.compile(r"(?:^|\.)(?:object_\d+|_unnamed_\d*)(?:\.|$)")


def made_up(key: str) -> bool:
    """Whether a `mi.traverse` key names its object by an id Mitsuba made up."""
    return _MADE_UP.search(key) is not None


def outside_domain(params: mi.SceneParameters, key: str, values) -> str | None:
    """Why `values` (a number, or a colour's channels) leave the domain that the BSDF
    holding `key` declares for it (`lumo.plugins.protocol.Domain`), or None if they do
    not (or it declares none)."""
    if key not in params:  # a light's direction (`lumo.render.values.TRANSFORMED`)
        return None
    owner, name = params.properties[key][2], key.rpartition(".")[2]
    if isinstance(owner, mi.Texture) and name in ("data", "value"):
        # A bitmap's texels (`mat.kd.data`) or a constant texture's value (Mitsuba's
        # BSDFs' `mat.reflectance.value`): the domain of the property they texture, of
        # the BSDF that holds the texture.
        prefix, _, name = key.rpartition(".")[0].rpartition(".")
        parent = params.hierarchy.get(owner, (None,))[0]
        owner = parent if isinstance(parent, mi.BSDF) else next(
            (props[2] for k, props in params.properties.items()
             if k.startswith(f"{prefix}.") and isinstance(props[2], mi.BSDF)), owner)
    allowed = protocol.domain(owner, name)
    values = list(values) if isinstance(values, list | tuple) else [values]
    if allowed is None or all(allowed.contains(float(v)) for v in values):
        return None
    return f"{name} must be {allowed}"


# The most samples Mitsuba draws in one render (its wavefront, spp x pixels: a sampler
# counts them in 32 bits).
MAX_SAMPLES = 2**32


def check_samples(scene: mi.Scene, spp: int | None, resolution=None, *, file=None,
                  field=None) -> None:
    """Refuse `spp` (None: not given) where a render of `scene`, at `resolution`
    (width, height; None: its film's), would draw more than `MAX_SAMPLES`: the pixels
    its camera samples (`lumo.plugins.protocol.sampled_pixels`, its film's border
    where it samples it) times `spp`.

    Raises:
        SpecError: naming the field, the pixels and the largest spp they allow.
    """
    if spp is None:
        return
    film = scene.sensors()[0].film()
    width, height = resolution if resolution is not None else film.crop_size()
    if film.sample_border():  # as `sampled_pixels` counts them
        border = 2 * film.rfilter().border_size()
        width, height = width + border, height + border
    pixels = int(width) * int(height)
    if spp * pixels > MAX_SAMPLES:
        raise SpecError(f"{spp} samples per pixel over {width}x{height} pixels exceed "
                        f"Mitsuba's 2^32 samples per render; at most {MAX_SAMPLES // pixels}",
                        file=file, field=field)


def set_resolution(params: mi.SceneParameters, resolution, source=None) -> None:
    """Give the scene's one film the size `resolution` (width, height)."""
    # The film's key carries the sensor's id (`object_<address>` without one).
    sizes = [k for k in params.keys() if k.endswith("film.size")]
    if len(sizes) != 1:
        raise SceneError(f"cannot set the resolution: the scene has {len(sizes)} films",
                         file=source)
    params[sizes[0]] = mi.ScalarVector2u(*resolution)
    params.update()
