"""Reference targets: a fit's target rendered from another scene.

A target `reference = "scene.xml"` is that scene's render, not a photograph: a
measured material (Mitsuba's `measured` plugin) on the fit's own geometry, lights and
camera, which a lumo model is then fitted to. The reference scene is loaded with the
fit's `[scene.set]` values and the target's `set` values that it uses (its `$name`
references and `<default>`s; the others belong to the fit's scene alone), then the
target's `reference_set` values (`material = "paper_white_rgb"`). It is rendered with
`target_spp` and `target_seed` where given, by the scene's own sampler; else with the
fit's own samples (its `spp`, `seed` and sampler, where the reference scene's integrator
is lumo's, which takes a sampler), and values
below 0 are clamped to 0: the RGL measured tables dip slightly below zero, and a
radiance below zero is no target any model can meet.
"""

from __future__ import annotations

import pathlib
import re

import drjit as dr
import mitsuba as mi
import numpy as np

from lumo.errors import SpecError
from lumo.render.passes import own_sampler, render_drawn_by
from lumo.render.scene import load_scene, set_resolution

_COMMENT = re.compile(r"<!--.*?-->", re.DOTALL)
_NAMES = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)|<default\s+name=\"([A-Za-z0-9_]+)\"")


def scene_names(path) -> set[str]:
    """The `$name` parameters a Mitsuba XML scene references or declares (comments
    left out)."""
    text = _COMMENT.sub("", pathlib.Path(path).read_text())
    return {a or b for a, b in _NAMES.findall(text)}


def render_reference(spec, target, shape, *, field: str | None = None) -> np.ndarray:
    """The target's reference scene rendered (float32, (height, width, channels)),
    negative values clamped to 0.

    Raises:
        SceneError: the reference scene is missing or cannot be loaded.
        SpecError: its film is not the fit's `shape` (height, width, channels).
    """
    path = pathlib.Path(target.reference)
    names = scene_names(path) if path.is_file() else set()
    values = {k: v for k, v in {**spec.scene_set, **target.set}.items() if k in names}
    scene = load_scene(path, {**values, **target.reference_set})
    render = spec.render
    if render.resolution is not None:
        set_resolution(mi.traverse(scene), render.resolution, path)
    seed = render.seed if render.target_seed is None else render.target_seed
    sampler = (own_sampler([scene], render.fit_sampler(spec.solver.method), render.spp)
               if render.own_samples else None)
    if sampler is not None:
        rendered = render_drawn_by(scene, seed, sampler.sample_count(), sampler)
    else:
        rendered = mi.render(scene, spp=render.target_spp or render.spp, seed=seed)
    dr.eval(rendered)
    image = np.maximum(np.asarray(rendered, dtype=np.float32), 0.0)
    if image.shape != tuple(shape):
        raise SpecError(f"the reference renders {image.shape[1]}x{image.shape[0]} with "
                        f"{image.shape[2]} channels; the fit's sensor {shape[1]}x{shape[0]} "
                        f"with {shape[2]}", file=path, field=field)
    return image
