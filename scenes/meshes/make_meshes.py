"""Write `teapot.ply` and `pebble.ply`, the meshes that lumo's scenes load.

    .venv/bin/python scenes/meshes/make_meshes.py

Both are built here from a few curves, so that the scenes need no outside data, and
both carry texture coordinates (u, v in [0, 1]) and vertex normals. The files are
committed beside this script: run it again after changing a mesh.

- **teapot** (z up, about 6.2 x 4 x 3.2 units; its base on z = 0): a body of revolution
  (base, belly, shoulder, the groove round the lid, the lid's dome and its knob), a
  handle on the -x side and a spout on the +x side, each a tube swept along a curve in
  the xz plane whose ends lie inside the body. It is a test of shading, not of topology:
  the curved surfaces turn the normal through every direction, the groove, the knob's
  neck and the inside of the handle are concave, and the handle and the spout cast
  shadows on the body. u runs round the body (the angle about z over 2 pi) and along
  the tubes, v along the body's profile from the base's centre to the knob's top and
  round the tubes. 6,544 triangles, 198 KB.
- **pebble**: a unit sphere of 20 segments by 22 bands (840 triangles, 27 KB), scaled and
  turned into a pebble by scenes/hall_mesh.xml; u is the longitude over 2 pi, v the
  colatitude over pi.

Vertex normals are the angle-weighted means of the face normals about each point, as
Mitsuba computes them for a mesh that has none, but over the welded points: the
duplicated vertices of a texture seam or a pole share one normal, and the seam leaves
no crease in the shading.
"""

import pathlib

import mitsuba as mi
import numpy as np

import lumo  # noqa: F401  (activates a variant: mi.Mesh needs one)

HERE = pathlib.Path(__file__).parent

# The teapot's body: the control points (r, z) of its profile, a uniform cubic B-spline
# from the base's centre (on the axis) to the knob's top (on the axis).
PROFILE = np.array([
    (0.0, 0.0), (1.2, 0.0), (1.75, 0.1), (2.0, 0.6), (2.05, 1.3), (1.85, 1.9),
    (1.5, 2.3), (1.45, 2.45), (1.25, 2.38), (1.1, 2.5), (0.7, 2.7), (0.3, 2.78),
    (0.12, 2.83), (0.15, 2.95), (0.38, 3.02), (0.3, 3.18), (0.0, 3.2),
])
BODY_SEGMENTS, BODY_PER_SPAN = 48, 3
# The handle: an elliptic arc, centre (x, z), half-axes (x, z), the half-angle it spans
# from its outermost point (degrees), and the tube's radius.
HANDLE_CENTRE, HANDLE_AXES, HANDLE_SPAN, HANDLE_RADIUS = (-1.55, 1.5), (1.2, 0.8), 105, 0.16
HANDLE_STEPS, HANDLE_SIDES = 40, 12
# The spout: a quadratic Bezier curve through the body's wall up to its tip, its radius
# tapering linearly from the base to the tip, closed by a hemisphere.
SPOUT_CURVE = np.array([(1.2, 0.75), (2.7, 0.8), (3.1, 2.45)])
SPOUT_RADII = (0.42, 0.14)
SPOUT_STEPS, SPOUT_CAP_STEPS, SPOUT_SIDES = 28, 6, 16
PEBBLE_SEGMENTS, PEBBLE_BANDS = 20, 22


# --------------------------------------------------------------------------------------
# Curves
# --------------------------------------------------------------------------------------


