"""Camera samples developed into images by the scene's film, with their tangents.

A Jacobian pass splats the samples' radiance and its tangents (one per fitted
component) as the channels of one film: the film's map from samples to pixels is
linear and no parameter moves it.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def develop(scene: mi.Scene, L, traced):
    """The film's image of the radiance `L` of the camera samples of `traced`."""
    film = scene.sensors()[0].film()
    film.prepare(scene.integrator().aov_names())
    return splat(film, L, traced.valid, [], traced.weight, traced.pos, traced.wavelengths,
                 traced.spp)


def splat(film, L, valid, aovs, weight, pos, wavelengths, spp):
    """Mitsuba's `ADIntegrator` splatting of camera samples, developed."""
    # Mitsuba's integrators exist once a variant is set, which importing lumo does last.
    from mitsuba.python.ad.integrators.common import ADIntegrator

    block = film.create_block()
    block.set_coalesce(block.coalesce() and spp >= 4)
    ADIntegrator._splat_to_block(block, film, pos, value=L * weight, weight=1.0,
                                 alpha=dr.select(valid, mi.Float(1), mi.Float(0)),
                                 aovs=aovs, wavelengths=wavelengths)
    film.put_block(block)
    image = film.develop()
    let_go(film)
    return image


def let_go(film) -> None:
    """Clear `film`'s storage to zeros, a literal that holds no memory (what it developed
    keeps the values it read). A scene per target would otherwise hold its last splat's
    channels: 36 MB a target at 1024x1024 with three tangents, measured. Not while a
    frozen function records (`dr.freeze`): the film is part of its input, and keeps
    the state it recorded; the caller lets go after the call."""
    if not dr.flag(dr.JitFlag.FreezingScope):
        film.clear()


def tangents(L, leaves):
    """`d L / d leaf` of the samples' radiance for each leaf, by forward mode over the
    kept graph (no film in it)."""
    grads = []
    # Keep the edges for the next leaf, and free the graph after the last one; a
    # radiance that does not depend on a leaf (ks = 0 makes it independent of n) has a
    # zero derivative, not an error.
    keep_edges = dr.ADFlag.ClearInterior | dr.ADFlag.ClearInput | dr.ADFlag.AllowNoGrad
    for k, leaf in enumerate(leaves):
        dr.set_grad(leaf, 1.0)
        last = k == len(leaves) - 1
        dr.forward_to(L, flags=keep_edges | (dr.ADFlag.ClearEdges if last else 0))
        grads.append(dr.grad(L))
        dr.clear_grad(L)
    # A leaf the radiance does not depend on keeps the gradient it was given: no later
    # traversal may find it pending.
    for leaf in leaves:
        dr.clear_grad(leaf)
    return grads


def develop_with_tangents(film, L, leaves, valid, weight, pos, wavelengths, spp):
    """The developed image of the samples' radiance `L` with its tangents as extra
    channels `(height, width, 3 + 3 len(leaves))` (`split_channels` parts them): the
    tangents per sample, then one splat that carries them, and one `dr.eval` that
    launches the lot."""
    return develop_tangents(film, L, tangents(L, leaves), valid, weight, pos,
                            wavelengths, spp)


def develop_tangents(film, L, grads, valid, weight, pos, wavelengths, spp):
    """The developed image of the samples' radiance `L` with the samples' tangents
    `grads` (one per component) as extra channels, in one splat and one `dr.eval`."""
    film.prepare([f"d{k}.{c}" for k in range(len(grads)) for c in "RGB"])
    with dr.suspend_grad():
        # The sensor's weight scales the radiance before the splat; the channels get it
        # here.
        channels = [c for t in grads for c in dr.detach(t * weight)]
        image = splat(film, dr.detach(L), valid, channels, weight, pos, wavelengths, spp)
    dr.eval(image)
    return image


def split_channels(developed, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The image `(height, width, 3)` and Jacobian `(height, width, 3, size)` of a
    `develop_with_tangents` tensor."""
    a = np.asarray(developed, dtype=np.float32)
    grads = a[..., 3:3 + 3 * size].reshape(a.shape[:2] + (size, 3))
    return a[..., :3], np.moveaxis(grads, -2, -1)
