"""What a scene's shapes and BSDFs ask of an integrator: secondary rays, shadow rays
that may cross a surface, occluders. `lumo_whitted` decides its rays from these, and
`lumo.render.analysis` reports them.
"""

from __future__ import annotations

import mitsuba as mi


def scene_flags(scene: mi.Scene) -> tuple[bool, bool]:
    """`(traces, transmits)`: whether any shape's BSDF has a delta component (secondary
    rays), and whether any transmits (shadow rays that may cross a surface)."""
    flags = 0
    for shape in scene.shapes():
        bsdf = shape.bsdf()
        if bsdf is not None:
            flags |= int(bsdf.flags())
    return bool(flags & int(mi.BSDFFlags.Delta)), bool(flags & int(mi.BSDFFlags.Transmission))


def scene_bsdfs(scene: mi.Scene) -> list:
    """The scene's BSDFs, each once, in the order of the shapes that hold them."""
    bsdfs: list[mi.BSDF] = []
    for shape in scene.shapes():
        bsdf = shape.bsdf()
        if bsdf is not None and all(bsdf is not b for b in bsdfs):
            bsdfs.append(bsdf)
    return bsdfs


def local_only(scene: mi.Scene) -> bool:
    """Whether each pixel depends only on the materials its camera samples hit first:
    no mirror or refracted rays, and no shadow filtered by a transmissive surface."""
    traces, transmits = scene_flags(scene)
    return not traces and not transmits


def occluders(scene: mi.Scene) -> bool:
    """Whether anything can stand between a surface point and a light: false only for
    a scene of one sphere, rectangle or disk with its normals outward (the N.L test
    already does a shadow ray's work there; seen from inside, a sphere shadows itself)."""
    # Shapes that cannot cast a shadow on themselves: a point lit from outside a convex
    # closed surface, or a flat one, sees the light unobstructed.
    unshadowed = (mi.ShapeType.Sphere, mi.ShapeType.Rectangle, mi.ShapeType.Disk)
    shapes = scene.shapes()
    return (len(shapes) != 1 or shapes[0].shape_type() not in unshadowed
            or shapes[0].has_flipped_normals())