def bspline_profile(points: np.ndarray, per_span: int) -> np.ndarray:
    """A profile as an ((n - 1) per_span + 1, 2) array of (r, z): `per_span` points for
    each span of the control polygon, so that they are densest where the control points
    are (about the knob).

    The profile is the uniform cubic B-spline of `points` (shape (n, 2), the first and
    the last on the axis r = 0), extended at each end by the mirror image (r -> -r) of
    the second point: the curve then starts and ends on the axis, at right angles to it,
    and the surface of revolution is smooth at its poles."""
    mirror = np.array([-1.0, 1.0])
    ext = np.concatenate([points[1:2] * mirror, points, points[-2:-1] * mirror])
    u = np.linspace(0.0, 1.0, per_span, endpoint=False)[:, None]
    basis = np.concatenate([(1 - u) ** 3, 3 * u**3 - 6 * u**2 + 4,
                            -3 * u**3 + 3 * u**2 + 3 * u + 1, u**3], axis=1) / 6
    profile = np.concatenate(
        [basis @ ext[i:i + 4] for i in range(len(points) - 1)]
        + [(ext[-3:-2] + 4 * ext[-2:-1] + ext[-1:]) / 6])
    profile[[0, -1], 0] = 0.0  # on the axis to 1e-17: make it exactly
    return profile


def sweep(centres: np.ndarray, tangents: np.ndarray, radii: np.ndarray,
          sides: int) -> np.ndarray:
    """The rings of a tube: (len(centres), sides + 1, 3) points, ring k a circle of
    radius `radii[k]` about `centres[k]` (points in the xz plane, shape (K, 2)) at right
    angles to `tangents[k]` (also in the xz plane). The first point of every ring is
    repeated at its end, for the texture's seam."""
    t = tangents / np.linalg.norm(tangents, axis=1, keepdims=True)
    normal = np.stack([-t[:, 1], np.zeros(len(t)), t[:, 0]], -1)  # in the plane, left of t
    binormal = np.array([0.0, 1.0, 0.0])
    theta = np.linspace(0.0, 2 * np.pi, sides + 1)
    centre = np.stack([centres[:, 0], np.zeros(len(centres)), centres[:, 1]], -1)
    return (centre[:, None, :] + radii[:, None, None]
            * (np.cos(theta)[None, :, None] * normal[:, None, :]
               + np.sin(theta)[None, :, None] * binormal))


# --------------------------------------------------------------------------------------
# Grids of points to triangles
# --------------------------------------------------------------------------------------


def grid(points: np.ndarray):
    """The triangles of a (rows, columns, 3) grid of points p: (vertices (V, 3), texture
    coordinates (V, 2), faces (F, 3)). u = column / (columns - 1) and v = row / (rows - 1).
    Each quad is two triangles, counter-clockwise seen from the side that dp/du x dp/dv
    points to; a triangle with two corners at one point (at a pole) is left out."""
    rows, columns = points.shape[:2]
    v, u = np.meshgrid(np.linspace(0, 1, rows), np.linspace(0, 1, columns), indexing="ij")
    index = np.arange(rows * columns).reshape(rows, columns)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, 1:].ravel(), index[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)])
    vertices = points.reshape(-1, 3)
    corners = vertices[faces]
    same = (np.all(corners[:, 0] == corners[:, 1], axis=1)
            | np.all(corners[:, 1] == corners[:, 2], axis=1)
            | np.all(corners[:, 2] == corners[:, 0], axis=1))
    return vertices, np.stack([u.ravel(), v.ravel()], -1), faces[~same]


def merge(*parts):
    """One mesh of several `grid` results: (vertices, texture coordinates, faces)."""
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] + o for p, o in zip(parts, offsets, strict=True)]))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals (V, 3): at each point, the mean of the normals of the faces that
    meet there, weighted by the faces' angles at it; vertices at one point (to 1e-9)
    share it."""
    _, weld = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    weld = weld.ravel()
    p = vertices[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    total = np.zeros((weld.max() + 1, 3))
    for k in range(3):
        e1, e2 = p[:, (k + 1) % 3] - p[:, k], p[:, (k + 2) % 3] - p[:, k]
        cos = np.sum(e1 * e2, axis=1) / (np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1))
        np.add.at(total, weld[faces[:, k]], np.arccos(np.clip(cos, -1, 1))[:, None] * n)
    total /= np.linalg.norm(total, axis=1, keepdims=True)
    return total[weld]


# --------------------------------------------------------------------------------------
# The meshes
# --------------------------------------------------------------------------------------


def teapot():
    """The teapot as (vertices, texture coordinates, faces); see the module's docstring."""
    profile = bspline_profile(PROFILE, BODY_PER_SPAN)
    phi = np.linspace(0.0, 2 * np.pi, BODY_SEGMENTS + 1)
    body = np.stack(np.broadcast_arrays(profile[:, :1] * np.cos(phi), profile[:, :1]
                                        * np.sin(phi), profile[:, 1:]), -1)

    angle = np.radians(np.linspace(-HANDLE_SPAN, HANDLE_SPAN, HANDLE_STEPS + 1))
    (cx, cz), (ax, az) = HANDLE_CENTRE, HANDLE_AXES
    centres = np.stack([cx - ax * np.cos(angle), cz + az * np.sin(angle)], -1)
    tangents = np.stack([ax * np.sin(angle), az * np.cos(angle)], -1)
    handle = sweep(centres, tangents, np.full(len(angle), HANDLE_RADIUS), HANDLE_SIDES)

    t = np.linspace(0.0, 1.0, SPOUT_STEPS + 1)[:, None]
    p0, p1, p2 = SPOUT_CURVE
    centres = (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2
    tangents = 2 * (1 - t) * (p1 - p0) + 2 * t * (p2 - p1)
    radii = SPOUT_RADII[0] + (SPOUT_RADII[1] - SPOUT_RADII[0]) * t[:, 0]
    # The hemisphere: along the end tangent by r sin(a), of radius r cos(a).
    a = np.linspace(0.0, np.pi / 2, SPOUT_CAP_STEPS + 1)[1:]
    end = tangents[-1] / np.linalg.norm(tangents[-1])
    cap = p2 + SPOUT_RADII[1] * np.sin(a)[:, None] * end
    spout = sweep(np.concatenate([centres, cap]),
                  np.concatenate([tangents, np.repeat(tangents[-1:], len(a), axis=0)]),
                  np.concatenate([radii, SPOUT_RADII[1] * np.cos(a)]), SPOUT_SIDES)
    # The cap's last ring is one point, to 1e-16: make it exactly one.
    spout[-1] = spout[-1].mean(axis=0)

    # The grids' columns (u) run round the body's axis and along the tubes (transposed),
    # their rows (v) up the profile and round the tubes.
    return merge(grid(body), grid(handle.transpose(1, 0, 2)),
                 grid(spout.transpose(1, 0, 2)))


def pebble():
    """The unit sphere as (vertices, texture coordinates, faces); see the module's
    docstring."""
    theta = np.linspace(np.pi, 0.0, PEBBLE_BANDS + 1)  # from the south pole up
    phi = np.linspace(0.0, 2 * np.pi, PEBBLE_SEGMENTS + 1)
    sphere = np.stack(np.broadcast_arrays(np.sin(theta)[:, None] * np.cos(phi),
                                          np.sin(theta)[:, None] * np.sin(phi),
                                          np.cos(theta)[:, None]), -1)
    sphere[0], sphere[-1] = (0, 0, -1), (0, 0, 1)  # the poles, exactly
    vertices, uv, faces = grid(sphere)
    uv[:, 1] = 1 - uv[:, 1]  # the colatitude over pi
    return vertices, uv, faces


def write_ply(path: pathlib.Path, vertices: np.ndarray, uv: np.ndarray,
              faces: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Write a mesh with its vertex normals (`normals`, else `vertex_normals`) as
    binary PLY."""
    normals = vertex_normals(vertices, faces) if normals is None else normals
    mesh = mi.Mesh(path.stem, len(vertices), len(faces), has_vertex_normals=True,
                   has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(vertices.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(normals.astype(np.float32).ravel())
    params["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params.update()
    mesh.write_ply(str(path))


if __name__ == "__main__":
    write_ply(HERE / "teapot.ply", *teapot())
    write_ply(HERE / "pebble.ply", *pebble())
